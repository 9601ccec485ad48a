"""Divergence detection and recovery (recover.*, dslam.filter.recover): a kidnapped robot
(a heading jump injected into the odometry) and UTIAS Dataset1 with its commands scaled by
0.6 recover; the JAX filter equals the NumPy reference with the recovery firing; a run in
which it never fires is the filter without it, to the bit; grad / vmap / float32 work."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam.config import ConfigError, load_config
from dslam.data.sim import simulate
from dslam.filter.build import build_model
from dslam.filter.groups import group_steps, to_device
from dslam.filter.scan import run_filter
from helpers_sim import assert_close, run_both, sim_config

GATE = {"assoc.outlier_gate": 16.0}
# 5 bad frames (the default, 10, has a margin over the longest bad run of a healthy UTIAS run, 5;
# on the simulator's sparse landmarks a lost filter's bad runs are shorter: new landmarks that
# it maps in its wrong frame give good frames)
ON = {**GATE, "recover.enable": True, "recover.frames": 5}


def kidnapped(seq, jump_deg=90.0, at=1 / 3):
    """``seq`` with a heading jump of ``jump_deg`` injected into the odometry at a third of
    the run (one step's turn: the unicycle's turn rate, the se2 odometry's heading increment):
    the filter believes the robot turned, it did not."""
    u = np.array(seq.steps.u)
    k = int(seq.steps.num_steps * at)
    if seq.control == "unicycle":
        u[k, 1] += np.deg2rad(jump_deg) / float(seq.steps.dt[k])
    else:
        assert seq.control == "se2", seq.control
        u[k, 2] += np.deg2rad(jump_deg)
    return dataclasses.replace(seq, steps=seq.steps._replace(u=u)), k


def _run(cfg, seq, grouped=True, dtype=jnp.float64):
    steps = to_device(group_steps(seq.steps), dtype) if grouped else None
    if steps is None:
        from dslam.experiments.run import to_jax_steps

        steps = to_jax_steps(seq.steps, dtype)
    model = build_model(cfg).astype(dtype)
    return jax.jit(lambda m, s, p: run_filter(m, s, p))(model, steps, jnp.asarray(seq.pose0, dtype))


def _err(res, seq):
    return np.linalg.norm(np.asarray(res.out.pose)[:, :2] - seq.truth.pose[:, :2], axis=1)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
@pytest.mark.parametrize("model", ["unicycle", "se2"])
def test_kidnapped_robot_recovers(model):
    """Without recovery the 90 deg jump loses the map for good (the gate rejects every sighting
    after it, the error stays tens of metres); with it the filter re-localises within a few
    seconds and ends as accurate as before the jump."""
    cfg_off, cfg_on = (sim_config(model, "known", duration=30.0, **o) for o in (GATE, ON))
    clean = simulate(cfg_off)
    seq, k = kidnapped(clean)
    off, on = _run(cfg_off, seq), _run(cfg_on, seq)
    e_off, e_on, e_clean = _err(off, seq), _err(on, seq), _err(_run(cfg_off, clean), clean)
    dec_off = np.asarray(off.out.decision)[k + 200 :]
    assert off.out.recovered is None
    assert (dec_off == 5).sum() > 100  # lost for good (its updates: landmarks it maps anew)
    assert e_off[-200:].mean() > 5.0
    fired = np.nonzero(np.asarray(on.out.recovered))[0]
    assert 1 <= fired.size <= 5 and fired[0] > k, fired
    # as accurate as the run without the jump (measured: 0.18 m against 0.23 m; se2 0.53 against 0.57 m)
    assert e_on[-200:].mean() < min(1.0, max(2.0 * e_clean[-200:].mean(), 0.3)), (
        e_on[-200:].mean(),
        e_clean[-200:].mean(),
    )
    dec_on = np.asarray(on.out.decision)[fired[-1] + 1 :]
    assert (dec_on == 5).sum() < 0.1 * (dec_on == 1).sum()


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
@pytest.mark.parametrize("model, fej", [("unicycle", False), ("se2", False), ("unicycle", True)])
def test_recovery_matches_numpy_reference(model, fej):
    """The kidnapped run, recovery firing: the JAX filter equals the float64 NumPy reference
    entry by entry (decisions, recoveries, poses, covariances, map)."""
    cfg = sim_config(model, "known", duration=20.0, **ON, **{"filter.fej": fej})
    seq, k = kidnapped(simulate(cfg), at=0.4)
    res, ref, _ = run_both(cfg, seq=seq)
    rec = np.asarray(res.out.recovered)
    assert rec.sum() >= 1 and (rec > 0).tolist() == ref["recovered"].tolist()
    assert (np.asarray(res.out.decision) == ref["decision"]).all()
    assert_close(res.out.pose[:, :2], ref["pose"][:, :2], "pose x, y")
    assert np.max(np.abs(np.asarray(res.out.pose[:, 2]) - ref["pose"][:, 2])) <= 1e-9
    assert_close(res.out.pose_cov, ref["pose_cov"], "pose_cov")
    assert_close(res.final.mean, ref["mean"], "final mean")
    assert_close(res.final.cov, ref["cov"], "final cov")
    assert_close(res.out.nis, ref["nis"], "nis")
    # the flat step-by-step scan agrees with the grouped one
    flat, _, _ = run_both(cfg, seq=seq, grouped=False)
    assert (np.asarray(flat.out.recovered) == rec).all()
    assert np.max(np.abs(np.asarray(flat.out.pose) - np.asarray(res.out.pose))) < 1e-9


def test_reference_without_the_recovery_differs():
    """Sanity of that comparison: the reference without recovery does not match the JAX
    run with it."""
    cfg = sim_config("unicycle", "known", duration=20.0, **ON)
    seq, _ = kidnapped(simulate(cfg), at=0.4)
    res, _, _ = run_both(cfg, seq=seq)
    _, ref_off, _ = run_both(sim_config("unicycle", "known", duration=20.0, **GATE), seq=seq)
    assert np.max(np.abs(np.asarray(res.out.pose)[:, :2] - ref_off["pose"][:, :2])) > 1.0


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
@pytest.mark.parametrize("model, fej", [("unicycle", False), ("ackermann", True), ("se2", False)])
def test_run_that_never_diverges_is_unchanged_to_the_bit(model, fej):
    """Recovery on, never firing: every output equals the filter without it, bit for bit."""
    cfg_off = sim_config(model, "known", duration=25.0, **GATE, **{"filter.fej": fej})
    cfg_on = sim_config(model, "known", duration=25.0, **ON, **{"filter.fej": fej})
    seq = simulate(cfg_off)
    for grouped in (True, False):
        off, on = _run(cfg_off, seq, grouped), _run(cfg_on, seq, grouped)
        assert int(np.asarray(on.out.recovered).sum()) == 0
        assert (np.asarray(off.out.decision) == 1).sum() > 300
        for name in ("pose", "pose_cov", "innov", "nis", "innov_nll", "decision", "slot"):
            a, b = np.asarray(getattr(off.out, name)), np.asarray(getattr(on.out, name))
            assert np.array_equal(a, b), name
        assert np.array_equal(np.asarray(off.final.cov), np.asarray(on.final.cov))
        assert np.array_equal(np.asarray(off.final.mean), np.asarray(on.final.mean))


@pytest.mark.slow
def test_grad_vmap_and_float32_through_a_recovery():
    """The scan with recovery firing is differentiable (finite gradient of a pose loss in the
    noise parameters), vmaps over a batch of models (each as run alone) and runs in float32
    without NaN."""
    cfg = sim_config("unicycle", "known", duration=20.0, **ON)
    seq, _ = kidnapped(simulate(cfg), at=0.4)
    steps = to_device(group_steps(seq.steps), jnp.float64)
    model = build_model(cfg)
    truth = jnp.asarray(seq.truth.pose[:, :2])
    pose0 = jnp.asarray(seq.pose0)

    def loss(m):
        r = run_filter(m, steps, pose0)
        return jnp.mean(jnp.sum((r.out.pose[:, :2] - truth) ** 2, -1)), r.out.recovered

    (val, rec), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(model)
    assert int(rec.sum()) >= 1
    leaves = jax.tree_util.tree_leaves(g.noise)
    assert all(np.isfinite(np.asarray(x)).all() for x in leaves)
    assert any(float(jnp.abs(x).max()) > 0 for x in leaves)
    # vmap over two outlier gates (their runs differ: one member recovers where the other does not)
    import equinox as eqx

    params, static = eqx.partition(model, eqx.is_array)
    gates = jnp.stack([model.gates.at[2].set(g) for g in (16.0, 9.0)])

    def one(g):
        r = run_filter(eqx.combine(eqx.tree_at(lambda p: p.gates, params, g), static), steps, pose0)
        return r.out.pose, r.out.recovered, r.out.decision

    pose_b, rec_b, dec_b = jax.jit(jax.vmap(one))(gates)
    single = jax.jit(one)
    for i in range(2):
        pose_i, rec_i, dec_i = single(gates[i])
        np.testing.assert_allclose(np.asarray(pose_b[i]), np.asarray(pose_i), rtol=0, atol=1e-9)
        assert (np.asarray(rec_b[i]) == np.asarray(rec_i)).all() and int(rec_i.sum()) >= 1
        assert (np.asarray(dec_b[i]) == np.asarray(dec_i)).all()
    assert not (np.asarray(dec_b[0]) == np.asarray(dec_b[1])).all()
    r32 = _run(cfg, seq, dtype=jnp.float32)
    assert np.isfinite(np.asarray(r32.out.pose)).all() and int(np.asarray(r32.out.recovered).sum()) >= 1
    assert _err(r32, seq)[-200:].mean() < 0.5


def test_config_block_is_validated():
    """recover.* is typed and range-checked; enabling it without known association and an
    outlier gate is a clear ConfigError."""
    cfg = load_config(None, [])
    assert cfg.recover.enable is False and build_model(cfg).recovery is None
    for bad in (
        "recover.frames=0",
        "recover.reject_frac=1.5",
        "recover.reject_frac=0",
        "recover.pose_std=[1,1,-2]",
        "recover.min_rejected=0",
        "recover.enable=maybe",
    ):
        with pytest.raises(ConfigError):
            load_config(None, [bad])
    with pytest.raises(ConfigError, match="assoc.mode = known"):
        build_model(load_config(None, ["recover.enable=true", "assoc.mode=nn"]))
    with pytest.raises(ConfigError, match="outlier_gate"):
        build_model(load_config(None, ["recover.enable=true", "assoc.mode=known"]))


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_summary_counts_recoveries_and_trajectory_marks_them(tmp_path):
    """summary.json 'recoveries' (None with recovery off) and trajectory.npz 'recovered' (T,)."""
    import json

    from dslam.experiments.run import execute, summarize, write_outputs

    cfg = sim_config("unicycle", "known", duration=20.0, **ON, **{"output.plots": False})
    seq, _ = kidnapped(simulate(cfg), at=0.4)
    res, rt, ct = execute(cfg, seq)
    s = summarize(seq, res, rt, ct)
    write_outputs(tmp_path, cfg, seq, res, s, plots=False)
    got = json.loads((tmp_path / "summary.json").read_text())
    flags = np.load(tmp_path / "trajectory.npz")["recovered"]
    assert flags.shape == (seq.steps.num_steps,)
    assert got["recoveries"] == int(flags.sum()) >= 1
    off = sim_config("unicycle", "known", duration=20.0, **GATE)
    res2, rt2, _ = execute(off, seq)
    assert summarize(seq, res2, rt2)["recoveries"] is None


def _utias(config, overrides, scale, spec="utias/MRCLAM_Dataset1/Robot1", checkpoint=None):
    """summarize() of ``config`` on ``spec`` with the recorded commands scaled by ``scale``."""
    from dslam.experiments.run import execute, load_data, summarize

    cfg = load_config(config, ["output.plots=false", *overrides])
    model = None
    if checkpoint is not None:
        from dslam.learn.train import eval_model

        model = eval_model(cfg, checkpoint)[0]
    seq = load_data(cfg, spec)
    seq = dataclasses.replace(seq, steps=seq.steps._replace(u=seq.steps.u * scale))
    res, rt, ct = execute(cfg, seq, model=model)
    return summarize(seq, res, rt, ct)


@pytest.mark.slow
def test_utias_commands_scaled_by_0_6_recover():
    """UTIAS Dataset1 robot 1 with every recorded command scaled by 0.6 (an odometry gain far
    off): the hand-tuned filter loses its map for good (measured: ATE 3.89 m, SE(2)-aligned
    3.63 m, 74 % of the sightings rejected); with the recovery (the default 10 frames) it finds
    it again each time (measured: 9 recoveries, 1.52 m, 1.35 m, 14.5 % rejected)."""
    from conftest import require_dataset

    require_dataset("utias")
    off = _utias("configs/utias.yaml", ["recover.enable=false"], 0.6)
    on = _utias("configs/utias.yaml", ["recover.enable=true"], 0.6)
    frac = lambda s: s["obs_rejected"] / (s["obs_rejected"] + s["obs_update"])  # noqa: E731
    assert off["recoveries"] is None and on["recoveries"] >= 1
    assert off["ate_rmse_m"] > 2.5 and off["ate_aligned_rmse_m"] > 2.5 and frac(off) > 0.5
    assert on["ate_rmse_m"] < 0.5 * off["ate_rmse_m"] and on["ate_aligned_rmse_m"] < 0.5 * off["ate_aligned_rmse_m"]
    assert frac(on) < 0.25


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured 30 s on a loaded machine)
def test_batched_sweep_counts_recoveries():
    """The batched evaluator of sweeps brings ``recovered`` back (it gave ``recoveries: None``
    before): on the kidnapped run, with recovery on, each row's recoveries equal the single run's;
    with recovery off the field stays None."""
    from dslam.config import replace_path
    from dslam.experiments.batch import BatchEvaluator
    from dslam.pipeline.summary import summarize

    cfg_on = sim_config("unicycle", "known", duration=30.0, **ON)
    seq, _ = kidnapped(simulate(cfg_on))
    steps = to_device(group_steps(seq.steps), jnp.float64)
    pose0 = jnp.asarray(seq.pose0)
    cfgs = [cfg_on, replace_path(cfg_on, "noise.range_std_m", 0.2)]
    models = [build_model(c) for c in cfgs]
    got = BatchEvaluator(models[0], steps, pose0, batch_size=2)(models)
    for i, c in enumerate(cfgs):
        ref = _run(c, seq)
        np.testing.assert_array_equal(got.result(i).out.recovered, np.asarray(ref.out.recovered))
        assert summarize(seq, got.result(i), 1.0, 1.0)["recoveries"] == int((np.asarray(ref.out.recovered) > 0).sum())
        assert summarize(seq, got.result(i), 1.0, 1.0)["recoveries"] >= 1
    off = build_model(sim_config("unicycle", "known", duration=30.0, **GATE))
    assert got.result(0).out.recovered is not None
    assert BatchEvaluator(off, steps, pose0, batch_size=1)([off]).result(0).out.recovered is None
