"""With the true noise and no systematic error, the filter is consistent (NEES)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam import metrics
from dslam.data.sim import simulate
from dslam.data.stream import Steps
from dslam.filter.build import build_model
from dslam.filter.groups import group_steps, to_device
from dslam.filter.scan import run_filter
from helpers_sim import sim_config

N_RUNS = 20


def _pad_obs(steps: Steps, M: int) -> Steps:
    T, m = steps.z_mask.shape
    z = np.zeros((T, M, 2))
    z[..., 0] = 1.0
    z[:, :m] = steps.z
    zm = np.zeros((T, M), bool)
    zm[:, :m] = steps.z_mask
    zid = -np.ones((T, M), np.int32)
    zid[:, :m] = steps.z_id
    return steps._replace(z=z, z_mask=zm, z_id=zid)


def _time_averaged_nees(mode):
    """Time average of the run-averaged pose NEES over N_RUNS full-length (120 s)
    simulator runs with the default noise, the filter told the true noise.

    (With 3x larger odometry noise and a 2-degree initial heading error the same
    average sits at ~4.0-4.2, on the upper bound: the EKF-SLAM linearisation
    makes it mildly over-confident, a known property of the method.)"""
    cfg = sim_config(
        "ackermann",
        mode,
        duration=120.0,
        capacity=16,
        **{
            "sim.control_std": [0.1, 1.0],
            "noise.control_std": [0.1, 1.0],
            "sim.init_std": [0.02, 0.02, 0.5],
            "noise.init_std": [0.02, 0.02, 0.5],
        },
    )
    model = build_model(cfg)
    run = jax.jit(lambda s, p: run_filter(model, s, p))
    nees = []
    for seed in range(N_RUNS):
        seq = simulate(cfg, seed=seed)
        steps = to_device(group_steps(_pad_obs(seq.steps, 15), group_len=8, group_obs=8), jnp.float64)
        res = run(steps, jnp.asarray(seq.pose0))
        assert (np.asarray(res.out.decision) != 4).all()
        nees.append(metrics.pose_nees(np.asarray(res.out.pose), np.asarray(res.out.pose_cov), seq.truth))
    nees = np.stack(nees)  # (runs, T)
    per_step = np.nanmean(nees, axis=0)  # average over runs
    return per_step[np.isfinite(per_step)]


def _check_consistent(mode, min_inside):
    """The bounds are the 95 % interval of one step's 20-run average: applied to the time mean over
    thousands of steps they let a covariance 25-35 % off pass. The check that counts is Bar-Shalom's:
    a consistent filter has about 95 % of its steps inside them. The mean is also kept within 0.75
    of 3 (only a little tighter than the bounds, [2.02, 4.16])."""
    lo, hi = metrics.chi2_bounds(3, N_RUNS)
    per_step = _time_averaged_nees(mode)
    mean, inside = float(np.mean(per_step)), float(np.mean((per_step >= lo) & (per_step <= hi)))
    assert lo <= mean <= hi and abs(mean - 3.0) < 0.75, (mean, lo, hi)
    assert inside >= min_inside, (inside, min_inside)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_pose_nees_inside_95_percent_bounds_known_association():
    _check_consistent("known", 0.90)  # measured: mean 3.36, 95.9 % of the steps inside


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_pose_nees_inside_95_percent_bounds_nearest_neighbour():
    _check_consistent("nn", 0.80)  # measured: mean 3.50, 86.8 % inside (NN is a little
    # over-confident: its wrong or late associations)


def test_nees_detects_overconfidence():
    """The same check fails when the filter under-states its noise 4x."""
    cfg = sim_config(
        "ackermann",
        "known",
        duration=30.0,
        capacity=16,
        **{
            "sim.control_std": [0.3, 2.0],
            "noise.control_std": [0.075, 0.5],
            "noise.range_std_m": 0.05,
            "noise.bearing_std_deg": 0.5,
        },
    )
    model = build_model(cfg)
    seq = simulate(cfg)
    steps = to_device(group_steps(seq.steps), jnp.float64)
    res = jax.jit(lambda s, p: run_filter(model, s, p))(steps, jnp.asarray(seq.pose0))
    n = metrics.pose_nees(np.asarray(res.out.pose), np.asarray(res.out.pose_cov), seq.truth)
    assert np.nanmean(n) > metrics.chi2_bounds(3, N_RUNS)[1]


def test_summary_reports_the_nees_of_the_last_30_percent():
    """summary.json's nees_last30_*: the same chi-square test as nees_* on the steps from 70 % of
    the run on (the car park's held-out part), not the whole run."""
    from dslam.experiments.run import execute, summarize

    cfg = sim_config("ackermann", "known", duration=30.0, capacity=16)
    seq = simulate(cfg)
    res, rt, ct = execute(cfg, seq)
    s = summarize(seq, res, rt, ct)
    n = metrics.pose_nees(np.asarray(res.out.pose, np.float64), np.asarray(res.out.pose_cov, np.float64), seq.truth)
    T = n.shape[0]
    tail = n[T - int(round(0.3 * T)) :]
    assert s["nees_last30_mean"] == pytest.approx(float(np.nanmean(tail)), rel=1e-12)
    assert s["nees_mean"] == pytest.approx(float(np.nanmean(n)), rel=1e-12)
    assert abs(s["nees_last30_mean"] - s["nees_mean"]) > 1e-6
    assert s["nees_last30_inside"] == (s["nees_lo"] <= s["nees_last30_mean"] <= s["nees_hi"])
