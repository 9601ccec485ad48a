"""Training through the filter (dslam.learn.train), checkpoints, resume, NaN stop, CLI.

One short simulator setup (20 s, injected steering bias and speed scale error) is
shared by every test, so the jitted train step compiles once per session.
"""

from __future__ import annotations

import csv
import re
import json

import jax


import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dslam.cli import main  # noqa: E402
from dslam.config import load_config, replace_path  # noqa: E402
from dslam.filter.build import effective_defer_new  # noqa: E402
from dslam.learn.evaluation import trained_deferral, trained_mode  # noqa: E402
from dslam.learn import checkpoint as ckpt  # noqa: E402
from dslam.learn import loop as loop_mod  # noqa: E402  (monkeypatch a name where it is used)
from dslam.learn import setup as setup_mod  # noqa: E402
from dslam.learn import train as train_mod  # noqa: E402
from dslam.learn.windows import WindowSet, epoch_plan, make_windows  # noqa: E402
from helpers_sim import learn_config_text  # noqa: E402

EPOCHS = 4


@pytest.fixture(scope="module")
def cfg_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("learn_cfg") / "learn.yaml"
    p.write_text(learn_config_text("learn_test", EPOCHS))
    return str(p)


@pytest.fixture(scope="module")
def cfg(cfg_path):
    return load_config(cfg_path)


@pytest.fixture(scope="module")
def full_run(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    summary = train_mod.train(cfg, out_dir=out, log=lambda *a: None)
    return out, summary


def _rows(out):
    with open(out / "train_log.csv") as f:
        return list(csv.DictReader(f))


def test_training_reduces_loss_and_moves_bias_and_scale(full_run):
    out, summary = full_run
    hist = summary["history"]
    assert len(hist) == EPOCHS
    assert hist[-1]["train_loss"] < 0.5 * hist[0]["train_loss"]
    assert min(h["val_loss"] for h in hist) < hist[0]["val_loss"]
    mot = summary["learned_last"]["motion"]
    s, b = mot["speed"]["equiv_scale_error"], mot["steer"]["equiv_bias"]
    # injected: +5 % speed scale error, +2 deg steering bias; start: 0 and 0
    assert 0.0 < s < 0.15, s
    assert 0.5 < b < 3.5, b
    assert (out / "checkpoint.eqx").exists() and (out / "last.eqx").exists()
    assert (out / "train_summary.json").exists() and (out / "config.yaml").exists()
    rows = _rows(out)
    assert [int(r["epoch"]) for r in rows] == list(range(1, EPOCHS + 1))
    assert {"train_loss", "val_loss", "lr", "seconds", "speed_scale_err", "steer_bias"} <= set(rows[0])


def test_resume_equals_uninterrupted(full_run, cfg, tmp_path):
    out, summary = full_run
    first = train_mod.train(cfg, out_dir=tmp_path, log=lambda *a: None, stop_after=2)
    assert len(first["history"]) == 2
    header, _ = ckpt.read_header(tmp_path / "last.eqx")
    assert header["epoch"] == 2 and header["stopped"] is None
    resumed = train_mod.train(cfg, out_dir=tmp_path, resume=True, log=lambda *a: None)
    a, b = summary["history"], resumed["history"]
    assert len(b) == EPOCHS
    for ra, rb in zip(a, b):
        for k in ("train_loss", "val_loss", "train_pose", "train_heading", "speed_scale_err", "steer_bias", "lr"):
            assert abs(ra[k] - rb[k]) <= 1e-10 * max(1.0, abs(ra[k])), (ra["epoch"], k, ra[k], rb[k])
    _, m_a, _ = ckpt.load_model(out / "last.eqx")
    _, m_b, _ = ckpt.load_model(tmp_path / "last.eqx")
    np.testing.assert_allclose(m_a.correction.u_gain, m_b.correction.u_gain, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m_a.correction.u_offset, m_b.correction.u_offset, rtol=0, atol=1e-12)


def test_resume_refuses_a_different_config(full_run, cfg_path):
    out, _ = full_run
    other = load_config(cfg_path, ["train.lr=0.5"])
    with pytest.raises(train_mod.TrainingError, match="train.lr"):
        train_mod.train(other, out_dir=out, resume=True, log=lambda *a: None)


def test_nan_stops_training_and_keeps_last_good_checkpoint(cfg, tmp_path, monkeypatch):
    real = train_mod.gather
    calls = {"n": 0}

    def poisoned(ws, idx):
        calls["n"] += 1
        steps, truth, pose0 = real(ws, idx)
        if calls["n"] == calls["target"]:
            steps = steps._replace(u=np.full_like(steps.u, np.nan))
        return steps, truth, pose0

    setup = train_mod.prepare(cfg, log=lambda *a: None)
    calls["target"] = setup.steps_per_epoch + 2  # epoch 2, second window (index 1)
    monkeypatch.setattr(setup_mod, "gather", poisoned)
    with pytest.raises(train_mod.TrainingError) as e:
        train_mod.train(cfg, out_dir=tmp_path, log=lambda *a: None)
    msg = str(e.value)
    assert re.search(r"at epoch 2, batch 2 of \d+ \(", msg) and "the loss" in msg, msg
    header, _ = ckpt.read_header(tmp_path / "last.eqx")
    assert header["epoch"] == 1
    _, model, _ = ckpt.load_model(tmp_path / "last.eqx")
    assert np.all(np.isfinite(np.asarray(model.correction.u_gain)))
    assert len(_rows(tmp_path)) == 1
    # a fresh run in the same folder that fails in its first batch leaves no checkpoint of the old
    # run behind to be named as its last good one (or resumed in its place)
    calls.update(n=0, target=1)
    with pytest.raises(train_mod.TrainingError) as e:
        train_mod.train(cfg, out_dir=tmp_path, log=lambda *a: None)
    assert "the last good checkpoint is kept: none" in str(e.value), str(e.value)
    assert not (tmp_path / "last.eqx").exists() and not (tmp_path / "train_log.csv").exists()


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_cli_train_stop_after_and_eval(cfg_path, tmp_path, capsys):
    """`dslam train --stop-after` and `dslam eval` through the CLI (`--resume` through the CLI:
    tests/learn/test_watchdog.py; resume equals an uninterrupted run: test_resume_equals_uninterrupted)."""
    out = tmp_path / "run"
    assert main(["train", cfg_path, "--out", str(out), "--stop-after", "1"]) == 0
    assert ckpt.read_header(out / "last.eqx")[0]["epoch"] == 1
    ev = tmp_path / "eval"
    assert (
        main(
            [
                "eval",
                "--config",
                cfg_path,
                "--checkpoint",
                str(out / "checkpoint.eqx"),
                "--data",
                "sim:3",
                "--out",
                str(ev),
            ]
        )
        == 0
    )
    s = json.loads((ev / "summary.json").read_text())
    assert s["dataset"] == "sim:3" and s["ate_rmse_m"] is not None
    assert "motion" in s["learned"] and s["checkpoint"]["epoch"] == 1
    assert (ev / "trajectory.npz").exists()
    # a config whose learned structure differs is refused, naming the key
    rc = main(
        [
            "eval",
            "--config",
            cfg_path,
            "--checkpoint",
            str(out / "checkpoint.eqx"),
            "--set",
            "net.affine=both",
            "--set",
            "net.residual=true",
            "--out",
            str(tmp_path / "bad"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "net.residual" in err, err
    # another filter variant is allowed (an evaluation choice), and said so
    assert s["checkpoint"]["trained_filter"] == {
        "filter.fej": False,
        "filter.iterations": 1,
        "filter.iterate_when": None,
        "assoc.defer_new": None,
        "assoc.defer_new_known": True,
    }
    assert s["checkpoint"]["deferral"] == {"trained": None, "evaluated": None}
    assert (
        main(
            [
                "eval",
                "--config",
                cfg_path,
                "--checkpoint",
                str(out / "checkpoint.eqx"),
                "--data",
                "sim:3",
                "--set",
                "filter.fej=true",
                "--out",
                str(tmp_path / "fej"),
            ]
        )
        == 0
    )
    assert (
        "the checkpoint was trained with filter.fej=False; this evaluation runs filter.fej=True"
        in capsys.readouterr().out
    )


def test_windows_cover_the_sequence_and_carry_plan(cfg):
    seq = train_mod.load_spec(cfg, "sim")
    T = seq.steps.num_steps
    ref = [np.asarray(seq.truth.pose)]
    ws: WindowSet = make_windows([seq], 300, 300, [T], ref)
    n = int(np.ceil(T / 300))
    assert ws.null == n and ws.steps.dt.shape == (n + 1, 300)
    np.testing.assert_allclose(np.concatenate(list(ws.steps.dt[:n]))[:T], seq.steps.dt)
    assert not ws.steps.z_mask[n].any() and not ws.truth.pose_mask[n].any() and (ws.steps.dt[n] == 0).all()
    np.testing.assert_allclose(ws.pose0[1], seq.truth.pose[299])
    plan = epoch_plan(ws, 4, True, np.arange(1))
    assert [p[2] for p in plan] == [True] + [False] * (n - 1)
    assert [p[0].tolist() for p in plan] == [[k] for k in range(n)]  # the windows in order
    assert [p[1].tolist() for p in plan] == [[True]] + [[False]] * (n - 1)  # only the first restarts
    # two sequences side by side: the shorter lane runs the null window once it is exhausted
    ws2 = make_windows([seq, seq], 300, 300, [T, 600], ref + ref)
    m = len(ws2.per_seq[0])
    assert len(ws2.per_seq[1]) == 2 and m == n
    plan = epoch_plan(ws2, 2, True, np.arange(2))
    assert [p[0].tolist() for p in plan] == [
        [ws2.per_seq[0][k], ws2.per_seq[1][k] if k < 2 else ws2.null] for k in range(m)
    ]
    assert [p[1].tolist() for p in plan] == [[True, True]] + [[False, False]] * (m - 1)
    plan = epoch_plan(ws, 2, False, np.arange(n)[::-1])
    # reversed order in pairs: the last pair is (1, 0) for even n, (0, null) for odd n
    assert all(p[1].all() for p in plan) and plan[-1][0][-1] == (ws.null if n % 2 else 0)
    assert plan[-1][0][0] == (0 if n % 2 else 1)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_minibatch_of_windows_from_two_sequences_without_carry(cfg_path, tmp_path):
    import equinox as eqx

    from dslam.learn.losses import combine

    cfg = load_config(
        cfg_path,
        [
            "train.carry_state=false",
            'train.train_data=[sim, "sim:1"]',
            "train.epochs=1",
            "train.batch_size=2",
            "train.val_fraction=0.0",
        ],
    )
    setup = train_mod.prepare(cfg, log=lambda *a: None)
    ws = setup.windows
    assert setup.batch_size == 2 and ws.null == 8 and len(ws.per_seq) == 2  # 2 x 800 steps / 200
    seq1 = train_mod.load_spec(cfg, "sim:1")
    k = ws.per_seq[1][1]  # sim:1, second window: re-initialised at the true pose
    np.testing.assert_allclose(ws.pose0[k], seq1.truth.pose[199])
    trainable, static = eqx.partition(setup.model, setup.spec)
    loss_fn = eqx.filter_jit(train_mod.batch_loss)
    idx = np.array([ws.per_seq[0][2], k])
    both = loss_fn(
        trainable,
        static,
        train_mod.make_batch(setup, idx, np.ones(2, bool)),
        train_mod.zero_carry(setup, setup.model),
        setup.settings,
    )
    one = dataclasses_replace(setup, batch_size=1)
    singles = [
        loss_fn(
            trainable,
            static,
            train_mod.make_batch(one, idx[i : i + 1], np.ones(1, bool)),
            train_mod.zero_carry(one, setup.model),
            setup.settings,
        )[1][0]
        for i in range(2)
    ]
    summed = {t: (singles[0][t][0] + singles[1][t][0], singles[0][t][1] + singles[1][t][1]) for t in singles[0]}
    total = combine(summed, cfg.loss)[0]
    np.testing.assert_allclose(float(both[0]), float(total), rtol=1e-12)
    assert both[1][2][0].mean.shape[0] == 2  # the final states of both lanes
    summary = train_mod.train(cfg, out_dir=tmp_path, log=lambda *a: None)
    assert len(summary["history"]) == 1 and np.isfinite(summary["history"][0]["train_loss"])
    assert summary["history"][0]["val_loss"] is None  # no validation data: monitors the train loss
    assert (tmp_path / "checkpoint.eqx").exists()


def dataclasses_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_split_points_keep_the_test_fraction_out_of_training_and_validation():
    from dslam.learn.train import split_points

    stop, vstart, vstop = split_points(1000, 0.55, 0.15, 0.30)
    assert (stop, vstart, vstop) == (550, 550, 700)
    stop, vstart, vstop = split_points(1000, 1.0, 0.2, 0.0)
    assert (stop, vstart, vstop) == (800, 800, 1000)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_freeze_association_turns_nn_decisions_into_known_ids(monkeypatch):
    import numpy as np
    from dslam.config import load_config
    from dslam.experiments.run import execute, load_data
    from dslam.learn.train import freeze_association

    cfg = load_config("configs/sim.yaml", ["sim.duration_s=15", "assoc.mode=nn", "output.plots=false"])
    seq = load_data(cfg)
    frozen = freeze_association(cfg, seq, log=lambda m: None)
    res, _, _ = execute(cfg, seq)
    dec, slot = np.asarray(res.out.decision), np.asarray(res.out.slot)
    used = (dec == 1) | (dec == 2)
    assert (frozen.steps.z_mask == (seq.steps.z_mask & used)).all()
    assert (frozen.steps.z_id[used] == slot[used]).all() and (frozen.steps.z_id[~used] == -1).all()
    # the frozen stream in known mode reproduces the nearest-neighbour run exactly
    known = load_config("configs/sim.yaml", ["sim.duration_s=15", "assoc.mode=known", "output.plots=false"])
    r2, _, _ = execute(known, frozen)
    np.testing.assert_allclose(np.asarray(r2.out.pose), np.asarray(res.out.pose), atol=1e-9)
    # ... but its ids are slot numbers: the landmark loss still matches the map by position
    from dslam.learn import losses as L
    from dslam.learn import train as train_mod
    from dslam.learn.windows import truth_arrays

    monkeypatch.setattr(setup_mod, "freeze_association", lambda c, s, log=None: frozen)  # checked above
    setup = train_mod.prepare(
        load_config(
            "configs/sim.yaml",
            [
                "sim.duration_s=15",
                "assoc.mode=nn",
                "output.plots=false",
                "train.freeze_association=true",
                "loss.landmark=1.0",
            ],
        ),
        train_seqs=[seq],
        val_seqs=[],
        log=lambda m: None,
    )
    assert setup.settings.mode == "nn" and setup.model.assoc.mode == "known"
    tr = truth_arrays(seq, seq.truth.landmarks.shape[0])
    s_nn, n = (float(x) for x in L.landmark_term(r2.final, tr, "nn"))
    assert (
        n == int(np.asarray(r2.final.active).sum()) >= 5 and s_nn / n < 0.05
    )  # a good map (0.13 m rms), scored as one
    assert float(L.landmark_term(r2.final, tr, "known")[0]) / n > 100 * s_nn / n  # id-matched: nonsense


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_windowed_validation_equals_the_windows_run_one_by_one(cfg_path):
    """train.val_windows: the validation sequence is cut into windows of train.window steps,
    each re-initialised at the true pose with an empty map; the validation loss is the
    loss of those windows (here checked against window_terms run on each window alone),
    and it differs from the whole-run validation of the same sequence."""
    from dslam.filter.groups import group_steps
    from dslam.filter.state import init_state
    from dslam.learn.losses import combine
    from dslam.learn.windows import truth_arrays

    cfg = load_config(cfg_path, ['train.val_data=["sim:1"]', "train.val_windows=true", "train.val_fraction=0.0"])
    setup = train_mod.prepare(cfg, log=lambda *a: None)
    (vw,) = setup.val
    assert isinstance(vw, train_mod.ValWindows) and "windows of 200" in vw.name
    loss, parts, finite = train_mod.validate(setup, setup.model)
    assert finite and np.isfinite(loss)
    seq = train_mod.load_spec(cfg, "sim:1")
    T = seq.steps.num_steps
    model = setup.model
    summed = None
    for a in range(0, T, 200):
        b = min(a + 200, T)
        pose0 = seq.pose0 if a == 0 else seq.truth.pose[a - 1]
        steps = train_mod.to_jax_steps(group_steps(seq.steps.slice(a, b)), setup.dtype)
        truth = train_mod.to_jax_truth(truth_arrays(seq, len(seq.truth.landmarks), a, b), setup.dtype)
        s0 = init_state(jax.numpy.asarray(pose0), model.noise.init_cov(), model.capacity)
        terms, _ = train_mod.window_terms(
            model,
            steps,
            truth,
            jax.numpy.asarray(pose0),
            s0,
            model.init_aux(setup.dtype),
            jax.numpy.asarray(True),
            None,
            "known",
            setup.settings.terms,
        )
        summed = (
            terms if summed is None else {k: (summed[k][0] + terms[k][0], summed[k][1] + terms[k][1]) for k in terms}
        )
    want = float(combine(summed, cfg.loss)[0])
    np.testing.assert_allclose(loss, want, rtol=1e-9)
    whole = train_mod.prepare(
        load_config(cfg_path, ['train.val_data=["sim:1"]', "train.val_fraction=0.0"]), log=lambda *a: None
    )
    assert isinstance(whole.val[0], train_mod.ValSet)
    assert abs(train_mod.validate(whole, whole.model)[0] - loss) > 1e-6 * abs(loss)


# ------------------------------------------------------------------ fine-tuning (init_checkpoint, freeze)


def _ft_cfg(cfg_path, full_run, *over):
    out, _ = full_run
    return load_config(cfg_path, [f"train.init_checkpoint={out / 'checkpoint.eqx'}", *over])


def test_init_checkpoint_starts_from_the_trained_parameters(cfg_path, full_run):
    out, _ = full_run
    header, trained, _ = ckpt.load_model(out / "checkpoint.eqx")
    # the correction comes from the checkpoint (trained values, not the zero initialisation), whatever the seed
    setup = train_mod.prepare(_ft_cfg(cfg_path, full_run, "train.seed=7"), log=lambda *a: None)
    assert setup.scales == header["scales"]
    for name in ("u_gain", "u_offset"):
        got, want = getattr(setup.model.correction, name), getattr(trained.correction, name)
        assert np.any(want != 0.0), name  # trained, not the zero initialisation
        np.testing.assert_array_equal(got, want)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_freeze_keeps_the_frozen_group_and_trains_the_rest(cfg_path, full_run, tmp_path):
    out, _ = full_run
    _, trained, _ = ckpt.load_model(out / "checkpoint.eqx")
    # noise learned now, the motion correction frozen at the checkpoint's values
    cfg = _ft_cfg(cfg_path, full_run, "net.learn_noise=true", "train.freeze=[motion]", "train.epochs=1")
    base = train_mod.prepare(cfg, log=lambda *a: None).model
    s = train_mod.train(cfg, out_dir=tmp_path / "a", log=lambda *a: None)
    assert len(s["history"]) == 1
    _, m, _ = ckpt.load_model(tmp_path / "a" / "last.eqx")
    np.testing.assert_array_equal(m.correction.u_gain, trained.correction.u_gain)
    np.testing.assert_array_equal(m.correction.u_offset, trained.correction.u_offset)
    moved = [
        np.any(np.asarray(a) != np.asarray(b))
        for a, b in zip(jax.tree_util.tree_leaves(m.noise), jax.tree_util.tree_leaves(base.noise))
    ]
    assert any(moved)
    # the converse: the noise frozen, the motion correction trained on
    cfg = _ft_cfg(cfg_path, full_run, "net.learn_noise=true", "train.freeze=[noise]", "train.epochs=1")
    train_mod.train(cfg, out_dir=tmp_path / "b", log=lambda *a: None)
    _, m, _ = ckpt.load_model(tmp_path / "b" / "last.eqx")
    for a, b in zip(jax.tree_util.tree_leaves(m.noise), jax.tree_util.tree_leaves(base.noise)):
        np.testing.assert_array_equal(a, b)
    assert np.any(m.correction.u_gain != trained.correction.u_gain)


def test_fine_tuning_refusals(cfg_path, full_run):
    from dslam.config import ConfigError

    with pytest.raises(ConfigError, match=r"train\.freeze.*bogus"):
        load_config(cfg_path, ["train.freeze=[bogus]"])
    # the checkpoint's learned structure must be this config's
    with pytest.raises(
        ckpt.CheckpointError,
        match=r"disagrees with this config \(train\.init_checkpoint\): "
        r"net\.affine: checkpoint 'physical' vs config 'both'",
    ):
        train_mod.prepare(_ft_cfg(cfg_path, full_run, "net.affine=both"), log=lambda *a: None)
    with pytest.raises(ValueError, match="nothing to train"):
        train_mod.prepare(_ft_cfg(cfg_path, full_run, "train.freeze=[motion]"), log=lambda *a: None)
    with pytest.raises(FileNotFoundError, match=r"train\.init_checkpoint: .*nope\.eqx does not exist"):
        train_mod.prepare(load_config(cfg_path, ["train.init_checkpoint=nope.eqx"]), log=lambda *a: None)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_init_checkpoint_with_learned_noise_needs_learn_noise(cfg_path, clip_runs):
    """A checkpoint whose noise was learned, fine-tuned with net.learn_noise false, would be
    evaluated with the config's noise: refused, naming the way out (train.freeze)."""
    ck = clip_runs[False][0] / "checkpoint.eqx"  # learned noise (CLIP_OVER), raw inputs
    ft = load_config(cfg_path, ["net.residual=true", f"train.init_checkpoint={ck}"])
    with pytest.raises(ValueError, match=r"net\.learn_noise false.*train\.freeze"):
        train_mod.prepare(ft, log=lambda *a: None)
    setup = train_mod.prepare(
        load_config(cfg_path, CLIP_OVER + [f"train.init_checkpoint={ck}", "train.freeze=[noise]"]), log=lambda *a: None
    )
    _, trained, _ = ckpt.load_model(ck)
    for a, b in zip(jax.tree_util.tree_leaves(setup.model.noise), jax.tree_util.tree_leaves(trained.noise)):
        np.testing.assert_array_equal(a, b)
    untrained = train_mod.prepare(load_config(cfg_path, CLIP_OVER), log=lambda *a: None).model.noise
    assert any(
        np.any(np.asarray(a) != np.asarray(b))
        for a, b in zip(  # the noise was learned
            jax.tree_util.tree_leaves(trained.noise), jax.tree_util.tree_leaves(untrained)
        )
    )


def test_eval_model_gives_float64_parameters_without_x64_switched_on_beforehand():
    """``eval_model`` on a float64 config switches x64 on itself: in a fresh process where
    nothing else has, the committed checkpoint's parameters come back as float64 (before,
    a script calling it first got them silently truncated to float32)."""
    import subprocess
    import sys

    code = (
        "import jax, equinox as eqx\n"
        "from dslam.config import load_config\n"
        "from dslam.learn.train import eval_model\n"
        "m, _, _ = eval_model(load_config('configs/carpark_learned.yaml'), "
        "'results/carpark_learned/checkpoint.eqx')\n"
        "leaves = [x for x in jax.tree_util.tree_leaves(m) if eqx.is_inexact_array(x)]\n"
        "print(len(leaves), sorted({str(x.dtype) for x in leaves}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={**__import__("os").environ, "JAX_ENABLE_X64": "0"},
    )
    n, dtypes = out.stdout.split(" ", 1)
    assert int(n) > 10 and dtypes.strip() == "['float64']", out.stdout + out.stderr


def test_parameter_average_is_validated_kept_and_resumed(cfg_path, full_run, tmp_path, monkeypatch):
    """train.ema_decay: the validated model (history, checkpoint.eqx) is the running average
    d * ema + (1 - d) * params of the raw parameters after every step, started at the initial
    parameters; training follows the raw ones (the same as without the average), and --resume
    continues the average exactly."""
    import equinox as eqx

    d = 0.6
    cfg = load_config(cfg_path, [f"train.ema_decay={d}"])
    real = train_mod.train_step
    raws = []

    def recording(*a, **k):
        res = real(*a, **k)
        raws.append(res[0])
        return res

    monkeypatch.setattr(loop_mod, "train_step", recording)
    s = train_mod.train(cfg, out_dir=tmp_path / "ema", log=lambda *a: None)
    monkeypatch.setattr(loop_mod, "train_step", real)
    # the raw parameters follow the run without the average
    _, plain, _ = ckpt.load_model(full_run[0] / "last.eqx")
    _, raw_last, _ = ckpt.load_model(tmp_path / "ema" / "last.eqx")
    np.testing.assert_allclose(raw_last.correction.u_gain, plain.correction.u_gain, rtol=0, atol=1e-12)
    # the average, by hand, after every epoch's last step
    setup = train_mod.prepare(cfg, log=lambda *a: None)
    ema, _ = eqx.partition(setup.model, setup.spec)
    per_epoch = []
    for i, r in enumerate(raws):
        ema = jax.tree_util.tree_map(lambda e, p: d * e + (1 - d) * p, ema, r)
        if (i + 1) % setup.steps_per_epoch == 0:
            per_epoch.append(ema)
    assert len(per_epoch) == EPOCHS
    _, static = eqx.partition(setup.model, setup.spec)
    for row, e in zip(s["history"], per_epoch):
        kv = train_mod.key_values(eqx.combine(e, static))
        assert abs(row["steer_bias"] - float(kv["steer_bias"])) <= 1e-12, (row["epoch"], row["steer_bias"], kv)
    # the average differs from the raw parameters (else this test could not tell them apart)
    assert abs(s["history"][-1]["steer_bias"] - full_run[1]["history"][-1]["steer_bias"]) > 1e-4
    best = per_epoch[s["best_epoch"] - 1]
    _, kept, _ = ckpt.load_model(tmp_path / "ema" / "checkpoint.eqx")
    np.testing.assert_allclose(kept.correction.u_gain, best.correction.u_gain, rtol=0, atol=1e-12)
    np.testing.assert_allclose(kept.correction.u_offset, best.correction.u_offset, rtol=0, atol=1e-12)
    # interrupted after 2 epochs and resumed: the same history and the same kept average
    train_mod.train(cfg, out_dir=tmp_path / "cut", log=lambda *a: None, stop_after=2)
    r = train_mod.train(cfg, out_dir=tmp_path / "cut", resume=True, log=lambda *a: None)
    for ra, rb in zip(s["history"], r["history"]):
        for k in ("train_loss", "val_loss", "steer_bias", "speed_scale_err"):
            assert abs(ra[k] - rb[k]) <= 1e-10 * max(1.0, abs(ra[k])), (ra["epoch"], k, ra[k], rb[k])
    _, kept2, _ = ckpt.load_model(tmp_path / "cut" / "checkpoint.eqx")
    np.testing.assert_allclose(kept2.correction.u_gain, kept.correction.u_gain, rtol=0, atol=1e-12)


#: one short training with a residual net and learned noise, with and without net.clip_inputs
CLIP_OVER = ["net.residual=true", "net.learn_noise=true", "train.epochs=1"]


@pytest.fixture(scope="module")
def clip_runs(cfg_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("clip")
    runs = {}
    for clip in (False, True):
        cfg = load_config(cfg_path, CLIP_OVER + [f"net.clip_inputs={str(clip).lower()}"])
        runs[clip] = (out / str(clip), train_mod.train(cfg, out_dir=out / str(clip), log=lambda *a: None))
    return runs


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_clip_inputs_leaves_training_unchanged_and_is_part_of_the_checkpoint(cfg_path, clip_runs):
    """net.clip_inputs: the box is the training part's input range, so a residual net (which
    sees the raw controls) trains exactly as without it; the box travels in the checkpoint, and
    evaluating it with a config that disagrees on the key is refused (the key is structural).
    (The noise nets see the corrected controls, which training moves past the raw range, so
    with net.hetero the clip does change the training slightly.)"""
    import dataclasses

    from dslam.learn.correction import input_scales

    (raw_dir, raw), (clip_dir, clipped) = clip_runs[False], clip_runs[True]
    assert len(raw["history"]) == len(clipped["history"]) == 1
    for a, b in zip(raw["history"], clipped["history"]):
        assert b["train_loss"] == pytest.approx(a["train_loss"], rel=1e-12, abs=1e-14)
    header, model, ck_cfg = ckpt.load_model(clip_dir / "checkpoint.eqx")
    assert ck_cfg.net.clip_inputs and model.correction.u_net is not None
    seq = train_mod.load_spec(ck_cfg, train_mod.train_specs(ck_cfg)[0])
    stop = train_mod.split_points(
        seq.steps.num_steps, ck_cfg.train.train_fraction, ck_cfg.train.val_fraction, ck_cfg.train.test_fraction
    )[0]
    sc = input_scales([dataclasses.replace(seq, steps=seq.steps.slice(0, stop))])
    (u_lo, u_hi), dt_span, r_span, b_span = model.correction.box
    assert list(u_lo) == sc["u_lo"] and list(u_hi) == sc["u_hi"] and list(dt_span) == sc["dt_span"]
    assert list(r_span) == sc["r_span"] and list(b_span) == sc["b_span"]
    assert ckpt.load_model(raw_dir / "checkpoint.eqx")[1].correction.box is None
    with pytest.raises(ckpt.CheckpointError, match=r"net\.clip_inputs: checkpoint True vs config False"):
        train_mod.eval_model(load_config(cfg_path, CLIP_OVER), clip_dir / "checkpoint.eqx")


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_eval_says_when_the_configs_noise_is_not_used(cfg_path, clip_runs, tmp_path):
    """A checkpoint that learned its noise runs its learned values; an eval config whose noise.*
    differs is told so (it used to be accepted silently)."""
    ck = clip_runs[False][0] / "checkpoint.eqx"
    for over, expect in (([], False), (["noise.range_std_m=0.3"], True)):
        lines = []
        summary = train_mod.evaluate(
            load_config(cfg_path, CLIP_OVER + over), ck, out_dir=tmp_path / f"eval{len(over)}", log=lines.append
        )
        said = [m for m in lines if "learned its noise" in m]
        assert bool(said) == expect, lines
        if expect:
            assert "noise.range_std_m is not used" in said[0]
        assert summary["learned"]["noise"] == train_mod.learned_values(ckpt.load_model(ck)[1])["noise"]


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_nn_val_rescore_is_the_runs_own_validation_loss_and_turns_freezing_off(clip_runs, tmp_path, monkeypatch):
    """scripts/studies/nn_val_rescore.py: rescoring a run trained without frozen associations gives its own
    validation loss at the kept epoch (the same loss, the same code), and a rescore that disagrees
    with a run's own validation stops the script; a frozen nearest-neighbour run is rescored with
    the freezing off (the association dslam eval uses); the adoption rule compares the means."""
    from conftest import load_script

    from dslam.config import dump_config

    nv = load_script("nn_val_rescore")
    run_dir, summary = clip_runs[False]
    cfg = load_config(run_dir / "config.yaml")
    kept = summary["history"][summary["best_epoch"] - 1]
    terms = {"pose": cfg.loss.pose, "heading": cfg.loss.heading}
    assert kept["val_loss"] == pytest.approx(sum(w * kept[f"val_{k}"] for k, w in terms.items()), rel=1e-12)
    assert nv.nn_val(run_dir, terms, {}) == pytest.approx(kept["val_loss"], rel=1e-9)
    # score_arm: the run folder comes from the sweep's path; a mismatch with the run's own
    # validation is an error unless the arm is the frozen one
    sweep = tmp_path / "sweep_s"
    (sweep / "runs").mkdir(parents=True)
    (sweep / "runs" / "p00007").symlink_to(run_dir)
    monkeypatch.setattr(
        nv.rep,
        "config_runs",
        lambda *a, **k: [{"seed": 0, "sweep": "sweep_s", "point": 7, "val": kept["val_loss"] + 1.0}],
    )
    with pytest.raises(SystemExit, match="not the training's validation loss"):
        nv.score_arm([sweep], (), terms, {}, frozen=False)
    got = nv.score_arm([sweep], (), terms, {}, frozen=True)
    assert got[0]["nn_val"] == pytest.approx(kept["val_loss"], rel=1e-9)
    with pytest.raises(SystemExit, match="run the sweep"):
        nv.nn_val(tmp_path / "nowhere" / "runs" / "p00000", terms, {})
    # a frozen nearest-neighbour run: training would freeze (prepare calls freeze_association),
    # the rescore does not
    frozen = tmp_path / "frozen"
    frozen.mkdir()
    dump_config(
        load_config(run_dir / "config.yaml", ["assoc.mode=nn", "train.freeze_association=true"]), frozen / "config.yaml"
    )
    (frozen / "checkpoint.eqx").symlink_to(run_dir / "checkpoint.eqx")

    def no_freezing(*a, **k):
        raise AssertionError("freeze_association called")

    monkeypatch.setattr(setup_mod, "freeze_association", no_freezing)
    with pytest.raises(AssertionError, match="freeze_association called"):
        train_mod.prepare(load_config(frozen / "config.yaml"), log=lambda m: None)
    assert not nv.rescore_config(frozen).train.freeze_association
    assert np.isfinite(nv.nn_val(frozen, terms, {}))
    d = nv.decide(
        [
            [{"seed": 0, "nn_val": -1.0}, {"seed": 1, "nn_val": -2.0}],
            [{"seed": 1, "nn_val": -1.4}, {"seed": 0, "nn_val": -1.4}],
        ]
    )
    assert d["means"] == [-1.5, -1.4] and not d["adopt"]
    assert nv.decide([[{"seed": 0, "nn_val": -1.0}], [{"seed": 0, "nn_val": -1.1}]])["adopt"]
    with pytest.raises(SystemExit, match="different seeds"):
        nv.decide([[{"seed": 0, "nn_val": 0.0}], [{"seed": 1, "nn_val": 0.0}]])


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
@pytest.mark.parametrize("group", [False, True])
def test_a_validation_segment_never_reads_the_held_out_part(group):
    """A training sequence's validation segment [vstart, vstop): the filter runs to vstop and
    stops, and every term, the innovation NLL (no truth needed) included, counts [vstart, vstop)
    only. Changing every observation after vstop leaves the validation terms identical to the
    last bit; changing observations inside the segment does not; the innovation term counts
    exactly the segment's updates (the steps before it reach it only through the filter's
    state). Both stream layouts: flat and grouped (train.group, the default)."""
    import dataclasses

    import jax.numpy as jnp

    from dslam.filter.build import build_model
    from dslam.learn.train import _val_set, eval_terms, load_spec, split_points
    from dslam.learn.losses import TERMS

    cfg = load_config(
        "configs/sim.yaml", ["sim.duration_s=30", "assoc.mode=nn", "output.plots=false", "loss.innovation_nll=0.1"]
    )
    seq = load_spec(cfg, "sim")
    T = seq.steps.num_steps
    _, vstart, vstop = split_points(T, 0.55, 0.15, 0.30)
    model = build_model(cfg)

    def terms(s):
        v = _val_set(s, "v", vstart, jnp.float64, cfg, group, stop=vstop)
        assert v.truth.pose.shape[0] == vstop  # nothing after vstop is run
        if not group:
            assert v.steps.dt.shape[0] == vstop
        t, ok = eval_terms(model, v.steps, v.truth, v.pose0, "nn", TERMS)
        assert bool(ok)
        return {k: (float(a), float(b)) for k, (a, b) in t.items()}

    def bump(lo, hi):
        z = seq.steps.z.copy()
        z[lo:hi, :, 0] += 0.3  # every range in [lo, hi) 30 cm long
        return dataclasses.replace(seq, steps=seq.steps._replace(z=z))

    base = terms(seq)
    assert base["innovation_nll"][1] > 0
    assert base["pose"][1] == base["heading"][1] == vstop - vstart  # the sim has a pose every step
    assert terms(bump(vstop, T)) == base  # the held-out part: no effect at all
    inside = terms(bump(vstart, vstop))
    assert inside["innovation_nll"][0] != base["innovation_nll"][0]
    # the innovation term's count is exactly the segment's updates
    from dslam.filter.scan import run_filter
    from dslam.filter.state import UPDATE

    v = _val_set(seq, "v", vstart, jnp.float64, cfg, group, stop=vstop)
    dec = np.asarray(run_filter(model, v.steps, v.pose0).out.decision)
    assert base["innovation_nll"][1] == float((dec[vstart:vstop] == UPDATE).sum())
    assert (dec[:vstart] == UPDATE).sum() > 0  # ... and the steps before had updates


def test_acting_deferral_of_a_checkpoint_follows_its_training_mode():
    """The deferral ``dslam eval`` compares is the one that acted: a model trained with the known
    association and ``assoc.defer_new_known`` false trained without deferral, and an nn
    evaluation of the same settings defers; ``train.freeze_association`` trains nn as known."""
    cfg = load_config("configs/sim.yaml")
    cfg = replace_path(replace_path(cfg, "assoc.defer_new", 1.0), "assoc.defer_new_known", False)
    known = replace_path(cfg, "assoc.mode", "known")
    assert trained_mode(known) == "known" and trained_deferral(known) is None
    nn = replace_path(cfg, "assoc.mode", "nn")
    assert effective_defer_new(nn.assoc) == 1.0
    frozen = replace_path(nn, "train.freeze_association", True)
    assert trained_mode(frozen) == "known" and trained_deferral(frozen) is None
    assert trained_deferral(replace_path(nn, "train.freeze_association", False)) == 1.0
    assert trained_deferral(replace_path(frozen, "assoc.defer_new_known", True)) == 1.0
