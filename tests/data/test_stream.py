"""Event-stream merging and the grouped scan layout."""

import numpy as np
import pytest

from dslam.data.stream import merge_events, pad_steps, validate_steps
from dslam.filter.groups import group_steps


def test_merge_multirate_zero_order_hold():
    odom_t = np.array([0.0, 0.025, 0.05, 0.075, 0.1])
    odom_u = np.arange(10.0).reshape(5, 2)
    frame_t = np.array([0.06, 0.1])
    frames = [np.array([[5.0, 0.1], [6.0, 0.2]]), np.array([[7.0, 0.3]])]
    steps, info = merge_events(
        odom_t, odom_u, frame_t, frames, frame_ids=[np.array([3, 4]), np.array([5])], extra_t=np.array([0.03]), t0=0.0
    )
    np.testing.assert_allclose(steps.t, [0.025, 0.03, 0.05, 0.06, 0.075, 0.1])
    np.testing.assert_allclose(steps.dt, [0.025, 0.005, 0.02, 0.01, 0.015, 0.025])
    # control in force over (t_prev, t]: the last odometry at or before t_prev
    np.testing.assert_allclose(steps.u[:, 0], [0, 2, 2, 4, 4, 6])
    assert steps.z_mask.sum() == 3 and steps.z_mask[3].tolist() == [True, True]
    assert steps.z_id[5].tolist() == [5, -1] and steps.z[5, 0].tolist() == [7.0, 0.3]
    assert steps.z_mask[5].tolist() == [True, False]  # laser at t=0.1 shares the odometry step
    assert info["frame_step"].tolist() == [3, 5] and info["extra_step"].tolist() == [1]
    # two frames at one time share its step: the default max_obs holds both
    two, _ = merge_events(odom_t, odom_u, np.array([0.06, 0.06]), [frames[0], frames[1]], t0=0.0)
    k = int(np.argmin(np.abs(two.t - 0.06)))
    assert two.z_mask.shape[1] == 3 and two.z_mask[k].tolist() == [True, True, True] and two.z_mask.sum() == 3
    np.testing.assert_allclose(two.z[k], [[5.0, 0.1], [6.0, 0.2], [7.0, 0.3]])


def test_merge_rejects_time_going_backwards():
    with pytest.raises(ValueError, match="odom_t.*index 2"):
        merge_events(np.array([0.0, 0.1, 0.05]), np.zeros((3, 2)), np.zeros(0), [])


def _random_steps(rng, T=60, M=5):
    mask = rng.random((T, M)) < 0.15
    mask[rng.random(T) < 0.6] = False
    steps, _ = merge_events(np.arange(T) * 0.1, rng.normal(size=(T, 2)), np.zeros(0), [], t0=-0.1)
    z = rng.normal(size=(T, M, 2))
    return steps._replace(z=z, z_mask=mask, z_id=np.where(mask, 1, -1).astype(np.int32))


@pytest.mark.parametrize("K,Mg", [(1, 5), (4, 2), (7, 1), (20, 3)])
def test_group_layout_maps_every_step_and_observation_once(K, Mg):
    rng = np.random.default_rng(K)
    steps = _random_steps(rng)
    g = group_steps(steps, group_len=K, group_obs=Mg)
    T = steps.num_steps
    # every valid sub-step carries exactly one original step, in order
    flat_dt = g.dt.reshape(-1)[g.valid.reshape(-1)]
    np.testing.assert_array_equal(flat_dt, steps.dt)
    assert g.valid.sum() == T
    # each observation appears exactly once, in its frame order: walking the groups in order
    # (a frame split over several groups included) gives the original (step, column) order
    rows = np.repeat(g.last_step[:, None], g.z.shape[1], 1)[g.z_mask]
    cols = g.obs_col[g.z_mask]
    assert list(zip(rows.tolist(), cols.tolist())) == list(zip(*[a.tolist() for a in np.nonzero(steps.z_mask)]))
    np.testing.assert_array_equal(g.z[g.z_mask], steps.z[rows, cols])
    assert g.dt.shape[1] == K and g.z.shape[1] == Mg
    # (that each frame is applied after its step's prediction is checked where it matters:
    # the grouped filter equals the flat one, tests/filter/test_filter_reference.py)


def test_pad_steps_are_noops_shape():
    rng = np.random.default_rng(0)
    s = _random_steps(rng, T=10)
    p = pad_steps(s, 16)
    assert p.num_steps == 16 and not p.z_mask[10:].any() and (p.dt[10:] == 0).all()


def _steps_with(z, mask, with_cov=True):
    T, M = mask.shape
    steps, _ = merge_events(np.arange(T) * 0.1, np.zeros((T, 2)), np.zeros(0), [], t0=-0.1)
    z_cov = np.tile(2.0 * np.eye(2), (T, M, 1, 1)) if with_cov else None
    return steps._replace(
        z=np.asarray(z, float),
        z_mask=mask,
        z_id=np.where(mask, np.arange(M)[None, :] + 10, -1).astype(np.int32),
        z_cov=z_cov,
    )


def test_gate_ranges_drops_exactly_the_observations_outside_the_span():
    from dslam.data.stream import PAD_RANGE, gate_ranges

    z = np.array([[[0.5, 0.1], [1.0, 0.2], [5.0, 0.3]], [[30.0, 0.4], [30.5, 0.5], [7.0, 0.6]]])
    mask = np.array([[True, True, True], [True, True, False]])
    out, n = gate_ranges(_steps_with(z, mask), 1.0, 30.0)
    assert n == 2  # 0.5 m and 30.5 m; the bounds are kept; a masked slot is not counted
    assert out.z_mask.tolist() == [[False, True, True], [True, False, False]]
    assert out.z[0, 0].tolist() == [PAD_RANGE, 0.0] and out.z_id[0, 0] == -1 and out.z_id[1, 1] == -1
    np.testing.assert_array_equal(out.z_cov[1, 1], np.eye(2))
    np.testing.assert_array_equal(out.z[0, 1:], z[0, 1:])
    assert out.z_id[0, 2] == 12 and out.z_cov[0, 2, 0, 0] == 2.0
    same = _steps_with(z, mask)
    assert gate_ranges(same, 0.0, 100.0) == (same, 0)


@pytest.mark.parametrize("M", [2, 3, 5])
def test_set_max_obs_moves_real_observations_to_the_front_in_order(M):
    from dslam.data.stream import DataError, PAD_RANGE, set_max_obs

    z = np.arange(2 * 3 * 2, dtype=float).reshape(2, 3, 2) + 1.0
    mask = np.array([[False, True, True], [True, False, False]])
    out = set_max_obs(_steps_with(z, mask), M)
    assert out.z.shape == (2, M, 2) and out.z_cov.shape == (2, M, 2, 2)
    assert out.z_mask[:, :2].tolist() == [[True, True], [True, False]] and not out.z_mask[:, 2:].any()
    np.testing.assert_array_equal(out.z[0, :2], z[0, 1:3])  # order kept
    np.testing.assert_array_equal(out.z[1, 0], z[1, 0])
    assert out.z_id[0, :2].tolist() == [11, 12] and out.z_id[1, 0] == 10
    if M > 3:
        assert (out.z[:, 3:, 0] == PAD_RANGE).all() and (out.z_id[:, 3:] == -1).all()
        np.testing.assert_array_equal(out.z_cov[:, 3:], np.broadcast_to(np.eye(2), (2, M - 3, 2, 2)))
    with pytest.raises(
        DataError,
        match=r"here: step 0 \(t = 0\.000 s\) has 2 observations, more than "
        r"filter\.max_obs=1",
    ):
        set_max_obs(_steps_with(z, mask), 1, where="here")


@pytest.mark.parametrize(
    "sets",
    [
        ["sim.duration_s=10.1"],
        ["sim.duration_s=1.3"],
        ["sim.duration_s=10", "sim.laser_rate_hz=3"],
        ["sim.duration_s=0.05"],
    ],
)
def test_simulator_makes_one_step_per_tick_for_any_duration(sets):
    """Durations whose last tick has no laser frame (or no frame at all) are runs of their own
    length, not an assertion error; a duration shorter than one tick is refused, naming the key."""
    from dslam.config import load_config
    from dslam.data.sim import simulate
    from dslam.data.stream import DataError

    cfg = load_config("configs/sim.yaml", sets)
    seq = simulate(cfg)
    K = int(round(cfg.sim.duration_s * cfg.sim.odom_rate_hz))
    assert seq.steps.num_steps == K and np.allclose(seq.steps.t, np.arange(1, K + 1) / cfg.sim.odom_rate_hz)
    validate_steps(seq.steps)
    with pytest.raises(DataError, match="sim.duration_s=0.001"):
        simulate(load_config("configs/sim.yaml", ["sim.duration_s=0.001"]))
