"""Bad input and faults as a hostile user makes them (issue 29): every case ends in exit status 2
with a message that names the file and the field (or, where dropping is the documented
behaviour, a count in summary.json), never a Python traceback and never a silent wrong number.

Most cases call ``dslam.cli.main`` in-process on tiny files written under ``tmp_path`` and fail
before any filter is compiled; a few run the filter (short simulator / synthetic datasets), and
three run ``python -m dslam.cli`` to show the same end to end. Cases by outcome are listed in
docs/hostile_inputs.md.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from dslam.cli import main
from dslam.data.carpark import NUM_BEAMS
from dslam.data.stream import GroundTruth, Sequence, Steps
from dslam.experiments import sweep as sw
from dslam.io import publish_dir, staging_dir
from dslam.pipeline import load as load_mod
from dslam.pipeline.health import input_checks

from test_data_carpark import write_carpark
from test_data_utias import RAW_T0, write_dataset
from test_data_victoria import OBS_INFO, full_lines, noassoc_lines, write, write_aa3

ROOT = Path(__file__).resolve().parents[2]
SIM = str(ROOT / "configs" / "sim.yaml")
UTIAS = str(ROOT / "configs" / "utias.yaml")
VP = str(ROOT / "configs" / "victoria_park.yaml")
CARPARK = str(ROOT / "configs" / "carpark_thesis.yaml")
CKPT = ROOT / "results" / "sim_learn" / "checkpoint.eqx"
SHORT = ["--set", "sim.duration_s=3", "--set", "output.plots=false"]


def cli(capsys, argv):
    """(exit status, stderr) of ``dslam ARGV`` in-process; never a traceback."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err, out + err
    return rc, err


def refused(capsys, argv, *needles):
    """``dslam ARGV`` exits 2 and its message holds every needle (file, field, fix)."""
    rc, err = cli(capsys, argv)
    assert rc == 2, (rc, err)
    for n in needles:
        assert n in err, (n, err)
    return err


@pytest.fixture
def no_data(monkeypatch):
    """Fail the test if any dataset is loaded (the refusal must come first)."""
    monkeypatch.setattr(load_mod, "load_sequence", lambda *a, **k: pytest.fail("the data were loaded"))
    monkeypatch.setattr(load_mod, "simulate", lambda *a, **k: pytest.fail("the simulator ran"))


def cfg_file(tmp_path, body, name="c.yaml", raw: bytes = None) -> Path:
    p = tmp_path / name
    if raw is not None:
        p.write_bytes(raw)
    else:
        p.write_text(textwrap.dedent(body))
    return p


# =========================================================================== configs

CONFIG_CASES = {  # case: (file bytes, needles besides the file name)
    "latin-1 degree sign": (b"name: t\nnoise:\n  bearing_std_deg: 1.0  # 1\xb0\n", ["not UTF-8", "line 3", "UTF-8"]),
    "binary file": (b"\x7fELF\x02\x01\x01\x00\x00\x00", ["binary file"]),
    "empty file": (b"", ["the file is empty"]),
    "only comments": (b"# nothing here\n\n", ["the file is empty"]),
    "empty mapping": (b"{}\n", ["the file is empty"]),
    "unknown key": (b"noise:\n  rang_std_m: 0.1\n", ["noise.rang_std_m"]),
    "wrong type": (b"noise:\n  range_std_m: fast\n", ["noise.range_std_m"]),
    "negative std": (b"noise:\n  range_std_m: -0.1\n", ["noise.range_std_m"]),
    "control_std too short": (
        b"noise:\n  control_std: [0.1]\n",
        ["noise.control_std", "motion.model 'ackermann' needs 2"],
    ),
    "control_std too long for se2": (
        b"motion:\n  model: se2\nnoise:\n  control_std: [0.1, 1.0]\n",
        ["noise.control_std", "needs 3"],
    ),
    "init_std length": (b"noise:\n  init_std: [0.1, 0.2]\n", ["noise.init_std"]),
    "invalid YAML": (b"noise: [1, 2\n", ["invalid YAML"]),
    "top-level list": (b"- 1\n- 2\n", ["top level must be a mapping"]),
    "bad choice": (b"assoc:\n  mode: psychic\n", ["assoc.mode"]),
    "gate order": (b"assoc:\n  gate: 50\n  new_gate: 10\n", ["assoc.new_gate"]),
    "missing base": (b"base: nowhere.yaml\nname: t\n", ["base file 'nowhere.yaml' not found"]),
    "NaN value": (b"noise:\n  range_std_m: .nan\n", ["noise.range_std_m"]),
    "duplicate key": (b"name: a\nname: b\n", ["name"]),
}


@pytest.mark.parametrize("case", list(CONFIG_CASES))
def test_bad_config_file(tmp_path, capsys, no_data, case):
    raw, needles = CONFIG_CASES[case]
    p = cfg_file(tmp_path, None, raw=raw)
    out = tmp_path / "out"
    refused(capsys, ["run", p, "--out", out], os.path.normpath(p), *needles)
    assert not out.exists()  # refused before any work: nothing written


def test_config_that_is_a_folder_or_missing(tmp_path, capsys, no_data):
    (tmp_path / "d.yaml").mkdir()
    refused(capsys, ["run", tmp_path / "d.yaml"], "d.yaml", "is a folder")
    refused(capsys, ["run", tmp_path / "none.yaml"], "none.yaml", "not found")


def test_non_utf8_base_file_names_the_base(tmp_path, capsys, no_data):
    cfg_file(tmp_path, None, name="base.yaml", raw=b"name: caf\xe9\n")
    p = cfg_file(tmp_path, "base: base.yaml\nnoise:\n  range_std_m: 0.2\n")
    refused(capsys, ["run", p], "base.yaml", "not UTF-8", "line 1")


@pytest.mark.parametrize(
    "sets, needle",
    [
        (["assoc.gatee=3"], "assoc.gatee"),
        (["noise.range_std_m=fast"], "noise.range_std_m"),
        (["noise.control_std=[0.1]"], "noise.control_std"),
        (["data.max_time_s=-5"], "data.max_time_s"),
    ],
)
def test_bad_set_override(capsys, no_data, sets, needle):
    refused(capsys, ["run", SIM, *[x for s in sets for x in ("--set", s)]], needle)


def test_unknown_dataset_spec(capsys, tmp_path):
    refused(capsys, ["run", SIM, "--data", "kitti/00", "--out", tmp_path / "o"], "kitti/00")


# =========================================================================== outputs


@pytest.mark.parametrize("command", ["run", "sweep", "train", "eval"])
def test_out_that_is_a_file_is_refused_before_any_work(tmp_path, capsys, no_data, command):
    f = tmp_path / "afile"
    f.write_text("x")
    sweep = cfg_file(tmp_path, f"base: {SIM}\nparams:\n  noise.range_std_m: [0.1]\n", name="s.yaml")
    argv = {
        "run": ["run", SIM],
        "sweep": ["sweep", sweep],
        "train": ["train", str(ROOT / "configs/sim_learn.yaml")],
        "eval": ["eval", "--checkpoint", CKPT],
    }[command]
    refused(capsys, argv + ["--out", f], f"--out {f}", "is a file")
    refused(capsys, argv + ["--out", f / "sub"], f"{f} is a file")
    assert f.read_text() == "x"


def test_out_in_a_folder_that_cannot_be_written(tmp_path, capsys, no_data):
    if os.geteuid() == 0:  # root writes through permission bits: use /sys
        target = Path("/sys/dslam_hostile_probe")
        if os.access("/sys", os.W_OK) and not Path("/sys").is_dir():
            pytest.skip("no unwritable folder")
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        target = ro / "out"
    refused(capsys, ["run", SIM, "--out", target], str(target), "cannot write in")


def test_default_output_folder_under_a_file(tmp_path, capsys, no_data):
    f = tmp_path / "root"
    f.write_text("x")
    refused(capsys, ["run", SIM, "--set", f"output.root={f}"], "output folder", f"{f} is a file")
    sweep = cfg_file(
        tmp_path, f"base: {SIM}\nset: [output.root={f}]\nparams:\n  noise.range_std_m: [0.1]\n", name="s.yaml"
    )
    refused(capsys, ["sweep", sweep], "output folder", f"{f} is a file")


def test_a_rerun_leaves_one_consistent_set(tmp_path):
    # publish_dir: the new set replaces the old; files the run owns but did not write go; the rest stays
    out = tmp_path / "run"
    out.mkdir()
    for name in ("summary.json", "map.png", "table_5_2.md", "notes.txt"):
        (out / name).write_text("old")
    stage = staging_dir(out)
    assert stage.parent == out.parent and stage.name.startswith(".run.staging-")
    (stage / "summary.json").write_text("new")
    (stage / "trajectory.npz").write_text("new")
    publish_dir(stage, out, owned=("summary.json", "trajectory.npz", "map.png", "table_5_2.md"))
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "summary.json", "trajectory.npz"]
    assert (out / "summary.json").read_text() == "new" and not stage.exists()


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_rerun_without_plots_removes_the_old_map_and_a_crash_keeps_the_old_set(tmp_path, capsys, monkeypatch):
    out = tmp_path / "sim"
    rc, _ = cli(capsys, ["run", SIM, "--set", "sim.duration_s=3", "--out", out])
    assert rc == 0 and (out / "map.png").exists()
    old = (out / "summary.json").read_text()
    import dslam.pipeline.outputs as outputs

    def crash(*a, **k):  # "kill -9 while map.png is drawn"
        raise KeyboardInterrupt

    monkeypatch.setattr(outputs, "plot_map", crash)
    with pytest.raises(KeyboardInterrupt):
        main(["run", SIM, "--set", "sim.duration_s=3", "--set", "noise.range_std_m=0.2", "--out", str(out)])
    assert (out / "summary.json").read_text() == old and (out / "map.png").exists()  # the old set, whole
    assert not [p for p in tmp_path.iterdir() if ".staging-" in p.name]
    monkeypatch.undo()
    rc, _ = cli(capsys, ["run", SIM, *SHORT, "--out", out])
    assert rc == 0 and not (out / "map.png").exists() and (out / "summary.json").read_text() != old


# =========================================================================== checkpoints


def _cut(tmp_path, n, name="cut.eqx"):
    data = CKPT.read_bytes()
    p = tmp_path / name
    p.write_bytes(data[:n] if n >= 0 else data[: len(data) + n])
    return p


@pytest.mark.parametrize(
    "cut, needle",
    [
        (3000, "truncated"),  # inside the JSON header
        (-500, "truncated"),  # inside the parameters
        (4, "truncated"),  # inside the magic
        (0, "not a dslam checkpoint"),
    ],
)
def test_cut_checkpoint(tmp_path, capsys, cut, needle):
    p = _cut(tmp_path, cut)
    refused(capsys, ["eval", "--checkpoint", p, "--out", tmp_path / "e"], str(p), needle)
    refused(capsys, ["eval", "--config", SIM, "--checkpoint", p, "--out", tmp_path / "e"], str(p), needle)


def test_checkpoint_that_is_not_one_or_is_missing(tmp_path, capsys):
    p = tmp_path / "x.eqx"
    p.write_bytes(os.urandom(200))
    refused(capsys, ["eval", "--checkpoint", p], str(p), "not a dslam checkpoint")
    refused(capsys, ["eval", "--checkpoint", tmp_path / "none.eqx"], "none.eqx", "does not exist")
    refused(capsys, ["eval", "--checkpoint", tmp_path], str(tmp_path), "is a folder")


def test_resume_from_a_truncated_or_missing_last_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    learn = str(ROOT / "configs" / "sim_learn.yaml")
    refused(capsys, ["train", learn, "--resume", "--out", run], "--resume: no", "last.eqx")
    (run / "last.eqx").write_bytes(CKPT.read_bytes()[:3000])  # cut inside its header
    refused(capsys, ["train", learn, "--resume", "--out", run], "last.eqx", "truncated")


def test_train_afresh_keeps_the_previous_run_until_its_own_first_checkpoint(tmp_path, monkeypatch):
    from dslam.config import load_config
    from dslam.learn import loop

    run = tmp_path / "run"
    run.mkdir()
    old = {n: f"old {n}".encode() for n in ("checkpoint.eqx", "last.eqx", "train_log.csv", "train_summary.json")}
    for n, b in old.items():
        (run / n).write_bytes(b)

    def crash(*a, **k):  # a crash in the first optimiser step
        raise RuntimeError("crash")

    monkeypatch.setattr(loop, "train_step", crash)
    cfg = load_config(str(ROOT / "configs" / "sim_learn.yaml"), ["sim.duration_s=6", "train.epochs=1"])
    with pytest.raises(RuntimeError, match="crash"):
        loop.train(cfg, out_dir=run, log=lambda *a: None)
    kept = [p for p in run.iterdir() if p.name.startswith("previous_run-")]
    assert len(kept) == 1 and {n: (kept[0] / n).read_bytes() for n in old} == old
    assert not (run / "last.eqx").exists()  # never named as the new run's checkpoint


# =========================================================================== sweeps


def test_sweep_files(tmp_path, capsys, no_data):
    bad = cfg_file(tmp_path, None, name="s.yaml", raw=b"name: s\nparams:\n  noise.range_std_m: [0.1]  # \xb5m\n")
    refused(capsys, ["sweep", bad], "s.yaml", "not UTF-8", "line 3")
    empty = cfg_file(tmp_path, "", name="e.yaml")
    refused(capsys, ["sweep", empty], "e.yaml", "top level must be a mapping")
    unk = cfg_file(tmp_path, f"base: {SIM}\nparamz: {{}}\n", name="u.yaml")
    refused(capsys, ["sweep", unk], "u.yaml", "paramz")
    key = cfg_file(tmp_path, f"base: {SIM}\nparams:\n  noise.rang_std_m: [0.1]\n", name="k.yaml")
    refused(capsys, ["sweep", key], "k.yaml", "noise.rang_std_m")
    refused(capsys, ["sweep", tmp_path / "none.yaml"], "none.yaml", "not found")


def test_sweep_best_skips_a_degenerate_landmark_match(tmp_path):
    spec = sw.load_sweep(
        cfg_file(
            tmp_path,
            f"base: {SIM}\nmetrics: [landmark_aligned_rmse_m]\nparams:\n  noise.range_std_m: [0.1, 0.2]\n",
            name="s.yaml",
        )
    )
    row = {"group": "", "status": "ok", "landmarks_true": "15", "landmarks_estimated": "15"}
    rows = [
        dict(row, point="0", landmark_aligned_rmse_m="0.003", landmarks_matched="2", **{"noise.range_std_m": "0.1"}),
        dict(row, point="1", landmark_aligned_rmse_m="0.05", landmarks_matched="15", **{"noise.range_std_m": "0.2"}),
    ]
    b = sw.best_points(spec, rows)["metrics"]["landmark_aligned_rmse_m"]
    assert b["point"] == 1 and b["undefined"] == 1


# =========================================================================== numerics


def test_tiny_noise_is_a_named_divergence(tmp_path, capsys):
    out = tmp_path / "o"
    refused(
        capsys,
        ["run", SIM, *SHORT, "--set", "noise.range_std_m=1e-12", "--set", "noise.bearing_std_deg=1e-12", "--out", out],
        "diverged",
        "not positive definite",
        "noise.range_std_m",
    )
    assert not (out / "summary.json").exists()


def _seq(truth_mask, truth_pose=None, z_mask=None, T=100):
    t = 0.1 * np.arange(1, T + 1)
    pose = np.stack([t, np.sin(t), 0 * t], 1)
    zm = np.ones((T, 1), bool) if z_mask is None else z_mask
    steps = Steps(
        t=t, dt=np.full(T, 0.1), u=np.zeros((T, 2)), z=np.zeros((T, 1, 2)), z_mask=zm, z_id=np.zeros((T, 1), np.int32)
    )
    truth = GroundTruth(
        pose=pose if truth_pose is None else truth_pose,
        pose_mask=truth_mask,
        heading_mask=truth_mask,
        landmarks=np.zeros((0, 2)),
        landmark_ids=np.zeros(0, np.int64),
    )
    return Sequence(
        name="synthetic", steps=steps, pose0=pose[0], control="ackermann", truth=truth, report={"dropped_rows": 3}
    )


def test_truth_coverage_is_reported_and_partial_truth_warned():
    full = input_checks(_seq(np.ones(100, bool)), {})
    assert full["truth_steps_fraction"] == 1.0 and full["warnings"] == [] and full["data_report"] == {"dropped_rows": 3}
    half = input_checks(_seq(np.arange(100) < 50), {})
    assert half["truth_steps_fraction"] == 0.5 and half["truth_span_fraction"] < 0.5
    assert any("covers only" in w and "50 of 100 steps" in w for w in half["warnings"])


def test_truth_inconsistent_with_the_run_is_warned():
    s = input_checks(_seq(np.ones(100, bool)), {"ate_rmse_m": 50.0, "nees_mean": 7139.0, "nees_hi": 9.35})
    assert any("inconsistent" in w and "spread" in w and "NEES" in w for w in s["warnings"])
    ok = input_checks(_seq(np.ones(100, bool)), {"ate_rmse_m": 0.3, "nees_mean": 4.0, "nees_hi": 9.35})
    assert ok["warnings"] == []


def test_no_observations_is_warned_and_counted():
    s = input_checks(_seq(np.ones(100, bool), z_mask=np.zeros((100, 1), bool)), {})
    assert s["observations"] == 0 and any("dead reckoning only" in w for w in s["warnings"])


# =========================================================================== UTIAS (resampled and raw)

U = "utias/MRCLAM_Dataset7/Robot1"


def _utias(tmp_data_root, capsys, *needles, **kw):
    write_dataset(tmp_data_root, **kw)
    return refused(capsys, ["run", UTIAS, "--data", U, "--out", tmp_data_root / "o"], *needles)


def _edit(name, fn):
    def mutate(files):
        files[name] = fn(files[name])

    return mutate


UTIAS_CASES = {
    "missing odometry": (
        dict(mutate=lambda f: f.update({"Robot1_Odometry.dat": None})),
        ["Robot1_Odometry.dat", "not found", "DSLAM_DATA"],
    ),
    "missing barcodes": (dict(mutate=lambda f: f.update({"Barcodes.dat": None})), ["Barcodes.dat", "not found"]),
    "column count": (
        dict(mutate=_edit("Robot1_Odometry.dat", lambda s: s.replace("0.1 0.05\n", "0.1\n", 1))),
        ["Robot1_Odometry.dat", "line 1", "2 columns, expected 3"],
    ),
    "not a number": (
        dict(mutate=_edit("Robot1_Groundtruth.dat", lambda s: s.replace("\n", " \n").replace(s.split()[1], "abc", 1))),
        ["Robot1_Groundtruth.dat", "field 'x'", "not a number"],
    ),
    "NaN": (
        dict(mutate=_edit("Robot1_Odometry.dat", lambda s: s.replace(" 0.1 ", " nan ", 1))),
        ["Robot1_Odometry.dat", "field 'v'", "NaN or inf"],
    ),
    "measurement time backwards": (
        dict(meas=[(0.5, 72, 1.0, 0.0), (0.3, 72, 1.0, 0.0)]),
        ["Robot1_Measurement.dat", "field 'time' goes backwards at line 2 (row 1)"],
    ),
    "latin-1 in measurements": (dict(mutate=_edit("Robot1_Measurement.dat", lambda s: s + "# r\xe9sum\xe9\n")), None),
    "binary odometry": (
        dict(mutate=lambda f: f.update({"Robot1_Odometry.dat": "0 0.1 0.05\n\0\0\0\n"})),
        ["Robot1_Odometry.dat", "binary"],
    ),
    "skipped grid row": (
        dict(
            mutate=_edit(
                "Robot1_Odometry.dat", lambda s: "".join(x for i, x in enumerate(s.splitlines(True)) if i != 50)
            )
        ),
        ["Robot1_Odometry.dat", "line 51 (row 50) field 'time'", "not on the 0.02 s grid"],
    ),
    "barcode not an integer": (dict(meas=[(0.5, 72.5, 1.0, 0.0)]), ["Robot1_Measurement.dat", "field 'barcode'"]),
    "raw times backwards": (
        dict(
            mutate=lambda f: f.update(
                {"Robot1_Odometry.dat": "".join(f"{RAW_T0 + a:.3f} 0.1 0.0\n" for a in (0.0, 0.02, 0.01, 0.04))}
            )
        ),
        ["Robot1_Odometry.dat", "field 'time' goes backwards at line 3 (row 2)"],
    ),
}


@pytest.mark.parametrize("case", list(UTIAS_CASES))
def test_utias_bad_files(tmp_data_root, capsys, case):
    kw, needles = UTIAS_CASES[case]
    if needles is None:  # non-UTF-8 bytes: written as Latin-1
        write_dataset(tmp_data_root, **kw)
        p = tmp_data_root / "utias" / "MRCLAM_Dataset7" / "Robot1_Measurement.dat"
        p.write_bytes(p.read_text().encode("latin-1"))
        refused(
            capsys, ["run", UTIAS, "--data", U, "--out", tmp_data_root / "o"], "Robot1_Measurement.dat", "not UTF-8"
        )
        return
    _utias(tmp_data_root, capsys, *needles, **kw)


def test_utias_unknown_robot(tmp_data_root, capsys):
    write_dataset(tmp_data_root)
    refused(capsys, ["run", UTIAS, "--data", "utias/MRCLAM_Dataset7/Robot4", "--out", tmp_data_root / "o"], "Robot4")


def test_utias_empty_measurement_file_is_warned_and_counted(tmp_data_root, capsys):
    import json

    write_dataset(tmp_data_root, mutate=lambda f: f.update({"Robot1_Measurement.dat": ""}))
    out = tmp_data_root / "o"
    rc, err = cli(capsys, ["run", UTIAS, "--data", U, "--set", "output.plots=false", "--out", out])
    s = json.loads((out / "summary.json").read_text())
    assert rc == 0 and s["observations"] == 0 and s["data_report"]["measurement_rows"] == 0
    assert any("Robot1_Measurement.dat" in w and "dead reckoning only" in w for w in s["warnings"])


def test_utias_half_ground_truth_is_reported(tmp_data_root, capsys):
    import json

    t = 0.02 * np.arange(100)
    write_dataset(tmp_data_root, gt=[(ti, 0.1 * ti, -0.2 * ti, 0.3 + 0.05 * ti) for ti in t])  # 100 of 200 rows
    out = tmp_data_root / "o"
    rc, err = cli(capsys, ["run", UTIAS, "--data", U, "--set", "output.plots=false", "--out", out])
    s = json.loads((out / "summary.json").read_text())
    assert rc == 0 and 0.4 < s["truth_steps_fraction"] < 0.6
    assert any("covers only" in w for w in s["warnings"])


# =========================================================================== Victoria Park g2o


def _g2o(tmp_data_root, capsys, lines, *needles, variant="full"):
    write(tmp_data_root, f"victoriaPark-{variant}.g2o", lines)
    return refused(
        capsys,
        ["run", VP, "--data", f"victoria_park/{variant}", "--out", tmp_data_root / "o"],
        f"victoriaPark-{variant}.g2o",
        *needles,
    )


def _with(edit):
    L = full_lines()
    edit(L)
    return L


G2O_CASES = {
    "unknown tag": (lambda L: L.insert(3, "EDGE_SE2_XYZ 2 3 1 1 4 1 2"), ["line 4: unknown tag 'EDGE_SE2_XYZ'"]),
    "undeclared landmark": (
        lambda L: L.append(f"EDGE_SE2_XY 2 77 1 1 {OBS_INFO}"),
        ["line 15: observation of landmark 77", "VERTEX_XY"],
    ),
    "undeclared pose": (lambda L: L.append(f"EDGE_SE2_XY 9 3 1 1 {OBS_INFO}"), ["line 15: observation of pose 9"]),
    "duplicate pose vertex": (lambda L: L.insert(1, "VERTEX_SE2 0 1 0 0"), ["line 2: VERTEX_SE2 id 0 declared twice"]),
    "duplicate landmark vertex": (
        lambda L: L.insert(7, "VERTEX_XY 3 11 5"),
        ["line 8: VERTEX_XY id 3 declared twice (first on line 4)"],
    ),
    "id both pose and landmark": (lambda L: L.insert(7, "VERTEX_XY 2 11 5"), ["VERTEX_XY id 2 is also a VERTEX_SE2"]),
    "short line": (lambda L: L.__setitem__(8, "EDGE_SE2 1 2 1 0 0.1 100 0 0"), ["line 9: EDGE_SE2 has 8 fields"]),
    "NaN": (lambda L: L.__setitem__(9, f"EDGE_SE2_XY 2 3 nan 4 {OBS_INFO}"), ["line 10: EDGE_SE2_XY has NaN"]),
    "information not PD": (
        lambda L: L.__setitem__(7, "EDGE_SE2 0 1 1 0 0 100 0 0 -500 0 500"),
        ["line 8: EDGE_SE2 information matrix is not positive definite"],
    ),
}


@pytest.mark.parametrize("case", list(G2O_CASES))
def test_g2o_bad_lines(tmp_data_root, capsys, case):
    edit, needles = G2O_CASES[case]
    _g2o(tmp_data_root, capsys, _with(edit), *needles)


def test_g2o_not_utf8(tmp_data_root, capsys):
    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    p = tmp_data_root / "victoria_park" / "victoriaPark-full.g2o"
    p.write_bytes(p.read_bytes() + "# caf\xe9\n".encode("latin-1"))
    refused(capsys, ["run", VP, "--out", tmp_data_root / "o"], "victoriaPark-full.g2o", "line 15", "not UTF-8")


def test_noassoc_with_known_association_names_the_fix(tmp_data_root, capsys):
    write(tmp_data_root, "victoriaPark-noassoc.g2o", noassoc_lines())
    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    refused(
        capsys,
        ["run", VP, "--data", "victoria_park/noassoc", "--out", tmp_data_root / "o"],
        "victoria_park/noassoc",
        "assoc.mode is 'known'",
        "assoc.mode=nn",
        "assoc.mode=jcbb",
    )


# =========================================================================== Victoria Park aa3 .mat

AA3 = ["--data", "victoria_park/aa3", "--set", "motion.model=ackermann", "--set", "noise.control_std=[0.5, 5.0]"]


def _nan_la(dr, gps):
    gps["La_m"][17, 0] = np.nan


def _back(dr, gps):
    dr["time"][33, 0] = dr["time"][30, 0]


def _short(dr, gps):
    dr["speed"] = dr["speed"][:-1]


AA3_CASES = {
    "missing variable": (dict(skip=("steering",)), ["aa3_dr.mat", "has no variable 'steering'"]),
    "NaN": (dict(mutate=_nan_la), ["aa3_gpsx.mat", "field 'La_m' has NaN or inf at row 17"]),
    "time not increasing": (dict(mutate=_back), ["aa3_dr.mat", "field 'time' does not increase at row 33"]),
    "lengths differ": (dict(mutate=_short), ["aa3_dr.mat", "different lengths"]),
}


@pytest.mark.parametrize("case", list(AA3_CASES))
def test_aa3_bad_files(tmp_data_root, capsys, case):
    kw, needles = AA3_CASES[case]
    write_aa3(tmp_data_root, **kw)
    refused(capsys, ["run", VP, *AA3, "--out", tmp_data_root / "o"], *needles)


def test_aa3_not_a_mat_file(tmp_data_root, capsys):
    write_aa3(tmp_data_root)
    (tmp_data_root / "victoria_park" / "aa3_dr.mat").write_bytes(b"MATLAB? no" * 10)
    refused(capsys, ["run", VP, *AA3, "--out", tmp_data_root / "o"], "aa3_dr.mat", "MAT file")


# =========================================================================== car park .mat


def _cp(tmp_data_root, capsys, *needles, **kw):
    write_carpark(tmp_data_root, **kw)
    return refused(capsys, ["run", CARPARK, "--data", "carpark", "--out", tmp_data_root / "o"], *needles)


def _laser_nan(d):
    d["Laser"][7, 100] = np.nan


def _steer_nan(d):
    d["Steering"][0, 11] = np.inf


def _time_back(d):
    d["TimeLaser"][0, 5] = d["TimeLaser"][0, 3]


def test_carpark_nan_in_laser_names_the_row_and_column_briefly(tmp_data_root, capsys):
    err = _cp(
        tmp_data_root,
        capsys,
        "data_set.mat",
        "'Laser' has NaN or inf at row 7",
        f"1 of {NUM_BEAMS} values, the first at column 100",
        mutate=_laser_nan,
    )
    assert len(err) < 400, err  # not all 361 values


@pytest.mark.parametrize(
    "kw, needles",
    [
        (dict(mutate=_steer_nan), ["data_set.mat", "'Steering' has NaN or inf at row 11"]),
        (dict(mutate=_time_back), ["data_set.mat", "TimeLaser"]),
        (dict(skip=("Velocity",)), ["data_set.mat", "Velocity"]),
        (dict(skip=("beac_juan3.mat",)), ["beac_juan3.mat", "not found"]),
    ],
)
def test_carpark_bad_files(tmp_data_root, capsys, kw, needles):
    _cp(tmp_data_root, capsys, *needles, **kw)


def test_carpark_corrupt_mat(tmp_data_root, capsys):
    write_carpark(tmp_data_root)
    (tmp_data_root / "carpark" / "data_set.mat").write_bytes(os.urandom(300))
    refused(capsys, ["run", CARPARK, "--data", "carpark", "--out", tmp_data_root / "o"], "data_set.mat", "MAT file")


# =========================================================================== end to end, no traceback


@pytest.mark.parametrize(
    "make, needle",
    [
        (
            lambda d: ["run", cfg_file(d, None, raw=b"name: t\nsensor:\n  bearing_offset_deg: 90  # 90\xb0\n")],
            "not UTF-8",
        ),
        (lambda d: ["run", SIM, "--out", cfg_file(d, "x")], "is a file"),
        (lambda d: ["eval", "--checkpoint", _cut(d, -500)], "truncated"),
    ],
)
def test_subprocess_exit_2_and_no_traceback(tmp_path, make, needle):
    argv = [str(a) for a in make(tmp_path)]
    env = dict(os.environ, PYTHONPATH=str(ROOT), DSLAM_CPUS="1")
    p = subprocess.run(
        [sys.executable, "-m", "dslam.cli", *argv], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300
    )
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr + p.stdout and needle in p.stderr, p.stderr
