"""Preintegrated predictions (dslam.filter.preint) against the step-by-step loop.

The preintegrated path is the default for the shipped (SE(2)-equivariant) motion models;
``run_filter(..., preintegrate=False)`` is the step-by-step loop it rearranges. The two
must agree to float64 rounding, values and gradients, with FEJ, with a lagged control
correction and with anisotropic additive pose noise.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam.config import load_config
from dslam.data.sim import simulate
from dslam.filter.build import build_model
from dslam.filter.groups import group_steps, to_device
from dslam.filter.scan import run_filter
from dslam.learn.correction import AbstractCorrection, make_correction
from dslam.models.motion import Ackermann, SE2Odometry, Unicycle
from tests.extending_example import DiffDrive
from tests.helpers_sim import sim_config


def _compose(T, x):
    c, s = np.cos(T[2]), np.sin(T[2])
    return np.array([T[0] + c * x[0] - s * x[1], T[1] + s * x[0] + c * x[1], T[2] + x[2]])


@pytest.mark.parametrize(
    "motion,u", [(Ackermann(), [2.0, 0.2]), (Unicycle(), [1.5, 0.4]), (SE2Odometry(), [0.1, 0.02, 0.05])]
)
def test_shipped_models_are_se2_equivariant(motion, u):
    """step(T x) = T step(x), and F = I + J (x' - x) e3^T, which the closed form relies on."""
    assert motion.se2_equivariant
    rng = np.random.default_rng(0)
    u = jnp.asarray(u)
    for _ in range(5):
        x, T = rng.normal(size=3), rng.normal(size=3) * [5, 5, 2]
        a = np.asarray(motion.step(jnp.asarray(_compose(T, x)), u, 0.05))
        b = _compose(T, np.asarray(motion.step(jnp.asarray(x), u, 0.05)))
        np.testing.assert_allclose(a[:2], b[:2], atol=1e-12)
        assert abs(np.angle(np.exp(1j * (a[2] - b[2])))) < 1e-12
        x2, F, _ = motion.step_and_jacobians(jnp.asarray(x), u, 0.05)
        d = np.asarray(x2 - x)
        np.testing.assert_allclose(np.asarray(F), [[1, 0, -d[1]], [0, 1, d[0]], [0, 0, 1]], atol=1e-12)


def test_a_model_without_the_flag_keeps_the_loop():
    assert not DiffDrive.se2_equivariant
    cfg = sim_config("unicycle", "known", duration=5.0)
    seq = simulate(cfg)
    model = dataclasses.replace(build_model(cfg), motion=DiffDrive())
    steps = to_device(group_steps(seq.steps), jnp.float64)
    with pytest.raises(ValueError, match="se2_equivariant"):
        run_filter(model, steps, jnp.asarray(seq.pose0), preintegrate=True)
    run_filter(model, steps, jnp.asarray(seq.pose0))  # default: the loop, no error


def _both(model, seq, **kw):
    steps = to_device(group_steps(seq.steps), jnp.float64)
    p0 = jnp.asarray(seq.pose0)
    f = eqx.filter_jit(lambda m, pre: run_filter(m, steps, p0, preintegrate=pre, **kw))
    return f(model, False), f(model, True)


def _assert_same(a, b, tol=1e-9):
    for name in ("pose", "pose_cov", "innov", "nis", "innov_nll"):
        x, y = np.asarray(getattr(a.out, name)), np.asarray(getattr(b.out, name))
        scale = max(1.0, float(np.max(np.abs(x))))
        assert np.max(np.abs(x - y)) <= tol * scale, name
    np.testing.assert_array_equal(np.asarray(a.out.decision), np.asarray(b.out.decision))
    np.testing.assert_allclose(np.asarray(b.final.cov), np.asarray(a.final.cov), atol=tol)
    np.testing.assert_allclose(np.asarray(b.final.mean), np.asarray(a.final.mean), atol=tol)


CASES = [
    ("ackermann", "nn", {}),
    ("unicycle", "known", {"filter.fej": True}),
    ("se2", "nn", {}),
    ("ackermann", "known", {"noise.pose_std": [0.05, 0.01, 0.5], "filter.fej": True}),
]


@pytest.mark.parametrize("motion,mode,over", CASES)
def test_preintegrated_equals_step_by_step(motion, mode, over):
    cfg = sim_config(motion, mode, duration=30.0, **over)
    seq = simulate(cfg)
    a, b = _both(build_model(cfg), seq)
    _assert_same(a, b)


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
def test_preintegrated_equals_step_by_step_with_a_lagged_correction():
    """The lag's associative scan (Correction.controls_sequence) against the loop's
    step-by-step recursion, through the whole filter, from a carried aux too."""
    cfg = load_config(
        "configs/sim.yaml",
        ["sim.duration_s=20", "filter.capacity=16", "net.motion=true", "net.lag=true", "net.lag_init_s=0.3"],
    )
    seq = simulate(cfg)
    corr = make_correction(cfg, {"u_in": [2.4, 0.3], "dt_in": 0.025, "r_in": 17.0, "b_in": 0.9}, jax.random.PRNGKey(0))
    corr = eqx.tree_at(lambda c: c.u_gain, corr, corr.u_gain + 0.1)
    model = build_model(cfg, correction=corr)
    a, b = _both(model, seq)
    _assert_same(a, b)
    for x, y in zip(jax.tree_util.tree_leaves(a.aux), jax.tree_util.tree_leaves(b.aux)):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), atol=1e-12)
    aux0 = (jnp.asarray([0.5, -0.05]), jnp.asarray(1.0))
    a, b = _both(model, seq, aux0=aux0)
    _assert_same(a, b)


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
def test_lag_sequence_equals_the_default_scan():
    """Correction.controls_sequence against AbstractCorrection's scan of controls, with
    padding, zero-length steps and a sequence that starts before the robot moves."""
    cfg = load_config("configs/sim.yaml", ["net.motion=true", "net.lag=true", "net.lag_init_s=0.2"])
    corr = make_correction(cfg, {"u_in": [2.4, 0.3], "dt_in": 0.025, "r_in": 17.0, "b_in": 0.9}, jax.random.PRNGKey(1))
    rng = np.random.default_rng(2)
    N = 200
    u = jnp.asarray(rng.normal(size=(N, 2)))
    dt = jnp.asarray(np.where(rng.random(N) < 0.2, 0.0, 0.025))
    dt = dt.at[:7].set(0.0)
    valid = jnp.asarray(rng.random(N) > 0.1)
    for aux in (corr.init_aux(jnp.float64), (jnp.asarray([0.3, 0.1]), jnp.asarray(1.0))):
        u1, a1 = AbstractCorrection.controls_sequence(corr, u, dt, valid, aux)
        u2, a2 = corr.controls_sequence(u, dt, valid, aux)
        keep = np.asarray(valid)
        np.testing.assert_allclose(np.asarray(u2)[keep], np.asarray(u1)[keep], atol=1e-12)
        for x, y in zip(a1, a2):
            np.testing.assert_allclose(np.asarray(y), np.asarray(x), atol=1e-12)


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
def test_gradients_of_both_paths_agree():
    cfg = sim_config("unicycle", "known", duration=20.0, **{"noise.pose_std": [0.02, 0.01, 0.3]})
    seq = simulate(cfg)
    steps = to_device(group_steps(seq.steps), jnp.float64)
    p0 = jnp.asarray(seq.pose0)
    truth = jnp.asarray(seq.truth.pose[:, :2])
    model = build_model(cfg)

    def loss(noise, pre):
        m = eqx.tree_at(lambda mm: mm.noise, model, noise)
        out = run_filter(m, steps, p0, preintegrate=pre).out
        return jnp.mean(jnp.sum((out.pose[:, :2] - truth) ** 2, -1)) + jnp.mean(out.pose_cov[:, 2, 2])

    g = [jax.jit(jax.grad(loss), static_argnums=1)(model.noise, pre) for pre in (False, True)]
    for x, y in zip(jax.tree_util.tree_leaves(g[0]), jax.tree_util.tree_leaves(g[1])):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-7, atol=1e-12)
        assert np.all(np.isfinite(np.asarray(y)))


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
def test_float32_preintegrated_runs_without_nan():
    cfg = sim_config("ackermann", "nn", duration=30.0)
    seq = simulate(cfg)
    steps = to_device(group_steps(seq.steps), jnp.float32)
    res = run_filter(build_model(cfg).astype(jnp.float32), steps, jnp.asarray(seq.pose0, jnp.float32))
    assert np.all(np.isfinite(np.asarray(res.out.pose))) and np.all(np.isfinite(np.asarray(res.out.pose_cov)))
