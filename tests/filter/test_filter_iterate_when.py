"""Iterating only the poorly linearised updates (``filter.iterate_when``): it equals the
NumPy reference, it is refused where it means nothing, and it does what it is for: after a
blind stretch with a large heading drift, the one linear update of the EKF and of the FEJ
filter overshoots the heading, the iterated one does not."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam.config import Config, ConfigError, config_from_dict, config_to_dict
from dslam.data.stream import Steps
from dslam.experiments.run import summarize, to_jax_steps
from dslam.filter.build import build_model
from dslam.filter.scan import run_filter
from dslam.reference.models_np import meas_np_from_config
from helpers_sim import rel_err, run_both, sim_config
from test_filter_reference import _assert_matches_reference


@pytest.mark.parametrize("model,fej", [("unicycle", True), ("ackermann", False), ("se2", True)])
def test_adaptive_iteration_matches_numpy_reference(model, fej):
    """A small factor makes some updates iterate and leaves others alone (the reference
    says which); the JAX filter takes the same branch at each (its ``iterated`` record is the
    reference's), so it equals the reference, and differs from both the one-linearisation
    filter and the iterated-everywhere one."""
    over = {"filter.iterations": 3, "filter.iterate_when": 0.01, "filter.fej": fej}
    res, ref, seq = run_both(sim_config(model, "nn", duration=20.0, **over))
    _assert_matches_reference(res, ref)
    n_upd, n_it = int((ref["decision"] == 1).sum()), int(ref["iterated"].sum())
    assert 10 <= n_it <= n_upd - 10, (n_it, n_upd)
    assert summarize(seq, res, 1.0, None)["obs_iterated"] == n_it  # what summary.json reports
    one, _, _ = run_both(sim_config(model, "nn", duration=20.0, **{"filter.fej": fej}), seq=seq)
    assert rel_err(res.final.mean, one.final.mean) > 1e-9
    if not fej:
        every, _, _ = run_both(sim_config(model, "nn", duration=20.0, **{"filter.iterations": 3}), seq=seq)
        assert rel_err(res.final.mean, every.final.mean) > 1e-9


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_a_large_factor_never_iterates():
    res, ref, seq = run_both(
        sim_config(
            "unicycle", "nn", duration=10.0, **{"filter.iterations": 3, "filter.iterate_when": 1e6, "filter.fej": True}
        )
    )
    assert int(ref["iterated"].sum()) == 0 and int(np.asarray(res.out.iterated).sum()) == 0
    fej, _, _ = run_both(sim_config("unicycle", "nn", duration=10.0, **{"filter.fej": True}), seq=seq)
    assert rel_err(res.final.mean, fej.final.mean) < 1e-12  # two programs: rounding may differ


def test_iterate_when_is_refused_without_iterations_and_fej_iterations_without_it():
    with pytest.raises(ConfigError, match="filter.iterate_when = 1.0 with filter.iterations = 1"):
        build_model(sim_config("unicycle", "nn", **{"filter.iterate_when": 1.0}))
    with pytest.raises(ConfigError, match="filter.iterate_when"):  # the message names the way out
        build_model(sim_config("unicycle", "nn", **{"filter.iterations": 3, "filter.fej": True}))
    d = config_to_dict(Config())
    d["filter"]["iterate_when"] = 0.0
    with pytest.raises(ConfigError, match="filter.iterate_when"):
        config_from_dict(d)


def _drive_blind(filt, drift_deg=40.0, n_blind=1000, v=0.2):
    """A robot maps landmarks 0 and 1 at the origin, then drives 4 m straight along x seeing
    nothing while its odometry claims a turn of ``drift_deg``; at the end one frame re-observes
    both. Observations are exact. Returns (pose error before, after the frame (3,), the
    filter's heading std after [rad])."""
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
    d["assoc"]["mode"] = "known"
    d["filter"].update(capacity=4, **filt)
    cfg = config_from_dict(d)
    lms = np.array([[2.0, 2.0], [2.0, -2.0]])
    meas = meas_np_from_config(cfg.sensor)
    T = n_blind + 2
    u = np.zeros((T, 2))
    u[1 : 1 + n_blind] = [v, np.deg2rad(drift_deg) / (n_blind * 0.02)]  # the claimed turn is never made
    end = np.array([v * n_blind * 0.02, 0.0, 0.0])
    z = np.tile([1.0, 0.0], (T, 2, 1))
    zm, zid = np.zeros((T, 2), bool), -np.ones((T, 2), np.int32)
    for k, pose in ((0, np.zeros(3)), (T - 1, end)):
        for j in (0, 1):
            z[k, j], zm[k, j], zid[k, j] = meas.predict(pose, lms[j])[0], True, j
    dt = np.full(T, 0.02)
    dt[0] = 0.0
    steps = Steps(t=np.cumsum(dt), dt=dt, u=u, z=z, z_mask=zm, z_id=zid)
    res = jax.jit(run_filter)(build_model(cfg), to_jax_steps(steps, jnp.float64), jnp.zeros(3))
    pose = np.asarray(res.out.pose)
    return pose[-2] - end, pose[-1] - end, float(np.sqrt(res.final.cov[2, 2]))


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_iterating_the_poorly_linearised_update_stops_the_heading_overshoot():
    before, _, _ = _drive_blind({"fej": True})
    assert np.degrees(before[2]) > 39.0 and np.hypot(*before[:2]) > 1.0  # 40 deg, 1.4 m off
    for plain in ({}, {"fej": True}):
        _, e_lin, _ = _drive_blind(plain)
        _, e_it, s_it = _drive_blind(dict(plain, iterations=3, iterate_when=1.0))
        # one linearisation at 40 deg: the heading swings past the truth (-5 deg), 0.28 m off
        assert np.degrees(e_lin[2]) < -4.0 and np.hypot(*e_lin[:2]) > 0.25, e_lin
        # iterated: within 1.5 deg (the filter's own std is ~1 deg) and half the position error
        assert abs(np.degrees(e_it[2])) < 1.5 and abs(e_it[2]) < 2.0 * s_it, (e_it, s_it)
        assert np.hypot(*e_it[:2]) < 0.6 * np.hypot(*e_lin[:2]), (e_lin, e_it)
