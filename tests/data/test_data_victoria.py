"""Victoria Park loaders: g2o graphs (full / noassoc) and the raw aa3 log."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io

from dslam.data.stream import DataError, validate_steps
from dslam.data.victoria_park import VEHICLE, filter_gps_jumps, load_aa3, load_g2o, parse_g2o, rb_from_xy
from dslam.data.carpark import dead_reckon_track

EDGE_INFO = "100 0 0 500 0 500"
OBS_INFO = "4 1 2"


def full_lines(pose0_obs=False, loop=False):
    """Poses 0 1 2 4 5 (3 is a landmark, 6 another), interleaved like the real file."""
    L = [
        "VERTEX_SE2 0 0 0 0",
        "VERTEX_SE2 1 1 0 0",
        "VERTEX_SE2 2 2 0 0.1",
        "VERTEX_XY 3 10 5",
        "VERTEX_SE2 4 3 0.1 0.2",
        "VERTEX_SE2 5 4 0.3 0.3",
        "VERTEX_XY 6 -2 8",
        f"EDGE_SE2 0 1 1 0 0 {EDGE_INFO}",
        f"EDGE_SE2 1 2 1 0 0.1 {EDGE_INFO}",
        f"EDGE_SE2_XY 2 3 3 4 {OBS_INFO}",
        f"EDGE_SE2_XY 2 6 -1 1 {OBS_INFO}",
        f"EDGE_SE2 2 4 1 0.1 0.1 {EDGE_INFO}",
        f"EDGE_SE2_XY 4 3 0 2 {OBS_INFO}",
        f"EDGE_SE2 4 5 1 0.2 0.1 {EDGE_INFO}",
    ]
    if pose0_obs:
        L.append(f"EDGE_SE2_XY 0 3 5 0 {OBS_INFO}")
    if loop:
        L.append(f"EDGE_SE2 5 0 -4 0 0 {EDGE_INFO}")
    return L


def noassoc_lines():
    """The same observations as ``full_lines``, the two of pose 2 in the other order."""
    return [
        "VERTEX_SE2 0 0 0 0",
        "FIX 0",
        "VERTEX_SE2 1 1 0 0",
        "VERTEX_SE2 2 2 0 0.1",
        f"DATA_FEATURE_POINTXY 0 2 -1 1 {OBS_INFO}",
        f"DATA_FEATURE_POINTXY 0 2 3 4 {OBS_INFO}",
        "VERTEX_SE2 4 3 0.1 0.2",
        f"DATA_FEATURE_POINTXY 0 2 0 2 {OBS_INFO}",
        "VERTEX_SE2 5 4 0.3 0.3",
        f"EDGE_SE2 0 1 1 0 0 {EDGE_INFO}",
        f"EDGE_SE2 1 2 1 0 0.1 {EDGE_INFO}",
        f"EDGE_SE2 2 4 1 0.1 0.1 {EDGE_INFO}",
        f"EDGE_SE2 4 5 1 0.2 0.1 {EDGE_INFO}",
    ]


def write(root, name, lines):
    d = root / "victoria_park"
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_text("\n".join(lines) + "\n")


def test_rb_from_xy():
    xy = np.array([[3.0, 4.0]])
    cov = np.array([[[0.3, 0.05], [0.05, 0.2]]])
    z, zc = rb_from_xy(xy, cov)
    np.testing.assert_allclose(z, [[5.0, np.arctan2(4, 3)]])
    eps = 1e-6
    J = np.zeros((2, 2))
    for j in range(2):
        d = np.zeros((1, 2))
        d[0, j] = eps
        J[:, j] = (rb_from_xy(xy + d, cov)[0][0] - rb_from_xy(xy - d, cov)[0][0]) / (2 * eps)
    np.testing.assert_allclose(zc[0], J @ cov[0] @ J.T, rtol=1e-6)


def test_synthetic_full(tmp_data_root):
    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    seq = load_g2o("full")
    st = seq.steps
    validate_steps(st)
    assert seq.control == "se2" and seq.truth is None and seq.meta["bearing_offset_deg"] == 0
    np.testing.assert_array_equal(st.t, [1, 2, 3, 4])
    np.testing.assert_array_equal(st.dt, [1, 1, 1, 1])
    np.testing.assert_allclose(st.u[2], [1, 0.1, 0.1])
    np.testing.assert_allclose(st.u_cov[0], np.diag([0.01, 0.002, 0.002]))
    # pose 2 (file index 2) -> step 1, two observations in file order; pose 4 (index 3) -> step 2
    assert st.max_obs == 2
    np.testing.assert_array_equal(st.z_mask, [[0, 0], [1, 1], [1, 0], [0, 0]])
    np.testing.assert_array_equal(st.z_id[1], [3, 6])
    assert st.z_id.dtype == np.int32 and st.z_id[2, 0] == 3
    np.testing.assert_allclose(st.z[1, 0], [5.0, np.arctan2(4, 3)])
    np.testing.assert_allclose(st.z[2, 0], [2.0, np.pi / 2])
    info = np.array([[4.0, 1.0], [1.0, 2.0]])
    _, zc = rb_from_xy(np.array([[3.0, 4.0]]), np.linalg.inv(info)[None])
    np.testing.assert_allclose(st.z_cov[1, 0], zc[0])
    # the g2o vertices are dead reckoning: kept in meta under their name, never a reference
    np.testing.assert_allclose(seq.meta["g2o_vertex_landmarks"], [[10, 5], [-2, 8]])
    np.testing.assert_array_equal(seq.meta["g2o_landmark_ids"], [3, 6])
    np.testing.assert_array_equal(seq.meta["pose_ids"], [0, 1, 2, 4, 5])
    assert seq.meta["g2o_vertex_poses"].shape == (5, 3)
    assert seq.reference is None and seq.reference_landmarks is None
    assert "reference_landmark_ids" not in seq.meta
    assert seq.meta["reference_status"].startswith(
        "no reference: batch_reference_poses.csv and batch_reference_landmarks.csv not found"
    )
    np.testing.assert_allclose(seq.pose0, [0, 0, 0])
    assert seq.report["observations"] == 3 and seq.report["pose0_observations"] == 0


def test_synthetic_pose0_obs_and_loop_closure(tmp_data_root):
    write(tmp_data_root, "victoriaPark-full.g2o", full_lines(pose0_obs=True, loop=True))
    seq = load_g2o("full")
    st = seq.steps
    assert st.num_steps == 5 and st.dt[0] == 0 and st.t[0] == 0 and (st.u[0] == 0).all()
    assert st.z_mask[0, 0] and st.z_id[0, 0] == 3
    np.testing.assert_array_equal(st.t, [0, 1, 2, 3, 4])
    assert seq.report["pose0_observations"] == 1 and seq.report["edges_not_odometry_dropped"] == 1


def test_synthetic_max_time(tmp_data_root):
    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    seq = load_g2o("full", max_time_s=2)
    assert seq.steps.num_steps == 2 and seq.report["poses_after_max_time"] == 2
    assert seq.report["observations_after_max_time"] == 1 and seq.steps.z_mask.sum() == 2
    with pytest.raises(DataError, match="max_time_s"):
        load_g2o("full", max_time_s=0.5)


def test_synthetic_odom_scale_scales_the_increments_and_their_covariances(tmp_data_root):
    """data.odom_scale (s_t, s_r) on a g2o graph: dx, dy x s_t, dtheta x s_r, u_cov D C D; the
    observations untouched; reachable through the registry for full and noassoc, refused elsewhere."""
    from dslam.config.schema import DataConfig
    from dslam.data.registry import load_sequence

    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    write(tmp_data_root, "victoriaPark-noassoc.g2o", noassoc_lines())
    a = load_g2o("full")
    b = load_g2o("full", odom_scale=(0.9, 1.2))
    d = np.array([0.9, 0.9, 1.2])
    np.testing.assert_allclose(b.steps.u, a.steps.u * d)
    np.testing.assert_allclose(b.steps.u_cov, a.steps.u_cov * np.outer(d, d)[None])
    np.testing.assert_array_equal(b.steps.z, a.steps.z)
    assert b.report["odometry_modified"] == {"scale": [0.9, 1.2]} and "odometry_modified" not in a.report
    for spec in ("victoria_park/full", "victoria_park/noassoc"):
        c = load_sequence(spec, DataConfig(spec=spec, odom_scale=(0.9, 1.2)))
        plain = load_sequence(spec, DataConfig(spec=spec))
        np.testing.assert_allclose(c.steps.u, plain.steps.u * d)
    for spec in ("sim", "victoria_park/aa3", "carpark"):  # no odometry increments it could scale
        with pytest.raises(DataError, match="odom_scale"):
            load_sequence(spec, DataConfig(spec=spec, odom_scale=(0.9, 1.2)))


def test_synthetic_noassoc_reference(tmp_data_root):
    write(tmp_data_root, "victoriaPark-noassoc.g2o", noassoc_lines())
    alone = load_g2o("noassoc")
    assert (alone.steps.z_id == -1).all() and alone.reference_landmarks is None
    assert alone.report["reference_from_full"] == 0 and alone.meta["fixed_vertices"] == [0]
    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    seq = load_g2o("noassoc")
    full = load_g2o("full")
    assert (seq.steps.z_id == -1).all() and seq.report["reference_from_full"] == 1
    np.testing.assert_array_equal(seq.meta["reference_z_id"][1], [6, 3])  # noassoc's order within pose 2
    np.testing.assert_allclose(seq.steps.z[1, 0], full.steps.z[1, 1])
    np.testing.assert_array_equal(seq.meta["g2o_landmark_ids"], full.meta["g2o_landmark_ids"])
    assert seq.reference_landmarks is None  # no batch reference written
    assert seq.meta["feature_fields"] == [("0", "2")]
    write_reference(tmp_data_root)
    seq, full = load_g2o("noassoc"), load_g2o("full")
    np.testing.assert_allclose(seq.reference.pose, full.reference.pose)
    np.testing.assert_allclose(seq.reference_landmarks, full.reference_landmarks)
    np.testing.assert_array_equal(seq.reference.landmark_ids, [3, 6])


#: a batch reference of ``full_lines()``'s graph (poses 0 1 2 4 5, landmarks 3 6), unlike its vertices
REF_POSES = [
    "vertex_id,x_m,y_m,theta_rad",
    "0,0,0,0",
    "1,1.1,0,0.01",
    "2,2.2,0.1,0.12",
    "4,3.3,0.2,0.25",
    "5,4.4,0.4,0.33",
]
REF_LMS = ["vertex_id,x_m,y_m", "3,10.5,5.5", "6,-2.5,8.5"]


def write_reference(root, poses=None, lms=None):
    write(root, "batch_reference_poses.csv", REF_POSES if poses is None else poses)
    write(root, "batch_reference_landmarks.csv", REF_LMS if lms is None else lms)


@pytest.mark.parametrize("pose0_obs", [False, True])
def test_synthetic_batch_reference(tmp_data_root, pose0_obs):
    """The CSVs become seq.reference: the pose at the end of each step (step k ends at pose
    k + 1, or k with the extra dt = 0 step of pose 0's observations), landmarks by vertex id."""
    write(tmp_data_root, "victoriaPark-full.g2o", full_lines(pose0_obs=pose0_obs))
    write_reference(tmp_data_root)
    seq = load_g2o("full")
    ref = seq.reference
    poses = np.array([[float(v) for v in r.split(",")[1:]] for r in REF_POSES[1:]])
    want = np.concatenate([poses[:1], poses[1:]]) if pose0_obs else poses[1:]
    np.testing.assert_allclose(ref.pose, want)
    assert ref.pose.shape == (seq.steps.num_steps, 3) and ref.pose_mask.all() and ref.heading_mask.all()
    np.testing.assert_allclose(ref.landmarks, [[10.5, 5.5], [-2.5, 8.5]])
    np.testing.assert_array_equal(ref.landmark_ids, [3, 6])
    np.testing.assert_allclose(seq.reference_landmarks, ref.landmarks)
    np.testing.assert_array_equal(seq.meta["reference_landmark_ids"], [3, 6])
    assert seq.meta["reference_status"].startswith("batch reference") and seq.truth is None
    assert seq.report["reference_poses_missing"] == 0
    cut = load_g2o("full", max_time_s=2)  # poses 0..2 kept: the reference is cut with them
    assert cut.reference.pose.shape == (cut.steps.num_steps, 3)
    assert load_g2o("full", with_reference=False).reference is None


def test_synthetic_batch_reference_missing_pose_is_masked(tmp_data_root):
    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    write_reference(tmp_data_root, poses=REF_POSES[:3] + REF_POSES[4:])  # no pose 2
    seq = load_g2o("full")
    np.testing.assert_array_equal(seq.reference.pose_mask, [True, False, True, True])  # step 1 ends at pose 2
    assert seq.report["reference_poses_missing"] == 1


def test_synthetic_batch_reference_one_file_absent(tmp_data_root):
    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    write(tmp_data_root, "batch_reference_poses.csv", REF_POSES)
    seq = load_g2o("full")
    assert seq.reference is None and seq.reference_landmarks is None
    assert "batch_reference_landmarks.csv not found" in seq.meta["reference_status"]
    assert "batch_reference_poses.csv" not in seq.meta["reference_status"].split("not found")[0]


REF_BAD = {  # case: (poses, landmarks, file named, message)
    "header": (
        ["id,x,y,theta"] + REF_POSES[1:],
        None,
        "batch_reference_poses.csv",
        "line 1: expected the header 'vertex_id,x_m,y_m,theta_rad'",
    ),
    "empty": ([], None, "batch_reference_poses.csv", "line 1: expected the header"),
    "short row": (
        REF_POSES[:3] + ["2,2.2,0.1"] + REF_POSES[4:],
        None,
        "batch_reference_poses.csv",
        "line 4: 3 fields, expected 4",
    ),
    "text": (None, REF_LMS[:2] + ["6,abc,8.5"], "batch_reference_landmarks.csv", "line 3: a non-numeric field"),
    "float id": (None, REF_LMS[:2] + ["6.5,1,8.5"], "batch_reference_landmarks.csv", "line 3: a non-numeric field"),
    "nan": (REF_POSES[:2] + ["1,nan,0,0"] + REF_POSES[3:], None, "batch_reference_poses.csv", "line 3: NaN or inf"),
    "repeat": (
        None,
        REF_LMS + ["3,1,1"],
        "batch_reference_landmarks.csv",
        "line 4: vertex id 3 already given on line 2",
    ),
    "pose and landmark": (REF_POSES + ["6,1,1,0"], None, "batch_reference_landmarks.csv", "vertex id 6"),
}


@pytest.mark.parametrize("case", sorted(REF_BAD))
def test_synthetic_batch_reference_malformed(tmp_data_root, case):
    poses, lms, fname, msg = REF_BAD[case]
    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    write_reference(tmp_data_root, poses, lms)
    with pytest.raises(DataError) as exc:
        load_g2o("full")
    assert f"'{fname}'" in str(exc.value) and msg in str(exc.value), str(exc.value)


def _set(i, line):
    def edit(L):
        L[i] = line

    return edit


def _drop(i):
    def edit(L):
        del L[i]

    return edit


G2O_BAD_LINES = {  # case: (edit of full_lines(), expected message)
    "short edge": (_set(8, "EDGE_SE2 1 2 1 0 0.1 100 0 0"), "line 9: EDGE_SE2 has 8 fields, expected 11"),
    "NaN": (_set(9, f"EDGE_SE2_XY 2 3 nan 4 {OBS_INFO}"), "line 10: EDGE_SE2_XY has NaN"),
    "text": (_set(9, "EDGE_SE2_XY 2 3 x 4 1 0 1"), "line 10: EDGE_SE2_XY has a non-numeric"),
    "odometry gap": (_drop(11), "no odometry edge from pose 2 to pose 4 .*lines 3 and 5"),
    "information not PD": (
        _set(7, "EDGE_SE2 0 1 1 0 0 100 0 0 -500 0 500"),
        "line 8: EDGE_SE2 information matrix is not positive definite",
    ),
    "unknown pose": (lambda L: L.append(f"EDGE_SE2_XY 9 3 1 1 {OBS_INFO}"), "line 15: observation of pose 9"),
    "unknown landmark": (
        lambda L: L.append(f"EDGE_SE2_XY 2 77 1 1 {OBS_INFO}"),
        "line 15: observation of landmark 77, which is not a declared VERTEX_XY",
    ),
}


@pytest.mark.parametrize("case", list(G2O_BAD_LINES))
def test_g2o_bad_line(tmp_data_root, case):
    edit, message = G2O_BAD_LINES[case]
    L = full_lines()
    edit(L)
    write(tmp_data_root, "victoriaPark-full.g2o", L)
    with pytest.raises(DataError, match=message):
        load_g2o("full")


def test_g2o_bad_files(tmp_data_root):
    with pytest.raises(DataError, match="victoriaPark-full.g2o.*DSLAM_DATA"):
        load_g2o("full")
    with pytest.raises(DataError, match="variant"):
        load_g2o("bogus")
    write(tmp_data_root, "victoriaPark-full.g2o", ["VERTEX_SE2 0 0 0 0", "VERTEX_XY 1 2 2"])
    with pytest.raises(DataError, match="empty sequence"):
        load_g2o("full")
    write(tmp_data_root, "victoriaPark-full.g2o", ["VERTEX_SE2 0 0 0 0", "VERTEX_SE2 0 1 0 0"])
    with pytest.raises(DataError, match="line 2: VERTEX_SE2 id 0 declared twice"):
        load_g2o("full")
    write(tmp_data_root, "victoriaPark-noassoc.g2o", [f"DATA_FEATURE_POINTXY 0 2 1 1 {OBS_INFO}"])
    with pytest.raises(DataError, match="line 1: DATA_FEATURE_POINTXY before any VERTEX_SE2"):
        load_g2o("noassoc")


def test_parse_g2o_skips_comments_and_refuses_an_unknown_tag(tmp_path):
    # an unknown tag was skipped without a word (a typo'd EDGE_SE2_XYZ lost its observations);
    # it is refused with its line, like an observation of an undeclared pose
    p = tmp_path / "x.g2o"
    p.write_text("# comment\n\nVERTEX_SE2 0 0 0 0\n")
    g = parse_g2o(p)
    assert g["skipped"] == {} and g["poses"].shape == (1, 3)
    p.write_text("# comment\n\nVERTEX_SE2 0 0 0 0\nPARAMS_SE2OFFSET 0 0 0 0\n")
    with pytest.raises(DataError, match="line 4: unknown tag 'PARAMS_SE2OFFSET'"):
        parse_g2o(p)


# --------------------------------------------------------------------------- aa3


def test_filter_gps_jumps():
    t = np.arange(20) * 0.2
    x = np.arange(20) * 0.4
    y = np.zeros(20)
    trav = x.copy()
    y[5] = 30.0  # a one-fix spike
    t2, x2, trav2 = t.copy(), x.copy(), trav.copy()
    x2[12:] += 20.0  # a gap the car drives through: travelled agrees
    trav2[12:] += 20.0
    keep, s = filter_gps_jumps(t, x, y, trav)
    np.testing.assert_array_equal(np.nonzero(~keep)[0], [5])
    assert s["jumps_dropped"] == 1 and s["consecutive_over_jump"] == 2
    keep, s = filter_gps_jumps(t2, x2, np.zeros(20), trav2)
    assert keep.all() and s["consecutive_over_jump"] == 1
    # a persistent offset (the receiver switches solution): re-anchors after min_run fixes
    y3 = np.where(np.arange(20) >= 10, 12.0, 0.0)
    keep, s = filter_gps_jumps(t, x, y3, trav, min_run=5)
    assert keep.all() and s["reanchors"] == 1


def write_aa3(root, mutate=None, skip=(), phi0=0.7):
    d = root / "victoria_park"
    d.mkdir(parents=True, exist_ok=True)
    t = 20000 + 25 * np.arange(4000)  # ms, 100 s
    speed = np.where(t < 22000, 0.0, 3.0)
    steer = np.where((t > 40000) & (t < 50000), 0.1, 0.0)
    tg = 19500 + 200 * np.arange(490)
    tr = dead_reckon_track(t / 1000.0, speed, steer, t[0] / 1000.0, np.maximum(tg, t[0]) / 1000.0, VEHICLE)
    c, s = np.cos(phi0), np.sin(phi0)
    x = 5.0 + c * tr[:, 0] - s * tr[:, 1]
    y = -3.0 + s * tr[:, 0] + c * tr[:, 1]
    x[100] += 40.0  # a GPS jump
    dr = dict(speed=speed[:, None], steering=steer[:, None], time=t[:, None].astype(np.int32))
    gps = dict(Lo_m=x[:, None], La_m=y[:, None], timeGps=tg[:, None].astype(np.int32))
    if mutate:
        mutate(dr, gps)
    for k in skip:
        dr.pop(k, None)
        gps.pop(k, None)
    scipy.io.savemat(str(d / "aa3_dr.mat"), dr)
    scipy.io.savemat(str(d / "aa3_gpsx.mat"), gps)
    return dr, gps


def test_synthetic_aa3(tmp_data_root):
    write_aa3(tmp_data_root)
    seq = load_aa3()
    st, tr = seq.steps, seq.truth
    validate_steps(st)
    assert seq.control == "ackermann" and seq.meta["a"] == 0.95 and seq.meta["L"] == 2.83
    assert st.max_obs == 1 and not st.z_mask.any()
    assert seq.meta["t0"] == 20.0 and np.isclose(st.t[-1], 119.975)
    r = seq.report
    assert r["gps_jumps_dropped"] == 1 and r["gps_at_or_before_t0"] == 3 and r["odometry_samples"] == 4000
    assert tr.pose_mask.sum() == 490 - 3 - 1 and not tr.heading_mask.any()
    assert not np.any(np.isclose(st.t[tr.pose_mask], (19500 + 200 * 100) / 1000.0))
    np.testing.assert_allclose(seq.pose0, [5.0, -3.0, 0.7], atol=1e-6)
    short = load_aa3(max_time_s=10.0)
    assert short.steps.t[-1] <= 19.5 + 10.0 + 1e-9 and short.report["odometry_after_max_time"] > 0
    assert short.steps.t[-1] > 19.5 + 10.0 - 0.025  # ... and not before it


def test_aa3_bad_data(tmp_data_root):
    with pytest.raises(DataError, match="aa3_dr.mat.*DSLAM_DATA"):
        load_aa3()
    write_aa3(tmp_data_root, skip=("steering",))
    with pytest.raises(DataError, match="aa3_dr.mat' has no variable 'steering'"):
        load_aa3()

    def nan(dr, gps):
        gps["La_m"][17, 0] = np.nan

    write_aa3(tmp_data_root, mutate=nan)
    with pytest.raises(DataError, match="aa3_gpsx.mat' field 'La_m' has NaN or inf at row 17"):
        load_aa3()

    def back(dr, gps):
        dr["time"][33, 0] = dr["time"][30, 0]

    write_aa3(tmp_data_root, mutate=back)
    with pytest.raises(DataError, match="aa3_dr.mat' field 'time' does not increase at row 33"):
        load_aa3()

    def short(dr, gps):
        dr["speed"] = dr["speed"][:-1]

    write_aa3(tmp_data_root, mutate=short)
    with pytest.raises(DataError, match="different lengths"):
        load_aa3()

    def empty(dr, gps):
        for k in dr:
            dr[k] = dr[k][:0]

    write_aa3(tmp_data_root, mutate=empty)
    with pytest.raises(DataError, match="no odometry"):
        load_aa3()


# --------------------------------------------------------------------------- real data


def test_real_full(victoria_root):
    seq = load_g2o("full")
    st = seq.steps
    validate_steps(st)
    r = seq.report
    assert r["poses"] == 6969 and st.num_steps == 6968 and r["observations"] == 3640 and st.z_mask.sum() == 3640
    assert r["landmark_vertices"] == 151 and r["pose0_observations"] == 0 and r["edges_not_odometry_dropped"] == 0
    # pose and landmark vertex ids interleave in one id space; z_id keeps the landmark vertex ids
    pid, lid = seq.meta["pose_ids"], seq.meta["reference_landmark_ids"]
    assert np.intersect1d(pid, lid).size == 0 and lid.min() > pid.min() and lid.max() < pid.max()
    assert set(np.unique(st.z_id[st.z_mask])) <= set(lid.tolist())
    assert (st.z_id[~st.z_mask] == -1).all()
    np.testing.assert_allclose(st.dt, 1.0)
    ranges = st.z[st.z_mask][:, 0]
    assert 1.0 < ranges.min() and ranges.max() < 50.0
    np.testing.assert_allclose(np.linalg.inv(st.u_cov[0]), np.diag([100, 500, 500]))
    assert seq.meta["g2o_vertex_poses"].shape == (6969, 3)


def test_real_batch_reference(victoria_root):
    """The batch reference CSVs: every pose and landmark vertex of the full file, and not the
    g2o vertices (dead reckoning, tens of metres away by the end)."""
    d = victoria_root / "victoria_park"
    if not (d / "batch_reference_poses.csv").is_file() or not (d / "batch_reference_landmarks.csv").is_file():
        pytest.skip(f"the batch reference CSVs are absent from {d}")
    seq = load_g2o("full")
    ref = seq.reference
    assert ref.pose.shape == (6968, 3) and ref.pose_mask.all() and seq.report["reference_poses_missing"] == 0
    assert sorted(ref.landmark_ids.tolist()) == sorted(seq.meta["g2o_landmark_ids"].tolist())
    assert set(np.unique(seq.steps.z_id[seq.steps.z_mask])) <= set(ref.landmark_ids.tolist())
    drift = np.linalg.norm(ref.pose[:, :2] - seq.meta["g2o_vertex_poses"][1:, :2], axis=1)
    assert drift[0] < 0.01 and drift.max() > 20.0
    na = load_g2o("noassoc")
    np.testing.assert_allclose(na.reference.pose, ref.pose)
    np.testing.assert_allclose(na.reference_landmarks, seq.reference_landmarks)


def test_real_noassoc(victoria_root):
    seq = load_g2o("noassoc", max_time_s=2000)
    full = load_g2o("full", max_time_s=2000)
    assert seq.steps.num_steps == 2000 and (seq.steps.z_id == -1).all()
    assert seq.report["reference_from_full"] == 1
    np.testing.assert_array_equal(seq.steps.z_mask, full.steps.z_mask)
    np.testing.assert_array_equal(np.sort(seq.meta["reference_z_id"], 1), np.sort(full.steps.z_id, 1))


def test_real_aa3(victoria_root):
    seq = load_aa3()
    r = seq.report
    assert r["odometry_samples"] == 61945 and r["gps_fixes"] == 4466
    assert r["gps_consecutive_over_jump_m"] == 76
    assert 1 <= r["gps_jumps_dropped"] <= 50
    validate_steps(seq.steps)
    part = load_aa3(max_time_s=20.0)
    assert 20.0 - 0.025 < part.steps.t[-1] - part.meta["t_first"] <= 20.0  # cut at 20 s, not before
    assert part.report["odometry_samples"] == 762
    with pytest.raises(DataError, match=r"no odometry within data.max_time_s=0.5 .* 0.973 s in"):
        load_aa3(max_time_s=0.5)  # the GPS starts first: a cut before the odometry


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_synthetic_summary_against_the_reference_or_says_there_is_none(tmp_data_root, tmp_path, monkeypatch):
    """summary.json scores the run against the batch reference under reference_* keys when
    the CSVs are there, and says there is no reference (no reference metrics) when not."""
    from dslam.config import load_config
    from dslam.experiments.run import run_config
    import json

    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    cfg = load_config("configs/victoria_park.yaml", ["output.plots=false", "filter.capacity=4"])
    s = run_config(cfg, out_dir=tmp_path / "none", log=lambda m: None)
    assert s["reference_status"].startswith("no reference") and "reference_pose_rmse_m" not in s
    write_reference(tmp_data_root)
    import dslam.pipeline.outputs as plots  # write_outputs draws with the plot_map it imported

    drawn = {}
    monkeypatch.setattr(plots, "plot_map", lambda path, *a, **kw: drawn.update(kw))
    s = run_config(
        load_config("configs/victoria_park.yaml", ["filter.capacity=4"]), out_dir=tmp_path / "ref", log=lambda m: None
    )
    # the figure draws the reference path and map, not the g2o vertices (dead reckoning)
    np.testing.assert_allclose(drawn["reference_lm"], [[10.5, 5.5], [-2.5, 8.5]])
    np.testing.assert_allclose(drawn["reference_pose"], load_g2o("full").reference.pose)
    assert drawn["true_pose"] is None and drawn["lm_true"] is None
    assert s["reference_map_pairing"] == "landmark id" and s["reference_landmarks_matched"] == 2
    assert s["reference_pose_n"] == 4 and s["reference_pose_rmse_m"] > 0.0 and s["ate_rmse_m"] is None
    assert json.loads((tmp_path / "ref" / "summary.json").read_text())["reference_map_rmse_m"] == pytest.approx(
        s["reference_map_rmse_m"]
    )
    tr = np.load(tmp_path / "ref" / "trajectory.npz")
    assert not [k for k in tr.files if "ref" in k or "true" in k]  # nothing of the reference is written
    cfg_nn = load_config("configs/victoria_park.yaml", ["output.plots=false", "filter.capacity=4", "assoc.mode=nn"])
    s = run_config(cfg_nn, out_dir=tmp_path / "nn", log=lambda m: None)
    assert s["reference_map_pairing"] == "one-to-one matching within 5 m"
