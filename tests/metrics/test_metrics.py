"""Hand-computed checks of dslam.metrics."""

import json
import math

import numpy as np
import pytest

from dslam.data.stream import GroundTruth
from dslam import metrics as M


def _truth(pose, pose_mask=None, heading_mask=None):
    pose = np.asarray(pose, dtype=np.float64)
    t = pose.shape[0]
    pm = np.ones(t, bool) if pose_mask is None else np.asarray(pose_mask, bool)
    hm = pm.copy() if heading_mask is None else np.asarray(heading_mask, bool)
    return GroundTruth(pose, pm, hm, np.zeros((0, 2)), np.zeros(0, np.int32))


def _rot(th):
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def _assert_json_plain(d):
    """Only Python scalars / None / lists / tuples of them; json-serialisable."""
    json.dumps(d)
    for k, v in d.items():
        items = v if isinstance(v, (list, tuple)) else [v]
        for x in items:
            xs = x if isinstance(x, tuple) else (x,)
            for y in xs:
                assert type(y) in (float, int, bool, type(None)), (k, type(y))


# --------------------------------------------------------------------------- wrap_angle


def test_wrap_angle_pi_and_multiples():
    assert M.wrap_angle(math.pi) == math.pi
    assert M.wrap_angle(-math.pi) == math.pi
    assert M.wrap_angle(3 * math.pi) == pytest.approx(math.pi, abs=1e-12)
    assert M.wrap_angle(-3 * math.pi) == pytest.approx(math.pi, abs=1e-12)
    assert M.wrap_angle(2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert M.wrap_angle(-2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert M.wrap_angle(4 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert M.wrap_angle(0.5 + 2 * math.pi) == pytest.approx(0.5, abs=1e-12)
    assert M.wrap_angle(-0.5 - 4 * math.pi) == pytest.approx(-0.5, abs=1e-12)
    assert M.wrap_angle(-math.pi + 0.1) == pytest.approx(-math.pi + 0.1, abs=1e-15)
    assert M.wrap_angle(0.0) == 0.0


def test_wrap_angle_array_range_and_shape():
    a = np.linspace(-20, 20, 4001).reshape(1, -1)
    w = M.wrap_angle(a)
    assert w.shape == a.shape
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    # same angle: differs by a multiple of 2 pi
    k = (a - w) / (2 * math.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)


# --------------------------------------------------------------------------- Umeyama


def test_umeyama_recovers_rotation_and_translation():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(10, 2)) * 5
    r_true, t_true = _rot(0.7), np.array([1.5, -2.0])
    dst = src @ r_true.T + t_true
    r, t = M.umeyama_se2(src, dst)
    np.testing.assert_allclose(r, r_true, atol=1e-12)
    np.testing.assert_allclose(t, t_true, atol=1e-12)
    np.testing.assert_allclose(M.apply_se2(r, t, src), dst, atol=1e-12)


def test_umeyama_large_angle():
    src = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    r_true = _rot(3.0)
    dst = src @ r_true.T + np.array([-4.0, 7.0])
    r, t = M.umeyama_se2(src, dst)
    np.testing.assert_allclose(r, r_true, atol=1e-12)
    np.testing.assert_allclose(t, [-4.0, 7.0], atol=1e-12)


def test_umeyama_reflection_data_gives_proper_rotation():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(8, 2))
    dst = src * np.array([-1.0, 1.0]) + np.array([0.3, 0.2])  # mirror image
    r, t = M.umeyama_se2(src, dst)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(r.T @ r, np.eye(2), atol=1e-12)
    # it is the best rotation: the 2-D closed form atan2(sum cross, sum dot)
    xs, xd = src - src.mean(0), dst - dst.mean(0)
    th = math.atan2(np.sum(xs[:, 0] * xd[:, 1] - xs[:, 1] * xd[:, 0]), np.sum(xs * xd))
    np.testing.assert_allclose(r, _rot(th), atol=1e-12)


def test_umeyama_single_point_is_translation():
    r, t = M.umeyama_se2([[1.0, 2.0]], [[4.0, 6.0]])
    np.testing.assert_array_equal(r, np.eye(2))
    np.testing.assert_allclose(t, [3.0, 4.0])


# --------------------------------------------------------------------------- ATE


def test_ate_constant_offset():
    true = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0], [0.0, 5.0]])
    est = true + np.array([3.0, 4.0])
    raw = M.ate(est, true, align=False)
    assert raw["rmse"] == pytest.approx(5.0, abs=1e-12)
    assert raw["max"] == pytest.approx(5.0, abs=1e-12)
    assert raw["mean"] == pytest.approx(5.0, abs=1e-12)
    assert raw["n"] == 4
    ali = M.ate(est, true, align=True)
    assert ali["rmse"] == pytest.approx(0.0, abs=1e-12)
    assert ali["max"] == pytest.approx(0.0, abs=1e-12)


def test_ate_max_rmse_mean_by_hand():
    true = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    est = true + np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])  # errors 0, 1, 2
    r = M.ate(est, true, align=False)
    assert r["rmse"] == pytest.approx(math.sqrt(5.0 / 3.0), abs=1e-12)
    assert r["max"] == pytest.approx(2.0, abs=1e-12)
    assert r["mean"] == pytest.approx(1.0, abs=1e-12)


def test_ate_empty_is_none():
    r = M.ate(np.zeros((0, 2)), np.zeros((0, 2)), align=True)
    assert r == {"rmse": None, "max": None, "mean": None, "n": 0}


def test_ate_report_masks_and_heading():
    true = np.array(
        [
            [0.0, 0.0, math.pi - 0.1],
            [1.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [3.0, 0.0, 0.0],
        ]
    )
    est = true.copy()
    est[0, 2] = -math.pi + 0.1  # heading error +0.2 across the wrap
    est[1, :2] += [0.0, 3.0]  # position error 3, no heading truth here
    est[1, 2] += 1.0  # ignored: no heading truth
    est[2, :2] += [4.0, 0.0]  # error 4
    est[3, :2] += [100.0, 100.0]  # no truth at all: ignored
    truth = _truth(true, [1, 1, 1, 0], [1, 0, 1, 0])
    rep = M.ate_report(est, truth)
    _assert_json_plain(rep)
    assert rep["ate_n"] == 3
    assert rep["ate_rmse_m"] == pytest.approx(math.sqrt((9 + 16) / 3), abs=1e-12)
    assert rep["ate_max_m"] == pytest.approx(4.0, abs=1e-12)
    # steps 0 and 2 have heading errors 0.2 and 0 -> rmse 0.2/sqrt(2) rad
    assert rep["ate_heading_rmse_deg"] == pytest.approx(math.degrees(0.2 / math.sqrt(2)), abs=1e-9)
    assert rep["ate_aligned_rmse_m"] < rep["ate_rmse_m"]


def test_ate_report_rigid_motion_aligns_to_zero_and_no_heading():
    rng = np.random.default_rng(2)
    true = np.zeros((20, 3))
    true[:, :2] = np.cumsum(rng.normal(size=(20, 2)), axis=0)
    est = true.copy()
    est[:, :2] = true[:, :2] @ _rot(0.5).T + np.array([2.0, -1.0])
    rep = M.ate_report(est, _truth(true, heading_mask=np.zeros(20, bool)))
    assert rep["ate_rmse_m"] > 1.0
    assert rep["ate_aligned_rmse_m"] == pytest.approx(0.0, abs=1e-9)
    assert rep["ate_aligned_max_m"] == pytest.approx(0.0, abs=1e-9)
    assert rep["ate_heading_rmse_deg"] is None
    assert rep["ate_n"] == 20


# --------------------------------------------------------------------------- RPE


def _rpe_case():
    # forward 1 m, turn left 90 deg, forward 1 m (truth); estimate overshoots the
    # second leg by 1 m and ends with a heading 0.2 rad too large.
    true = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, math.pi / 2], [1.0, 1.0, math.pi / 2]])
    est = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, math.pi / 2], [1.0, 2.0, math.pi / 2 + 0.2]])
    return est, true


def test_rpe_hand_example():
    est, true = _rpe_case()
    mask = np.ones(3, bool)
    r1 = M.rpe(est, true, mask, delta=1)
    # pair (0,1): no error; pair (1,2): body-frame motion (2,0) vs (1,0) -> 1 m, 0.2 rad
    assert r1["n"] == 2
    assert r1["trans_rmse"] == pytest.approx(math.sqrt(0.5), abs=1e-12)
    assert r1["rot_rmse_deg"] == pytest.approx(math.degrees(math.sqrt(0.04 / 2)), abs=1e-9)
    r2 = M.rpe(est, true, mask, delta=2)
    # pair (0,2): (1,2) vs (1,1) -> 1 m, 0.2 rad
    assert r2["n"] == 1
    assert r2["trans_rmse"] == pytest.approx(1.0, abs=1e-12)
    assert r2["rot_rmse_deg"] == pytest.approx(math.degrees(0.2), abs=1e-9)
    assert M.rpe(est, true, mask, delta=3) == {"trans_rmse": None, "rot_rmse_deg": None, "n": 0}


def test_rpe_body_frame_not_world_frame():
    # truth moves +x with heading 0; estimate moves +y with heading pi/2: the same
    # body-frame motion, so RPE is 0 although the world-frame displacements differ.
    true = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    est = np.array([[5.0, 5.0, math.pi / 2], [5.0, 6.0, math.pi / 2]])
    r = M.rpe(est, true, np.ones(2, bool), delta=1)
    assert r["trans_rmse"] == pytest.approx(0.0, abs=1e-12)
    assert r["rot_rmse_deg"] == pytest.approx(0.0, abs=1e-12)
    # a heading error at the start point rotates the motion: 0.1 rad -> chord error
    est2 = np.array([[0.0, 0.0, 0.1], [1.0, 0.0, 0.1]])
    r2 = M.rpe(est2, true, np.ones(2, bool), delta=1)
    assert r2["trans_rmse"] == pytest.approx(2 * math.sin(0.05), abs=1e-12)
    assert r2["rot_rmse_deg"] == pytest.approx(0.0, abs=1e-12)


def test_rpe_gap_counts_masked_steps():
    est, true = _rpe_case()
    r = M.rpe(est, true, np.array([True, False, True]), delta=1)
    assert r["n"] == 1
    assert r["trans_rmse"] == pytest.approx(1.0, abs=1e-12)


def test_rpe_translation_only_without_heading():
    est, true = _rpe_case()
    true_nohead = true.copy()
    true_nohead[:, 2] = 0.0  # unknown heading
    r = M.rpe(est, true_nohead, np.ones(3, bool), delta=1, has_heading=False)
    # distances: (1 vs 1), (2 vs 1) -> errors 0, 1
    assert r["trans_rmse"] == pytest.approx(math.sqrt(0.5), abs=1e-12)
    assert r["rot_rmse_deg"] is None
    # with has_heading=True the (wrong) zero headings would change the answer
    r_full = M.rpe(est, true_nohead, np.ones(3, bool), delta=1, has_heading=True)
    assert r_full["trans_rmse"] != pytest.approx(r["trans_rmse"], abs=1e-6)


# --------------------------------------------------------------------------- matching


def test_match_optimal_beats_greedy():
    true = np.array([[0.0, 0.0], [0.9, 0.0]])
    est = np.array([[0.5, 0.0], [1.4, 0.0]])
    # greedy nearest-first would take est0-true1 (0.4), leaving est1-true0 (1.4 > radius)
    m = M.match_landmarks(est, true, radius=1.0)
    _assert_json_plain(m)
    assert m["pairs"] == [(0, 0), (1, 1)]
    np.testing.assert_allclose(m["errors"], [0.5, 0.5], atol=1e-12)
    assert m["matched"] == 2 and m["missed"] == 0 and m["spurious"] == 0
    assert m["rmse"] == pytest.approx(0.5, abs=1e-12)


def test_match_far_pair_does_not_block_valid_pairs():
    # Pure minimum total distance would pick {e0-t0 (0.1), e1-t1 (1.215)}, i.e. only
    # one match within the radius; the gated assignment finds two.
    true = np.array([[0.0, 0.0], [1.0, 0.3]])
    est = np.array([[0.1, 0.0], [0.0, 0.99]])
    m = M.match_landmarks(est, true, radius=1.0)
    assert m["pairs"] == [(0, 1), (1, 0)]
    np.testing.assert_allclose(m["errors"], [math.sqrt(0.81 + 0.09), 0.99], atol=1e-12)
    assert m["matched"] == 2


def test_match_spurious_and_missed():
    true = np.array([[0.0, 0.0], [10.0, 0.0]])
    est = np.array([[5.0, 5.0], [0.3, 0.4]])
    m = M.match_landmarks(est, true, radius=1.0)
    assert m["pairs"] == [(1, 0)]
    assert m["errors"] == [pytest.approx(0.5, abs=1e-12)]
    assert m["matched"] == 1 and m["missed"] == 1 and m["spurious"] == 1
    assert m["missed_indices"] == [1] and m["spurious_indices"] == [0]
    assert m["max"] == pytest.approx(0.5, abs=1e-12)


def test_match_radius_cutoff():
    true = np.array([[0.0, 0.0]])
    est = np.array([[0.0, 0.8]])
    assert M.match_landmarks(est, true, radius=1.0)["matched"] == 1
    m = M.match_landmarks(est, true, radius=0.5)
    assert m["matched"] == 0 and m["missed"] == 1 and m["spurious"] == 1
    assert m["rmse"] is None and m["mean"] is None and m["max"] is None
    assert M.match_landmarks([[0.0, 0.5]], true, radius=0.5)["matched"] == 1  # inclusive


def test_match_empty_inputs():
    m = M.match_landmarks(np.zeros((0, 2)), np.array([[1.0, 2.0]]))
    assert m["matched"] == 0 and m["missed"] == 1 and m["spurious"] == 0 and m["pairs"] == []
    m = M.match_landmarks(np.array([[1.0, 2.0]]), np.zeros((0, 2)))
    assert m["matched"] == 0 and m["missed"] == 0 and m["spurious"] == 1


# --------------------------------------------------------------------------- landmark report


def test_landmark_report_by_hand():
    true = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]])
    est = np.array([[0.3, 0.0], [4.0, 0.4], [0.0, 3.0], [20.0, 20.0], [np.nan, np.nan]])
    rep = M.landmark_report(est, true, radius=1.0)
    _assert_json_plain(rep)
    assert rep["landmark_rmse_m"] == pytest.approx(math.sqrt(0.25 / 3), abs=1e-12)
    assert rep["landmark_mean_m"] == pytest.approx(0.7 / 3, abs=1e-12)
    assert rep["landmark_max_m"] == pytest.approx(0.4, abs=1e-12)
    assert rep["landmarks_true"] == 3
    assert rep["landmarks_estimated"] == 4  # the NaN slot is not an estimate
    assert rep["landmarks_matched"] == 3
    assert rep["landmarks_missed"] == 0
    assert rep["landmarks_spurious"] == 1
    assert rep["landmark_aligned_rmse_m"] <= rep["landmark_rmse_m"]


def test_landmark_aligned_rmse_by_hand():
    # est is the true pair rotated a little and stretched: after the best rigid
    # alignment each point is off by (sqrt(1.01) - 1) along the line.
    # A third pair, exact and at the centroid of the first two, leaves the best alignment unchanged.
    true = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 0.0]])
    est = np.array([[0.0, 0.1], [2.0, -0.1], [1.0, 0.0]])
    rep = M.landmark_report(est, true, radius=1.0)
    assert rep["landmark_rmse_m"] == pytest.approx(math.sqrt(0.02 / 3), abs=1e-12)
    assert rep["landmark_aligned_rmse_m"] == pytest.approx((math.sqrt(1.01) - 1.0) * math.sqrt(2 / 3), abs=1e-12)


def test_landmark_aligned_rmse_undefined_for_a_degenerate_match():
    # Two matched pairs: an SE(2) alignment fits them almost exactly, so no aligned metric;
    # three pairs but fewer than half of the smaller map matched: none either.
    rep = M.landmark_report(np.array([[0.0, 0.1], [2.0, -0.1]]), np.array([[0.0, 0.0], [2.0, 0.0]]))
    assert rep["landmarks_matched"] == 2 and rep["landmark_rmse_m"] == pytest.approx(0.1)
    assert rep["landmark_aligned_rmse_m"] is None
    true = np.array([[10.0 * i, 0.0] for i in range(8)])
    est = np.vstack([true[:3] + 0.1, true[3:] + 50.0])  # 3 of 8 matched, 5 spurious
    rep = M.landmark_report(est, true)
    assert rep["landmarks_matched"] == 3 and rep["landmarks_spurious"] == 5
    assert rep["landmark_aligned_rmse_m"] is None
    rep = M.landmark_report(np.vstack([true[:4] + 0.1, true[4:] + 50.0]), true)  # 4 of 8
    assert rep["landmark_aligned_rmse_m"] == pytest.approx(0.0, abs=1e-12)
    assert not M.aligned_match_ok(2, 15, 15) and M.aligned_match_ok(8, 15, 15) and not M.aligned_match_ok(7, 15, 15)


def test_landmark_report_trajectory_alignment_and_none():
    true = np.array([[1.0, 0.0], [3.0, 0.0], [2.0, 2.0]])
    r, t = _rot(math.pi / 2), np.array([10.0, 0.0])
    est = true @ r.T + t  # whole estimate in another frame: nothing within 1 m
    traj_true = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    traj_est = traj_true @ r.T + t
    rep0 = M.landmark_report(est, true, radius=1.0)
    assert rep0["landmarks_matched"] == 0
    assert rep0["landmark_rmse_m"] is None and rep0["landmark_aligned_rmse_m"] is None
    rep = M.landmark_report(est, true, 1.0, align_pose_est=traj_est, align_pose_true=traj_true)
    assert rep["landmarks_matched"] == 3
    assert rep["landmark_rmse_m"] == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- NEES / chi2


def test_nees_identity_is_squared_norm():
    rng = np.random.default_rng(3)
    err = rng.normal(size=(6, 3))
    cov = np.broadcast_to(np.eye(3), (6, 3, 3))
    np.testing.assert_allclose(M.nees(err, cov), np.sum(err**2, axis=1), rtol=1e-12)


def test_nees_diagonal_and_nan():
    err = np.array([[1.0, 2.0], [np.nan, 0.0]])
    cov = np.array([np.diag([4.0, 1.0]), np.eye(2)])
    out = M.nees(err, cov)
    assert out[0] == pytest.approx(0.25 + 4.0, abs=1e-12)
    assert np.isnan(out[1])
    # correlated covariance: [[2,1],[1,2]]^-1 = [[2,-1],[-1,2]]/3 ; e=(1,1) -> 2/3
    assert M.nees([[1.0, 1.0]], [[[2.0, 1.0], [1.0, 2.0]]])[0] == pytest.approx(2 / 3, abs=1e-12)
    # indefinite (well conditioned, one negative eigenvalue): undefined, not a negative number
    assert np.isnan(M.nees([[1.0, 1.0]], [[[1.0, 0.0], [0.0, -0.5]]])[0])
    # numerically singular (rcond 1e-14) is undefined; rcond 1e-10 still counts
    out = M.nees([[1.0, 1.0], [1.0, 1.0]], [np.diag([1.0, 1e-14]), np.diag([1.0, 1e-10])])
    assert np.isnan(out[0]) and out[1] == pytest.approx(1.0 + 1e10, rel=1e-12)


def test_chi2_bounds_known_values():
    lo, hi = M.chi2_bounds(3, 20)
    assert type(lo) is float and type(hi) is float
    assert lo == pytest.approx(2.024, abs=5e-4)
    assert hi == pytest.approx(4.165, abs=5e-4)
    lo1, hi1 = M.chi2_bounds(1, 1)
    assert lo1 == pytest.approx(0.000982, abs=5e-6)
    assert hi1 == pytest.approx(5.024, abs=5e-4)


def test_pose_nees_heading_and_position_only():
    true = np.array([[0.0, 0.0, math.pi - 0.05], [1.0, 1.0, 0.0], [2.0, 2.0, 0.0]])
    est = true.copy()
    est[0] += [1.0, 0.0, 0.0]
    est[0, 2] = -math.pi + 0.05  # wrapped heading error 0.1
    est[1] += [0.0, 2.0, 5.0]  # heading error ignored: no heading truth
    cov = np.array([np.diag([1.0, 1.0, 0.01]), np.diag([4.0, 4.0, 1.0]), np.eye(3)])
    truth = _truth(true, [1, 1, 0], [1, 0, 0])
    out, dof = M.pose_nees(est, cov, truth, return_dof=True)
    assert out[0] == pytest.approx(1.0 + 0.01 / 0.01, abs=1e-9)
    assert out[1] == pytest.approx(1.0, abs=1e-12)
    assert np.isnan(out[2])
    assert dof.tolist() == [3, 2, 0]
    np.testing.assert_array_equal(np.isnan(M.pose_nees(est, cov, truth)), [False, False, True])


def test_consistency_report_inside_and_outside():
    lo, hi = M.chi2_bounds(3, 20)
    rep = M.consistency_report(np.full(10, 3.0), dof=3, n_runs=20)
    _assert_json_plain(rep)
    assert rep["mean"] == pytest.approx(3.0)
    assert rep["lo"] == pytest.approx(lo) and rep["hi"] == pytest.approx(hi)
    assert rep["inside"] is True and rep["fraction_inside"] == 1.0
    assert rep["avg_inside"] is True
    out = M.consistency_report(np.full(10, 5.0), dof=3, n_runs=20)
    assert out["inside"] is False and out["fraction_inside"] == 0.0
    low = M.consistency_report(np.full(10, 1.0), dof=3, n_runs=20)
    assert low["inside"] is False


def test_consistency_report_mixed_nan_and_runs():
    rep = M.consistency_report(np.array([3.0, 3.0, 5.0, np.nan]), dof=3, n_runs=20)
    assert rep["n_steps"] == 3
    assert rep["mean"] == pytest.approx(11.0 / 3.0, abs=1e-12)
    assert rep["inside"] is True
    assert rep["fraction_inside"] == pytest.approx(2.0 / 3.0, abs=1e-12)
    lo_avg, hi_avg = M.chi2_bounds(3, 60)
    assert rep["avg_lo"] == pytest.approx(lo_avg) and rep["avg_hi"] == pytest.approx(hi_avg)
    # (R, T) input: averaged over runs, n_runs taken from the shape
    runs = np.array([[2.0, 4.0], [4.0, 8.0]])
    r2 = M.consistency_report(runs, dof=2)
    assert r2["n_runs"] == 2
    assert r2["mean"] == pytest.approx((3.0 + 6.0) / 2, abs=1e-12)
    l2, h2 = M.chi2_bounds(2, 2)
    assert r2["fraction_inside"] == pytest.approx(np.mean([l2 <= v <= h2 for v in (3.0, 6.0)]))
    with pytest.raises(ValueError):
        M.consistency_report(runs, dof=2, n_runs=3)
    empty = M.consistency_report(np.full(3, np.nan), dof=2)
    assert empty["mean"] is None and empty["inside"] is False and empty["fraction_inside"] is None


# --------------------------------------------------------------------------- start rotation


def test_start_rotation_recovers_a_map_turned_about_the_start():
    """A map turned by -0.7 deg about the start (and an extra, unmatched landmark) needs +0.7 deg
    back, after which nothing is left; the same map turned about another point is not a pure
    rotation about the start, so something is left."""
    true = np.array([[10.0, 2.0], [-5.0, 8.0], [3.0, -12.0], [20.0, 15.0]])
    o = np.array([1.0, -2.0])
    est = (true - o) @ _rot(np.radians(-0.7)).T + o
    rep = M.start_rotation(np.vstack([est, [[100.0, 100.0]]]), true, o)
    _assert_json_plain(rep)
    assert rep["rotation_deg"] == pytest.approx(0.7, abs=1e-10)
    assert rep["rotated_rmse_m"] == pytest.approx(0.0, abs=1e-10)
    other = (true - [15.0, 0.0]) @ _rot(np.radians(-0.7)).T + [15.0, 0.0]
    assert M.start_rotation(other, true, o)["rotated_rmse_m"] > 0.05


def test_start_rotation_is_the_least_squares_angle():
    """With a shape error on top, the angle is the minimum of the RMSE over a fine grid of
    rotations about the start, and the RMSE left is that minimum."""
    rng = np.random.default_rng(0)
    true = rng.uniform(-20, 20, (15, 2))
    o = np.array([0.5, 0.5])
    est = (true - o) @ _rot(np.radians(1.3)).T + o + rng.normal(0, 0.05, true.shape)
    rep = M.start_rotation(est, true, o)

    def rmse(th):
        return np.sqrt(np.mean(np.sum(((est - o) @ _rot(th).T - (true - o)) ** 2, axis=1)))

    grid = np.radians(np.linspace(-3, 3, 60001))
    best = grid[np.argmin([rmse(g) for g in grid])]
    assert rep["rotation_deg"] == pytest.approx(np.degrees(best), abs=2e-4)
    assert rep["rotated_rmse_m"] == pytest.approx(rmse(np.radians(rep["rotation_deg"])), abs=1e-12)
    assert rep["rotated_rmse_m"] <= rmse(best) + 1e-12


def test_start_rotation_without_matches_and_with_a_bad_origin():
    true = np.array([[0.0, 0.0], [4.0, 0.0]])
    assert M.start_rotation(true + 50.0, true, [0.0, 0.0]) == {"rotation_deg": None, "rotated_rmse_m": None}
    for bad in ([0.0], [np.nan, 0.0]):
        with pytest.raises(ValueError, match="origin must be a finite"):
            M.start_rotation(true, true, bad)


def test_rotation_about_pairs_points_by_row_and_refuses_unpaired_ones():
    """Paired rows, not a matching: a track turned by -2 deg about its first point is +2 deg,
    even where the points lie closer to other rows than to their own."""
    t = np.linspace(0.0, 1.0, 50)
    true = np.c_[20.0 * t, 3.0 * np.sin(6.0 * t)]  # 0.4 m between rows
    a = np.radians(-2.0)
    est = (true - true[0]) @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]).T + true[0]
    rep = M.rotation_about(est, true, true[0])
    assert rep["rotation_deg"] == pytest.approx(2.0, abs=1e-10) and rep["rotated_rmse_m"] < 1e-12
    with pytest.raises(ValueError, match="paired"):
        M.rotation_about(est[:-1], true, true[0])
    with pytest.raises(ValueError, match="paired"):
        M.rotation_about(np.zeros((0, 2)), np.zeros((0, 2)), [0.0, 0.0])
    for bad in (0.0, [np.nan, 0.0]):
        with pytest.raises(ValueError, match="origin must be a finite"):
            M.rotation_about(est, true, bad)
    with pytest.raises(ValueError, match="finite"):
        M.rotation_about(np.vstack([est[:-1], [np.nan, 0.0]]), true, true[0])
    assert M.rotation_about(np.zeros((3, 2)), true[:3], [0.0, 0.0])["rotation_deg"] == 0.0


# --------------------------------------------------------------------------- against a reference


def _reference(T=4):
    pose = np.zeros((T, 3))
    pose[:, 0] = np.arange(T)
    mask = np.ones(T, bool)
    mask[0] = False  # a step the reference lacks is ignored
    return GroundTruth(
        pose=pose,
        pose_mask=mask,
        heading_mask=mask,
        landmarks=np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]),
        landmark_ids=np.array([7, 9, 11]),
    )


def test_reference_report_poses_by_hand():
    ref = _reference()
    est = ref.pose.copy()
    est[0] = [100.0, 0, 0]  # masked: not counted
    est[1, 1], est[2, 1], est[3, 2] = 3.0, 4.0, np.radians(3.0)
    r = M.reference_report(est, np.zeros((0, 2)), np.zeros(0, int), ref, by_id=True)
    assert r["reference_pose_rmse_m"] == pytest.approx(math.sqrt((9 + 16) / 3))
    assert r["reference_pose_max_m"] == pytest.approx(4.0) and r["reference_pose_n"] == 3
    assert r["reference_heading_rmse_deg"] == pytest.approx(math.sqrt(9 / 3))
    assert r["reference_map_rmse_m"] is None and r["reference_landmarks_missed"] == 3
    assert all(k.startswith("reference_") for k in r)  # never named as ground truth


def test_reference_report_map_by_id_and_by_matching():
    """By id, a landmark estimated under the wrong id is an error however close it lies to
    another; the matching pairs it with the nearest (within the radius) instead."""
    ref = _reference()
    est = np.array([[10.0, 0.0], [0.0, 3.0], [50.0, 0.0]])  # ids 7 (at 9's place), 9 (3 m from 7), 99
    ids = np.array([7, 9, 99])
    by_id = M.reference_report(ref.pose, est, ids, ref, by_id=True)
    assert by_id["reference_map_pairing"] == "landmark id"
    assert by_id["reference_landmarks_matched"] == 2 and by_id["reference_landmarks_missed"] == 1
    assert by_id["reference_landmarks_spurious"] == 1 and by_id["reference_landmarks_estimated"] == 3
    assert by_id["reference_map_rmse_m"] == pytest.approx(math.sqrt((100 + 109) / 2))
    assert by_id["reference_landmarks_within_m"] == 0  # neither within 5 m of its own id
    m = M.reference_report(ref.pose, est, ids, ref, by_id=False)
    assert m["reference_map_pairing"] == "one-to-one matching within 5 m"
    assert m["reference_landmarks_matched"] == m["reference_landmarks_within_m"] == 2
    assert m["reference_map_rmse_m"] == pytest.approx(math.sqrt(9 / 2)) and m["reference_map_max_m"] == 3.0
    assert m["reference_landmarks_spurious"] == 1 and m["reference_landmarks_missed"] == 1
    json.dumps(by_id), json.dumps(m)  # JSON-friendly
