"""Deferred landmark initialisation (``assoc.defer_new``): the relative heading variance,
the rule, and what it is for: after a blind stretch, a landmark first seen before a mapped
one is placed in the map's frame, not in the drifted one."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam.config import config_from_dict, config_to_dict, Config
from dslam.data.stream import Steps
from dslam.experiments.run import to_jax_steps
from dslam.filter.build import build_model
from dslam.filter.observe import poorly_linearised, relative_heading_var
from dslam.filter.scan import run_filter
from dslam.filter.state import DEFERRED, NEW, UPDATE
from dslam.reference.models_np import meas_np_from_config


def _spd_state(rng, n_slots=6, active=(0, 2, 3)):
    D = 3 + 2 * n_slots
    A = rng.normal(size=(D, D))
    P = A @ A.T + 0.1 * np.eye(D)
    act = np.zeros(n_slots, bool)
    act[list(active)] = True
    keep = np.r_[np.ones(3, bool), np.repeat(act, 2)]
    P[~keep, :] = 0.0
    P[:, ~keep] = 0.0
    return P, act, keep


def test_relative_heading_var_is_the_schur_complement():
    rng = np.random.default_rng(0)
    P, act, keep = _spd_state(rng)
    idx = np.where(keep[3:])[0] + 3
    b = P[idx, 2]
    want = P[2, 2] - b @ np.linalg.solve(P[np.ix_(idx, idx)], b)
    got = float(relative_heading_var(jnp.asarray(P), jnp.asarray(act)))
    assert abs(got - want) <= 1e-9 * P[2, 2], (got, want)
    assert 0.0 < want < P[2, 2]
    # float32 runs (and gives the same to its precision)
    got32 = float(relative_heading_var(jnp.asarray(P, jnp.float32), jnp.asarray(act)))
    assert np.isfinite(got32) and abs(got32 - want) <= 1e-3 * P[2, 2]


def test_defer_needs_two_mapped_landmarks_and_a_large_enough_error():
    rng = np.random.default_rng(1)
    P, act, _ = _spd_state(rng, active=(0, 1))
    R = jnp.diag(jnp.asarray([0.1**2, 0.01**2]))
    var = float(relative_heading_var(jnp.asarray(P), jnp.asarray(act)))
    r_edge = 1.0 * 0.1 / (2.0 * var)  # 2 r var = factor * sigma_r
    P, act = jnp.asarray(P), jnp.asarray(act)
    assert bool(poorly_linearised(P, act, jnp.asarray([1.01 * r_edge, 0.0]), R, 1.0))
    assert not bool(poorly_linearised(P, act, jnp.asarray([0.99 * r_edge, 0.0]), R, 1.0))
    one = act.at[1].set(False)  # one landmark fixes no orientation
    assert not bool(poorly_linearised(P, one, jnp.asarray([1e3 * r_edge, 0.0]), R, 1.0))


def _blind_stretch(defer_new, defer_new_known=True):
    """A robot at rest at the origin maps landmarks 0 and 1, then sees nothing for 20 s while
    its odometry claims a slow turn (the heading estimate drifts by 23 deg); then one frame
    sees the new landmark 2 first and the mapped 0 and 1 after it, and the next frame sees
    landmark 2 again. Observations are exact; returns (decisions (T, 3), final state, truth)."""
    d = config_to_dict(Config())
    d["motion"]["model"] = "unicycle"
    d["sensor"].update(bearing_offset_deg=0.0, range_min_m=0.0, range_max_m=20.0)
    d["noise"].update(
        control_std=[0.05, 30.0],
        pose_std=[0.0, 0.0, 0.0],
        range_std_m=0.05,
        bearing_std_deg=0.5,
        init_std=[0.0, 0.0, 0.0],
    )
    d["assoc"].update(mode="known", defer_new=defer_new, defer_new_known=defer_new_known)
    d["filter"]["capacity"] = 4
    cfg = config_from_dict(d)
    lms = np.array([[3.0, 0.0], [0.0, 3.0], [-3.0, 1.0]])
    meas = meas_np_from_config(cfg.sensor)
    z_of = lambda j: meas.predict(np.zeros(3), lms[j])[0]  # noqa: E731 (the truth: at the origin)
    n_blind = 1000
    T = 1 + n_blind + 2
    u = np.zeros((T, 2))
    u[1 : 1 + n_blind, 1] = np.deg2rad(23.0) / (n_blind * 0.02)  # claimed turn, never made
    z = np.tile([1.0, 0.0], (T, 3, 1))
    zm = np.zeros((T, 3), bool)
    zid = -np.ones((T, 3), np.int32)
    frames = {0: [0, 1], 1 + n_blind: [2, 0, 1], 2 + n_blind: [2]}
    for k, ids in frames.items():
        for m, j in enumerate(ids):
            z[k, m], zm[k, m], zid[k, m] = z_of(j), True, j
    dt = np.full(T, 0.02)
    dt[0] = 0.0
    steps = Steps(t=np.cumsum(dt), dt=dt, u=u, z=z, z_mask=zm, z_id=zid)
    res = jax.jit(run_filter)(build_model(cfg), to_jax_steps(steps, jnp.float64), jnp.zeros(3))
    return np.asarray(res.out.decision), res.final, lms, frames


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_deferral_places_a_landmark_seen_after_a_blind_stretch_in_the_maps_frame():
    dec0, final0, lms, frames = _blind_stretch(None)
    dec1, final1, _, _ = _blind_stretch(1.0)
    k1, k2 = sorted(frames)[1:]
    assert list(dec0[k1]) == [NEW, UPDATE, UPDATE] and dec0[k2, 0] == UPDATE
    assert list(dec1[k1]) == [DEFERRED, UPDATE, UPDATE] and dec1[k2, 0] == NEW  # after the heading is fixed

    def lm_err(final):
        slot = int(np.where(np.asarray(final.ids) == 2)[0][0])
        return float(np.hypot(*(np.asarray(final.landmarks[slot]) - lms[2])))

    e0, e1 = lm_err(final0), lm_err(final1)
    # linearised at a 23 deg error, the EKF leaves landmark 2 ~r d^2 / 2 off (measured 0.123 m);
    # deferred, it is placed after landmarks 0 and 1 have fixed the heading: measured 0.9 mm off,
    # and the final pose 0.3 mm / 0.02 deg from the truth (without deferral 5 mm / 0.57 deg)
    assert e0 > 0.1 and e1 < 2e-3, (e0, e1)
    p0, p1 = float(jnp.max(jnp.abs(final0.pose))), float(jnp.max(jnp.abs(final1.pose)))
    assert p1 < 1e-3 and p1 < 0.1 * p0, (p0, p1)


def test_defer_new_must_be_positive():
    from dslam.config import ConfigError

    d = config_to_dict(Config())
    d["assoc"]["defer_new"] = -1.0
    with pytest.raises(ConfigError, match="assoc.defer_new"):
        config_from_dict(d)


@pytest.mark.parametrize("mode", ["known", "nn", "jcbb"])
@pytest.mark.parametrize("known_too", [True, False])
def test_defer_new_known_false_switches_deferral_off_only_with_the_known_association(mode, known_too):
    """assoc.defer_new_known: false leaves assoc.defer_new out of the filter built for
    assoc.mode known (a training config with the known association), and in for nn / jcbb."""
    d = config_to_dict(Config())
    d["assoc"].update(mode=mode, defer_new=1.0, defer_new_known=known_too)
    got = build_model(config_from_dict(d)).assoc.defer_new
    assert got == (None if (mode == "known" and not known_too) else 1.0)
    d["assoc"]["defer_new"] = None
    assert build_model(config_from_dict(d)).assoc.defer_new is None


@pytest.mark.slow  # the blind stretch compiles a 1000-step scan
def test_defer_new_known_false_is_the_filter_without_deferral_with_the_known_association():
    """The blind stretch (known association), where deferral changes the decisions: with
    assoc.defer_new_known false and assoc.defer_new 1.0 every decision and the final state are
    those of assoc.defer_new null, to the bit."""
    dec0, final0, _, _ = _blind_stretch(None)
    dec1, final1, _, _ = _blind_stretch(1.0, defer_new_known=False)
    dec2, _, _, _ = _blind_stretch(1.0)
    assert np.array_equal(dec0, dec1)
    assert (dec2 == DEFERRED).any() and not (dec1 == DEFERRED).any()
    for a, b in zip(jax.tree_util.tree_leaves(final0), jax.tree_util.tree_leaves(final1)):
        assert np.array_equal(np.asarray(a), np.asarray(b))
