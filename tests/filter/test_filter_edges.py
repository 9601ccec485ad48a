"""Edge cases: empty/full maps, capacity overflow, angle wrapping, no NaN anywhere."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam.data.sim import simulate
from dslam.data.stream import Steps
from dslam.filter.build import build_model
from dslam.filter.groups import group_steps, to_device
from dslam.filter.scan import run_filter
from dslam.filter.state import DROPPED, NEW, UPDATE
from helpers_sim import run_both, sim_config


def _finite_tree(t):
    return all(
        bool(jnp.all(jnp.isfinite(x)))
        for x in jax.tree_util.tree_leaves(t)
        if eqx.is_array(x) and jnp.issubdtype(x.dtype, jnp.floating)
    )


def _loss_and_grad(cfg, seq):
    model = build_model(cfg)
    steps = to_device(group_steps(seq.steps), jnp.float64)
    truth = jnp.asarray(seq.truth.pose)

    def loss(noise):
        m = eqx.tree_at(lambda mm: mm.noise, model, noise)
        r = run_filter(m, steps, jnp.asarray(seq.pose0))
        return jnp.mean((r.out.pose[:, :2] - truth[:, :2]) ** 2) + jnp.mean(r.out.innov_nll), r

    (val, res), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(model.noise)
    return val, res, g


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_empty_map_no_observations():
    cfg = sim_config("ackermann", "nn", duration=5.0, capacity=8)
    seq = simulate(cfg)
    st = seq.steps
    seq.steps = st._replace(z_mask=np.zeros_like(st.z_mask))
    val, res, g = _loss_and_grad(cfg, seq)
    assert not bool(res.final.active.any())
    assert np.isfinite(float(val)) and _finite_tree(g) and _finite_tree(res)
    # the landmark blocks of an empty map stay exactly zero
    assert float(jnp.abs(res.final.cov[3:, :]).max()) == 0.0


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_capacity_overflow_is_counted_and_safe():
    cfg = sim_config("ackermann", "nn", duration=20.0, capacity=4)
    res, ref, seq = run_both(cfg)
    dec = np.asarray(res.out.decision)
    assert bool(res.final.active.all())  # full map
    assert (dec == NEW).sum() == 4
    assert (dec == DROPPED).sum() > 0  # overflow counted, never written
    assert (dec == ref["decision"]).all()
    val, res2, g = _loss_and_grad(cfg, seq)
    assert np.isfinite(float(val)) and _finite_tree(g) and _finite_tree(res2)


def test_full_map_known_association_overflow():
    cfg = sim_config("ackermann", "known", duration=20.0, capacity=5)
    res, ref, seq = run_both(cfg)
    dec = np.asarray(res.out.decision)
    ids = np.asarray(res.final.ids)
    assert len(set(ids.tolist())) == 5 and (ids >= 0).all()
    assert (dec == DROPPED).sum() > 0 and (dec == ref["decision"]).all()
    # observations of unmapped beacons never update a mapped slot
    zid = np.asarray(seq.steps.z_id)
    assert not np.any((dec == UPDATE) & ~np.isin(zid, ids))


def _circle_steps(T=400, dt=0.05, v=2.0, w=1.0):
    """A unicycle driving circles (heading crosses +-pi repeatedly) around a landmark
    at the centre seen at bearing +90 deg, and one outside seen near +-180 deg."""
    t = np.arange(1, T + 1) * dt
    u = np.tile([v, w], (T, 1))
    R = v / w
    pose, poses = np.array([0.0, -R, 0.0]), []
    lms = np.array([[0.0, 0.0], [0.0, -R - 3.0]])
    for _ in range(T):
        m = pose[2] + 0.5 * w * dt
        pose = np.array(
            [
                pose[0] + v * dt * math.cos(m),
                pose[1] + v * dt * math.sin(m),
                (pose[2] + w * dt + math.pi) % (2 * math.pi) - math.pi,
            ]
        )
        poses.append(pose)
    poses = np.array(poses)
    z = np.zeros((T, 2, 2))
    for k, p in enumerate(poses):
        for i, lm in enumerate(lms):
            d = lm - p[:2]
            z[k, i] = [np.hypot(*d), (math.atan2(d[1], d[0]) - p[2] + math.pi) % (2 * math.pi) - math.pi]
    mask = np.zeros((T, 2), bool)
    mask[::5] = True
    steps = Steps(t=t, dt=np.full(T, dt), u=u, z=z, z_mask=mask, z_id=np.tile([0, 1], (T, 1)).astype(np.int32))
    return steps, poses, lms


def test_angle_wrapping_heading_and_bearing():
    steps, poses, lms = _circle_steps()
    assert np.sum(np.abs(np.diff(poses[:, 2])) > math.pi) >= 2  # heading crosses +-pi
    far = steps.z[steps.z_mask[:, 1], 1, 1]
    assert np.any(np.abs(far) > math.pi - 0.3)  # bearings near +-pi
    cfg = sim_config(
        "unicycle", "known", capacity=4, **{"sensor.bearing_offset_deg": 0.0, "noise.init_std": [0.0, 0.0, 0.0]}
    )
    model = build_model(cfg)
    res = jax.jit(lambda s, p: run_filter(model, s, p))(
        to_device(group_steps(steps), jnp.float64), jnp.asarray([0.0, -2.0, 0.0])
    )
    pose = np.asarray(res.out.pose)
    err = pose[:, :2] - poses[:, :2]
    dth = (pose[:, 2] - poses[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(err).max() < 1e-6 and np.abs(dth).max() < 1e-6  # noise-free data: exact tracking
    assert np.all(pose[:, 2] >= -math.pi) and np.all(pose[:, 2] < math.pi)
    nis = np.asarray(res.out.nis)[np.asarray(res.out.decision) == UPDATE]
    assert nis.size > 100 and nis.max() < 1e-6  # no 2*pi innovations
