"""Gradients through the whole scan (vs finite differences) and vmap over parameters."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam.data.sim import simulate
from dslam.filter.build import build_model
from dslam.filter.groups import group_steps, to_device
from dslam.filter.scan import run_filter
from helpers_sim import sim_config


def _setup(duration=8.0, mode="known", chunk=None):
    cfg = sim_config("ackermann", mode, duration=duration, **{"noise.pose_std": [0.01, 0.01, 0.1]})
    seq = simulate(cfg)
    model = build_model(cfg)
    steps = to_device(group_steps(seq.steps), jnp.float64)
    truth = jnp.asarray(seq.truth.pose)
    p0 = jnp.asarray(seq.pose0)

    def loss(noise):
        m = eqx.tree_at(lambda mm: mm.noise, model, noise)
        res = run_filter(m, steps, p0, chunk=chunk)
        e = res.out.pose[:, :2] - truth[:, :2]
        return jnp.mean(jnp.sum(e**2, -1)) + 0.1 * jnp.mean(res.out.innov_nll)

    return model, loss


def _fd_check(model, loss, eps=1e-5):
    g = jax.jit(jax.grad(loss))(model.noise)
    f = jax.jit(loss)
    leaves, treedef = jax.tree_util.tree_flatten(model.noise)
    gleaves = jax.tree_util.tree_leaves(g)
    checked = 0
    for li, (leaf, gl) in enumerate(zip(leaves, gleaves)):
        for i in range(leaf.shape[0]):

            def at(delta):
                new = list(leaves)
                new[li] = leaf.at[i].add(delta)
                return float(f(jax.tree_util.tree_unflatten(treedef, new)))

            fd = (at(eps) - at(-eps)) / (2 * eps)
            an = float(gl[i])
            if abs(fd) < 1e-7 and abs(an) < 1e-7:
                continue
            assert abs(an - fd) <= 1e-5 * max(abs(fd), abs(an)), (li, i, an, fd)
            checked += 1
    return checked


def test_grad_matches_central_differences():
    model, loss = _setup()
    assert _fd_check(model, loss) >= 8  # control, pose, measurement and initial noise all matter


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_grad_with_chunked_checkpointing_matches_unchunked():
    model, loss = _setup(duration=6.0)
    _, loss_c = _setup(duration=6.0, chunk=7)
    g = jax.jit(jax.grad(loss))(model.noise)
    gc = jax.jit(jax.grad(loss_c))(model.noise)
    for a, b in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(gc)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-14)


def test_vmap_over_8_parameter_sets_equals_separate_runs():
    cfg = sim_config("ackermann", "nn", duration=12.0)
    seq = simulate(cfg)
    model = build_model(cfg)
    steps = to_device(group_steps(seq.steps), jnp.float64)
    p0 = jnp.asarray(seq.pose0)
    scales = jnp.linspace(-0.5, 0.5, 8)
    batch = jax.vmap(lambda s: jax.tree_util.tree_map(lambda x: x + s, model.noise))(scales)
    gates = jnp.stack([model.gates.at[0].set(g) for g in np.linspace(4.0, 9.0, 8)])
    params, static = eqx.partition(model, eqx.is_array)
    bparams = eqx.tree_at(lambda p: (p.noise, p.gates), params, (batch, gates))

    def one(p):
        return run_filter(eqx.combine(p, static), steps, p0)

    out_b = jax.jit(jax.vmap(one))(bparams)
    single = jax.jit(one)
    n_upd = []
    for i in range(8):
        pi = jax.tree_util.tree_map(lambda x: x[i], bparams)
        r = single(pi)
        np.testing.assert_allclose(np.asarray(out_b.out.pose[i]), np.asarray(r.out.pose), rtol=0, atol=1e-10)
        np.testing.assert_allclose(np.asarray(out_b.final.cov[i]), np.asarray(r.final.cov), rtol=0, atol=1e-12)
        assert (np.asarray(out_b.out.decision[i]) == np.asarray(r.out.decision)).all()
        n_upd.append(int((np.asarray(r.out.decision) == 1).sum()))
    assert len(set(n_upd)) > 1, "the 8 parameter sets must actually differ in behaviour"
