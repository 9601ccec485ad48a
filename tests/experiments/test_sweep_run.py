"""Sweeps that run the filter: batched == separate runs, resume, sharding, the CLI, training dispatch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import numpy as np
import pytest

from dslam.config import load_config, replace_path
from dslam.experiments import sweep as sw

pytestmark = pytest.mark.slow  # sweeps of many points, some in subprocesses (jax.distributed)

ROOT = Path(__file__).resolve().parents[2]
SIM = ROOT / "configs" / "sim.yaml"
SHORT = ["sim.duration_s=10"]


def write_sweep(tmp_path, body: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(f"base: {SIM}\n" + textwrap.dedent(body))
    return p


def comparable(rows):
    """Rows without the timing columns (they differ from run to run)."""
    return [{k: v for k, v in r.items() if k not in sw.TIMING_KEYS} for r in rows]


def assert_rows_close(rows, ref, rtol=1e-9):
    """Same rows, keys and non-numeric values; numbers equal to float64 rounding (a batch
    split differently over processes changes the last bits of a fused sum, nothing more)."""
    a, b = comparable(rows), comparable(ref)
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            try:
                x, y = float(ra[k]), float(rb[k])
            except ValueError:
                assert ra[k] == rb[k], (ra["point"], k)
                continue
            assert x == y or abs(x - y) <= rtol * max(abs(x), abs(y)), (ra["point"], k, ra[k], rb[k])


# --------------------------------------------------------------------------- batched == separate


def test_batched_equals_separate_runs(tmp_path):
    import jax
    import jax.numpy as jnp

    from dslam.experiments.batch import BatchEvaluator, device_stream
    from dslam.experiments.run import compile_filter, execute, load_data, summarize
    from dslam.filter.build import build_model

    base = load_config(SIM, SHORT)
    seq = load_data(base)
    cfgs = [
        base,
        replace_path(replace_path(base, "noise.range_std_m", 0.3), "assoc.gate", 3.0),
        replace_path(base, "noise.control_std", [0.4, 3.0]),
        replace_path(replace_path(base, "noise.init_std", [0.2, 0.2, 2.0]), "assoc.new_gate", 20.0),
        replace_path(base, "noise.pose_std", [0.01, 0.01, 0.1]),
    ]
    jax.config.update("jax_enable_x64", True)
    models = [build_model(c) for c in cfgs]
    steps = device_stream(seq.steps, jnp.float64, base.noise.use_stream_cov)
    ev = BatchEvaluator(models[0], steps, jnp.asarray(seq.pose0), batch_size=8)
    out = ev(models)
    assert out.n == 5 and out.out["pose"].shape[0] == 5 and ev.batch_size == 8
    decisions_differ = False
    ref0, _, _ = execute(cfgs[0], seq)  # dslam run's path ...
    fn, _ = compile_filter(models[0], steps, jnp.asarray(seq.pose0))  # ... compiled once for the rest
    for i in range(len(cfgs)):
        ref = ref0 if i == 0 else fn(models[i], steps, jnp.asarray(seq.pose0))
        got = out.result(i)
        for name in ("pose", "pose_cov", "nis"):
            np.testing.assert_allclose(
                got.out._asdict()[name],
                np.asarray(getattr(ref.out, name)),
                rtol=0,
                atol=1e-10,
                err_msg=f"point {i} {name}",
            )
        np.testing.assert_array_equal(got.out.decision, np.asarray(ref.out.decision))
        np.testing.assert_allclose(got.final.mean, np.asarray(ref.final.mean), rtol=0, atol=1e-10)
        np.testing.assert_allclose(got.final.cov, np.asarray(ref.final.cov), rtol=0, atol=1e-10)
        np.testing.assert_array_equal(got.final.active, np.asarray(ref.final.active))
        s_b, s_r = summarize(seq, got, 1.0, 1.0), summarize(seq, ref, 1.0, 1.0)
        assert s_b.keys() == s_r.keys()
        for k in s_r:
            if isinstance(s_r[k], float):
                assert s_b[k] == pytest.approx(s_r[k], rel=1e-9, abs=1e-12), k
            else:
                assert s_b[k] == s_r[k], k
        unknown = [k for k in s_r if k not in sw.SUMMARY_KEYS and not k.startswith("reference_")]
        assert not unknown, f"add these summarize keys to sweep.SUMMARY_KEYS: {unknown}"
        decisions_differ |= not np.array_equal(got.out.decision, out.out["decision"][0])
    assert decisions_differ, "the points should not all behave the same"


# --------------------------------------------------------------------------- resume


RESUME_SWEEP = """
    name: resume
    set: [sim.duration_s=10]
    seeds: [0, 1]
    points_per_chunk: 4
    params:
      noise.range_std_m: [0.05, 0.1, 0.2]
      noise.bearing_std_deg: [0.5, 2.0]
"""


class Interrupt(Exception):
    pass


def test_resume_evaluates_no_point_twice_and_gives_the_same_csv(tmp_path, monkeypatch):
    spec = sw.load_sweep(write_sweep(tmp_path, RESUME_SWEEP))
    evaluated = []
    real_row = sw.summary_row

    def counting_row(point, summary, status="ok"):
        evaluated.append(point.index)
        return real_row(point, summary, status)

    monkeypatch.setattr(sw.runner, "summary_row", counting_row)  # where run_sweep looks it up

    sw._EVALUATORS.clear()
    full = sw.run_sweep(spec, out_dir=tmp_path / "full", progress=False, plots=False)
    assert full.evaluated == 12 and sorted(evaluated) == list(range(12)) and full.compiles == 1
    assert full.groups == 2 and full.chunks == 4  # 2 groups x (4 + 2 points)

    evaluated.clear()
    out = tmp_path / "interrupted"

    def stop(rows):
        raise Interrupt

    with pytest.raises(Interrupt):
        sw.run_sweep(spec, out_dir=out, progress=False, on_chunk=stop, plots=False)
    assert len(sw.read_points_csv(out / "points.csv")[1]) == 4 == len(evaluated)
    part = sw.run_sweep(spec, out_dir=out, progress=False, max_points=3, plots=False)
    assert part.skipped == 4 and part.evaluated == 3 and part.stopped_early
    assert not part.best["complete"]
    rest = sw.run_sweep(spec, out_dir=out, progress=False)
    assert rest.skipped == 7 and rest.evaluated == 5 and not rest.stopped_early and rest.best["complete"]
    assert sorted(evaluated) == list(range(12)), "a point was evaluated twice or not at all"
    again = sw.run_sweep(spec, out_dir=out, progress=False, plots=False)
    assert again.evaluated == 0 and again.skipped == 12

    cols_a, rows_a = sw.read_points_csv(tmp_path / "full" / "points.csv")
    cols_b, rows_b = sw.read_points_csv(out / "points.csv")
    assert cols_a == cols_b
    assert_rows_close(rows_b, rows_a)  # resumed chunks ran at other batch sizes
    assert [r["point"] for r in rows_b] == [str(i) for i in range(12)]
    best_a = json.loads((tmp_path / "full" / "best.json").read_text())
    best_b = json.loads((out / "best.json").read_text())
    for m in best_a["metrics"].values():  # the same choices; values to rounding
        for e in (m, m.get("mean_over_seeds")):
            if e is not None and e["value"] is not None:
                e["value"] = pytest.approx(e["value"], rel=1e-9)
    assert best_b == best_a

    # a changed base config is not mistaken for the old results
    changed = sw.load_sweep(write_sweep(tmp_path, RESUME_SWEEP), overrides=["assoc.gate=4.0"])
    evaluated.clear()
    res = sw.run_sweep(changed, out_dir=out, progress=False, max_points=1, plots=False)
    assert res.skipped == 0 and res.evaluated == 1
    stale = list(out.glob("points.stale-*.csv"))
    assert len(stale) == 1 and comparable(sw.read_points_csv(stale[0])[1]) == comparable(rows_b)


def test_a_finished_sweep_cut_down_moves_the_dropped_rows_out_of_points_csv(tmp_path):
    """Values removed from a sweep that has finished: nothing is left to run, and the rows of the
    removed values still leave points.csv (for a stale file of their own, one per re-run)."""
    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        name: cut
        set: [sim.duration_s=5]
        params:
          noise.range_std_m: [0.05, 0.1, 0.2]
    """,
        )
    )
    out = tmp_path / "out"
    sw.run_sweep(spec, out_dir=out, progress=False, plots=False)
    cut = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        name: cut
        set: [sim.duration_s=5]
        params:
          noise.range_std_m: [0.05, 0.1]
    """,
        )
    )
    for _ in range(2):  # the second run has nothing more to move
        res = sw.run_sweep(cut, out_dir=out, progress=False, plots=False)
        assert res.evaluated == 0 and res.skipped == 2
        rows = sw.read_points_csv(out / "points.csv")[1]
        assert [r["noise.range_std_m"] for r in rows] == ["0.05", "0.1"]
        assert json.loads((out / "best.json").read_text())["points"] == 2
        stale = list(out.glob("points.stale-*.csv"))
        assert len(stale) == 1 and [r["noise.range_std_m"] for r in sw.read_points_csv(stale[0])[1]] == ["0.2"]


def test_a_nonfinite_point_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    from dslam.experiments import batch

    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        name: nan
        set: [sim.duration_s=10]
        points_per_chunk: 4
        params:
          noise.range_std_m: [0.05, 0.1, 0.2, 0.4]
    """,
        )
    )
    real = batch.BatchOutputs.finite
    monkeypatch.setattr(batch.BatchOutputs, "finite", lambda self, i: 7 if i == 1 else real(self, i))
    res = sw.run_sweep(spec, out_dir=tmp_path / "nan", progress=False, plots=False)
    assert [r["status"] for r in res.rows] == ["ok", "nonfinite at step 7 (t=0.200 s)", "ok", "ok"]
    assert res.rows[1]["landmark_rmse_m"] == "" and res.rows[1]["steps"] == "400"
    assert sw.read_points_csv(tmp_path / "nan" / "points.csv")[1] == res.rows
    assert res.best["metrics"]["landmark_rmse_m"]["evaluated"] == 3


def test_a_jcbb_sweep_keeps_frames_whole_and_equals_separate_runs(tmp_path):
    """assoc.mode jcbb needs every frame in one group: the sweep's stream keeps them whole (the
    default observation split, which the scan refuses for jcbb, splits this data), and each point
    gives what `dslam run` (execute) gives."""
    import jax.numpy as jnp

    from dslam.experiments.batch import device_stream
    from dslam.experiments.run import execute, load_data, summarize
    from dslam.filter.build import build_model
    from dslam.filter.scan import run_filter

    sets = [
        "sim.duration_s=6",
        "assoc.mode=jcbb",
        "sim.twin_beacons_m=1.0",
        "sim.clutter_per_frame=0.2",
        "filter.capacity=40",
    ]
    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            f"""
        name: jcbb
        set: [{", ".join(sets)}]
        points_per_chunk: 2
        params:
          noise.range_std_m: [0.05, 0.2]
    """,
        )
    )
    base = load_config(SIM, sets)
    seq = load_data(base)
    split = device_stream(seq.steps, jnp.float64, base.noise.use_stream_cov)
    with pytest.raises(ValueError, match="whole frame"):  # what the sweep used to scan
        run_filter(build_model(base), split, jnp.asarray(seq.pose0))
    sw._EVALUATORS.clear()
    res = sw.run_sweep(spec, out_dir=tmp_path / "jcbb", progress=False, plots=False)
    assert [r["status"] for r in res.rows] == ["ok", "ok"]
    for r, rs in zip(res.rows, (0.05, 0.2)):
        cfg = replace_path(base, "noise.range_std_m", rs)
        ref, rt, ct = execute(cfg, seq)
        want = summarize(seq, ref, rt, ct, assoc_mode="jcbb")
        assert float(r["ate_rmse_m"]) == pytest.approx(want["ate_rmse_m"], rel=1e-9)
        assert int(r["landmarks_matched"]) == want["landmarks_matched"]
        assert int(r["obs_update"]) == want["obs_update"] > 50


def test_a_point_whose_covariance_is_not_positive_definite_is_diverged_and_never_ranked(tmp_path):
    # noise.bearing_std_deg=1e-12: every number stays finite, but the update loses positive
    # definiteness to rounding (NIS of -1e22): the point is 'diverged', its metrics empty.
    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        name: pd
        set: [sim.duration_s=10]
        points_per_chunk: 2
        params:
          noise.bearing_std_deg: [1.0e-12, 1.0]
        metrics: [landmark_rmse_m, ate_rmse_m]
    """,
        )
    )
    res = sw.run_sweep(spec, out_dir=tmp_path / "pd", progress=False, plots=False)
    assert res.rows[0]["status"].startswith("diverged: ") and "not positive definite" in res.rows[0]["status"]
    assert res.rows[0].get("ate_rmse_m", "") == "" and res.rows[0].get("nis_mean", "") == ""
    assert res.rows[1]["status"] == "ok"
    for m in ("landmark_rmse_m", "ate_rmse_m"):
        assert res.best["metrics"][m]["point"] == 1 and res.best["metrics"][m]["not_ok"] == 1


# --------------------------------------------------------------------------- sharding


SHARD_SCRIPT = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from dslam.config import load_config, replace_path
from dslam.experiments.batch import BatchEvaluator, device_stream
from dslam.experiments.run import load_data
from dslam.filter.build import build_model
base = load_config(sys.argv[1], ["sim.duration_s=10"])
seq = load_data(base)
steps = device_stream(seq.steps, jnp.float64, True)
cfgs = [replace_path(replace_path(base, "noise.range_std_m", r), "noise.control_std", [0.1, s])
        for r in (0.05, 0.2, 0.5) for s in (0.5, 3.0)]
models = [build_model(c) for c in cfgs]
pose0 = jnp.asarray(seq.pose0)
multi = BatchEvaluator(models[0], steps, pose0, batch_size=6)
one = BatchEvaluator(models[0], steps, pose0, batch_size=6, devices=jax.devices()[:1])
a, b = multi(models), one(models)
rel = lambda x, y: float(np.max(np.abs(x - y) / (1.0 + np.abs(y))))  # relative above 1, absolute below
diff = max(rel(a.out[k], b.out[k]) for k in a.out)
diff = max(diff, rel(a.final.cov, b.final.cov), rel(a.final.mean, b.final.mean))
print(json.dumps({"devices": len(jax.devices()), "mesh": multi.num_devices, "batch": multi.batch_size,
                  "diff": diff, "same_decisions": bool(np.array_equal(a.out["decision"], b.out["decision"])),
                  "bitwise": bool(all(np.array_equal(a.out[k], b.out[k]) for k in a.out))}))
"""


def test_sharded_equals_one_device_in_a_subprocess():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-c", SHARD_SCRIPT, str(SIM)], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["devices"] == 4 and res["mesh"] == 4 and res["batch"] == 8  # 6 points padded to 8
    assert res["same_decisions"] and res["diff"] <= 1e-12, res


# --------------------------------------------------------------------------- CLI end to end


def test_cli_sweep_end_to_end(tmp_path, capsys):
    from dslam.cli import main

    sweep_file = ROOT / "configs" / "sweeps" / "sim_noise.yaml"
    out = tmp_path / "sim_noise"
    rc = main(["sweep", str(sweep_file), "--set", "sim.duration_s=15", "--out", str(out), "--points-per-chunk", "4"])
    assert rc == 0
    captured = capsys.readouterr()
    assert "[sweep] 12/12 points  100%" in captured.err and "ETA" in captured.err
    cols, rows = sw.read_points_csv(out / "points.csv")
    assert len(rows) == 12 and all(r["status"] == "ok" for r in rows)
    assert cols[:7] == [
        "point",
        "group",
        "status",
        "config_hash",
        "noise.range_std_m",
        "noise.control_std[1]",
        "sim.seed",
    ]
    assert {"landmark_rmse_m", "ate_rmse_m", "nees_mean", "obs_update", "runtime_s"} <= set(cols)
    assert {r["group"] for r in rows} == {"sim.seed=0", "sim.seed=1"}
    best = json.loads((out / "best.json").read_text())
    b = best["metrics"]["landmark_rmse_m"]
    assert b["value"] == min(float(r["landmark_rmse_m"]) for r in rows)
    assert set(b["values"]) == {"noise.range_std_m", "noise.control_std[1]", "sim.seed"}
    assert "mean_over_seeds" in b and best["complete"]
    assert (out / "sweep.yaml").read_text() == sweep_file.read_text()
    base = load_config(out / "base_config.yaml")
    info = json.loads((out / "sweep.json").read_text())
    from dslam.config import config_hash

    assert info["base_config_hash"] == config_hash(base) and base.sim.duration_s == 15
    plots = sorted(p.name for p in (out / "plots").iterdir())
    assert len(plots) == 6 and "landmark_rmse_m__noise.control_std_1.png" in plots
    assert "best landmark_rmse_m" in captured.out

    rc = main(["sweep", str(sweep_file), "--set", "sim.duration_s=15", "--out", str(out), "--no-progress"])
    assert rc == 0 and "12 already in" not in capsys.readouterr().err  # quiet, nothing to run
    assert sw.read_points_csv(out / "points.csv")[1] == rows

    assert main(["sweep", str(sweep_file), "--set", "noise.rang_std_m=1"]) == 2
    assert "noise.rang_std_m" in capsys.readouterr().err


# --------------------------------------------------------------------------- training points


LR_WIDTH = """
    name: lrw
    set: [train.epochs=1]
    metrics: [ate_rmse_m]
    params:
      train.lr: [0.01, 0.001]
      net.width: [4, 8]
"""


def test_learning_keys_dispatch_to_the_training_entry(tmp_path, monkeypatch):
    calls = []

    def train_from_config(cfg, out_dir, log=print):
        # test double: records the call; the number it returns is not a result of anything
        calls.append((cfg.train.lr, cfg.net.width, Path(out_dir)))
        return {"ate_rmse_m": cfg.train.lr * cfg.net.width, "history": [{"epoch": 0}], "best_epoch": 0}

    fake = types.ModuleType("dslam.learn.train")
    fake.train_from_config = train_from_config
    monkeypatch.setitem(sys.modules, "dslam.learn.train", fake)
    spec = sw.load_sweep(write_sweep(tmp_path, LR_WIDTH))
    assert spec.training
    res = sw.run_sweep(spec, out_dir=tmp_path / "lrw", progress=False, plots=False)
    assert [(lr, w) for lr, w, _ in calls] == [(0.01, 4), (0.01, 8), (0.001, 4), (0.001, 8)]
    assert [d.name for _, _, d in calls] == ["p00000", "p00001", "p00002", "p00003"]
    assert all(d.parent == tmp_path / "lrw" / "runs" for _, _, d in calls)
    assert res.evaluated == 4 and res.best["metrics"]["ate_rmse_m"]["point"] == 2
    cols, rows = sw.read_points_csv(tmp_path / "lrw" / "points.csv")
    assert "history" not in cols and rows[1]["best_epoch"] == "0"
    assert rows[1]["group"] == "train.lr=0.01,net.width=8"


def test_training_sweep_without_an_entry_point_fails_before_running(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dslam.learn.train", types.ModuleType("dslam.learn.train"))
    spec = sw.load_sweep(write_sweep(tmp_path, LR_WIDTH))
    with pytest.raises(sw.SweepError, match="train_from_config"):
        sw.run_sweep(spec, out_dir=tmp_path / "lrw", progress=False)
    assert not (tmp_path / "lrw" / "points.csv").exists()


def test_training_fallback_trains_then_evaluates_the_best_checkpoint(tmp_path, monkeypatch):
    calls = []
    fake = types.ModuleType("dslam.learn.train")
    fake.train = lambda cfg, out_dir, log=print: calls.append(("train", Path(out_dir))) or {"best_loss": 0.5}
    fake.evaluate = lambda cfg, ck, spec=None, out_dir=None, log=print: (
        calls.append(("eval", Path(ck), spec)) or {"ate_rmse_m": 1.0}
    )
    monkeypatch.setitem(sys.modules, "dslam.learn.train", fake)
    spec = sw.load_sweep(write_sweep(tmp_path, LR_WIDTH), overrides=["train.val_data=[sim:1]"])
    res = sw.run_sweep(spec, out_dir=tmp_path / "lrw", progress=False, max_points=1, plots=False)
    from dslam.learn import checkpoint as ckpt

    run_dir = tmp_path / "lrw" / "runs" / "p00000"
    assert calls == [("train", run_dir), ("eval", run_dir / ckpt.BEST, "sim:1")]  # held-out data
    assert res.rows[0]["train_best_loss"] == "0.5" and res.rows[0]["ate_rmse_m"] == "1.0"
    assert res.rows[0]["eval_data"] == "sim:1"


# --------------------------------------------------------------------------- several processes


def test_two_processes_with_jax_distributed_match_one_process(tmp_path):
    import socket

    sweep_file = write_sweep(
        tmp_path,
        """
        name: mp
        set: [sim.duration_s=10]
        params:
          noise.range_std_m: [0.05, 0.1, 0.2]
          noise.bearing_std_deg: [0.5, 2.0]
    """,
    )
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = tmp_path / "multi"
    cmd = [
        sys.executable,
        "-m",
        "dslam.cli",
        "sweep",
        str(sweep_file),
        "--out",
        str(out),
        "--no-progress",
        "--coordinator",
        f"localhost:{port}",
        "--num-processes",
        "2",
        "--process-id",
    ]
    procs = [
        subprocess.Popen(cmd + [str(i)], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(2)
    ]
    results = [p.communicate(timeout=300) for p in procs]
    for p, (_, e) in zip(procs, results):
        assert p.returncode == 0, e[-3000:]
    single = sw.run_sweep(sw.load_sweep(sweep_file), out_dir=tmp_path / "single", progress=False, plots=False)
    cols, rows = sw.read_points_csv(out / "points.csv")
    assert len(rows) == 6
    assert_rows_close(rows, single.rows)
    info = json.loads((out / "sweep.json").read_text())
    assert info["processes"] == 2 and info["devices"] == 4
