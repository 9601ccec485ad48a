"""UTIAS MRCLAM loader: grid checks, measurement filtering, bad data, real robots."""

from __future__ import annotations


import numpy as np
import pytest

from dslam.data.stream import DataError, validate_steps
from dslam.data.utias import check_grid, load_utias, parse_spec, time_tolerance

BARCODES = [(1, 5), (2, 14), (3, 41), (4, 32), (5, 23), (6, 72), (7, 27), (11, 18), (17, 61)]
LANDMARKS = [(6, 1.0, 2.0), (7, 3.0, -1.0), (11, 5.0, 5.0), (17, -4.0, 0.5)]
HEADER = "# UTIAS test file\n# produced by a test\n"


def write_dataset(root, ds="MRCLAM_Dataset7", robot=1, n=200, meas=None, odo_fmt="%.5g", gt=None, mutate=None):
    d = root / "utias" / ds
    d.mkdir(parents=True, exist_ok=True)
    files = {}
    files["Barcodes.dat"] = HEADER + "".join(f"  {s} \t {b} \n" for s, b in BARCODES)
    files["Landmark_Groundtruth.dat"] = HEADER + "".join(f"{s} {x} {y} 0.001 0.001\n" for s, x, y in LANDMARKS)
    t = 0.02 * np.arange(n)
    files[f"Robot{robot}_Odometry.dat"] = "".join(f"{odo_fmt % ti} 0.1 0.05\n" for ti in t)
    if gt is None:
        gt = [(ti, 0.1 * ti, -0.2 * ti, 0.3 + 0.05 * ti) for ti in t]
    files[f"Robot{robot}_Groundtruth.dat"] = "".join(f"{a:.5g} {b:.6f} {c:.6f} {e:.6f}\n" for a, b, c, e in gt)
    if meas is None:
        meas = [
            (0.0, 72, 2.0, 0.1),  # at t0: no update possible -> dropped
            (0.04, 72, 2.0, 0.1),  # grid 2
            (0.04, 27, 3.0, -0.2),  # same frame
            (0.0401, 72, 2.5, 0.3),  # snapped to grid 2 as well
            (0.06, 5, 1.0, 0.0),  # robot 1 -> dropped
            (0.08, 99, 1.0, 0.0),  # unknown barcode -> dropped
            (0.10, 18, 4.0, 0.0),  # subject 11
            (0.10, 18, 4.0, 0.0),  # exact duplicate row -> dropped
            (0.50, 18, 4.0, 0.0),  # repeat within 2 s -> kept, counted
            (1.00, 61, 6.0, 0.5),  # subject 17
            (50.0, 72, 2.0, 0.1),
        ]  # after the odometry -> dropped
    files[f"Robot{robot}_Measurement.dat"] = "".join(f"{a:.5g} {b} {c} {e}\n" for a, b, c, e in meas)
    if mutate:
        mutate(files)
    for k, v in files.items():
        if v is not None:
            (d / k).write_text(v)
    return d


def test_parse_spec():
    assert parse_spec("utias/MRCLAM_Dataset1/Robot3") == ("MRCLAM_Dataset1", 3)
    assert parse_spec("utias/MRCLAM_Dataset9/Robot12/") == ("MRCLAM_Dataset9", 12)
    for bad in (
        "utias/MRCLAM_Dataset1",
        "utias/Dataset1/Robot1",
        "utias/MRCLAM_Dataset1/robot1",
        "utias/MRCLAM_DatasetX/Robot1",
    ):
        with pytest.raises(DataError, match="utias/MRCLAM_DatasetK/RobotN"):
            parse_spec(bad)


def test_time_tolerance_and_grid():
    np.testing.assert_allclose(
        time_tolerance(np.array([0.02, 12.34, 999.98, 1000.0, 1499.9])), [5e-7, 5e-4, 5e-3, 0.05, 0.05], rtol=1e-2
    )
    t = np.array([float(f"{0.02 * i:.5g}") for i in range(75000)])
    check_grid(t, np.arange(1, 75001), "x.dat")  # the printed column of the real files
    t[60000] = 1200.2  # row 60000 is 1200.0 -> off by 0.2
    with pytest.raises(DataError, match=r"line 60001 \(row 60000\) field 'time': time 1200.2"):
        check_grid(t, np.arange(1, 75001), "x.dat")


def test_synthetic_load(tmp_data_root):
    write_dataset(tmp_data_root)
    seq = load_utias("utias/MRCLAM_Dataset7/Robot1")
    st, tr, r = seq.steps, seq.truth, seq.report
    validate_steps(st)
    assert seq.control == "unicycle" and st.num_steps == 199
    np.testing.assert_allclose(st.t, 0.02 * np.arange(1, 200))
    np.testing.assert_allclose(st.dt, 0.02)
    np.testing.assert_allclose(st.u, np.tile([0.1, 0.05], (199, 1)))
    np.testing.assert_allclose(seq.pose0, [0.0, 0.0, 0.3])
    assert tr.pose_mask.all() and tr.heading_mask.all()
    np.testing.assert_allclose(tr.pose[:, 2], 0.3 + 0.05 * st.t, atol=1e-6)
    np.testing.assert_array_equal(tr.landmark_ids, [6, 7, 11, 17])
    np.testing.assert_allclose(tr.landmarks, [[1, 2], [3, -1], [5, 5], [-4, 0.5]])  # no swap outside Dataset1
    assert "landmark_swap_fixed" not in r
    # frames: grid 2 (step 1) holds 3 observations
    assert st.max_obs == 3
    np.testing.assert_array_equal(st.z_id[1], [6, 7, 6])
    np.testing.assert_allclose(st.z[1, 2], [2.5, 0.3])
    k = np.nonzero(st.z_mask.any(1))[0]
    np.testing.assert_array_equal(k, [1, 4, 24, 49])
    np.testing.assert_array_equal(st.z_id[[4, 24, 49], 0], [11, 11, 17])
    assert r["measurements_robot_dropped"] == 1 and r["measurements_unknown_barcode_dropped"] == 1
    assert r["measurements_outside_odometry_dropped"] == 1 and r["measurements_at_or_before_t0_dropped"] == 1
    assert r["duplicate_rows_dropped"] == 1 and r["repeated_measurements_2s"] == 1
    assert r["measurements"] == 6 and r["measurement_rows"] == 11 and r["groundtruth_on_grid"] == 1


@pytest.mark.parametrize("window, dropped", [(0.3, 0), (0.4, 1), (2.0, 1)])
def test_drop_repeats(tmp_data_root, window, dropped):
    """drop_repeats_s drops a row repeating an earlier (barcode, range, bearing) within the
    window (the 0.50 s repeat of the 0.10 s reading), and only that row; via the registry too."""
    from dslam.config import load_config
    from dslam.data.registry import load_sequence

    write_dataset(tmp_data_root)
    seq = load_utias("utias/MRCLAM_Dataset7/Robot1", drop_repeats_s=window)
    r = seq.report
    assert r["repeated_measurements_dropped"] == dropped and r["repeated_measurements_2s"] == 1
    assert r["measurements"] == 6 - dropped and int(seq.steps.z_mask.sum()) == 6 - dropped
    k = np.nonzero(seq.steps.z_mask.any(1))[0]
    np.testing.assert_array_equal(k, [1, 4, 49] if dropped else [1, 4, 24, 49])
    cfg = load_config(None, ["data.spec=utias/MRCLAM_Dataset7/Robot1", f"data.drop_repeats_s={window}"])
    assert load_sequence(cfg.data.spec, cfg.data).report["repeated_measurements_dropped"] == dropped
    assert "repeated_measurements_dropped" not in load_utias("utias/MRCLAM_Dataset7/Robot1").report
    with pytest.raises(DataError, match="drop_repeats_s must be > 0"):
        load_utias("utias/MRCLAM_Dataset7/Robot1", drop_repeats_s=0.0)


@pytest.mark.parametrize(
    "offset, frames, before_t0, outside",
    [
        (0.0, [1, 4, 24, 49], 1, 1),
        (-0.02, [0, 3, 23, 48], 0, 2),
        (0.02, [0, 2, 5, 25, 50], 0, 1),
        (-0.04, [2, 22, 47], 3, 2),
    ],
)
def test_camera_time_offset_moves_the_frames(tmp_data_root, offset, frames, before_t0, outside):
    """camera_time_offset_s moves each measurement by whole steps from the step it is put in as
    logged, before the drops by time: +20 ms brings the reading at t0 into the first step, -20 ms moves it
    before the odometry, -40 ms drops the three readings at 0.04 s; the odometry and the truth do not move. Via the registry too."""
    from dslam.config import load_config
    from dslam.data.registry import load_sequence

    write_dataset(tmp_data_root)
    plain = load_utias("utias/MRCLAM_Dataset7/Robot1")
    seq = load_utias("utias/MRCLAM_Dataset7/Robot1", camera_time_offset_s=offset)
    np.testing.assert_array_equal(np.nonzero(seq.steps.z_mask.any(1))[0], frames)
    assert seq.report["measurements_at_or_before_t0_dropped"] == before_t0
    assert seq.report["measurements_outside_odometry_dropped"] == outside
    assert seq.meta["camera_time_offset_s"] == offset
    np.testing.assert_array_equal(seq.steps.u, plain.steps.u)
    np.testing.assert_array_equal(seq.truth.pose, plain.truth.pose)
    np.testing.assert_array_equal(seq.steps.t, plain.steps.t)
    cfg = load_config(None, ["data.spec=utias/MRCLAM_Dataset7/Robot1", f"data.camera_time_offset_s={offset}"])
    np.testing.assert_array_equal(load_sequence(cfg.data.spec, cfg.data).steps.z, seq.steps.z)
    with pytest.raises(DataError, match="camera_time_offset_s must be a finite"):
        load_utias("utias/MRCLAM_Dataset7/Robot1", camera_time_offset_s=float("inf"))


def test_camera_time_offset_is_whole_grid_steps(tmp_data_root):
    """A fraction of a 0.02 s step is refused, naming the field and two multiples to use (half a
    step would round on-grid stamps either way); a multiple moves every reading by whole steps,
    the off-grid 0.0401 s reading with the rest, and works with max_time_s."""
    write_dataset(tmp_data_root)
    for bad, hint in ((-0.25, r"-0\.24 or -0\.26"), (0.01, r"0\.00 or 0\.02"), (-0.013, r"-0\.02 or 0\.00")):
        with pytest.raises(
            DataError,
            match=rf"data.camera_time_offset_s = {bad} is not a whole number of odometry "
            rf"grid steps .* \(e.g. {hint}\)",
        ):
            load_utias("utias/MRCLAM_Dataset7/Robot1", camera_time_offset_s=bad)
    seq = load_utias("utias/MRCLAM_Dataset7/Robot1", camera_time_offset_s=-0.06 + 1e-12)
    np.testing.assert_array_equal(np.nonzero(seq.steps.z_mask.any(1))[0], [1, 21, 46])
    cut = load_utias("utias/MRCLAM_Dataset7/Robot1", camera_time_offset_s=0.2, max_time_s=0.5)
    np.testing.assert_array_equal(np.nonzero(cut.steps.z_mask.any(1))[0], [9, 11, 14])  # 0.5 s + 0.2: cut
    assert cut.report["measurements_after_max_time"] == 2


def test_camera_time_offset_is_utias_only():
    from dslam.config import ConfigError, load_config
    from dslam.config.schema import DataConfig
    from dslam.data.registry import load_sequence
    from dslam.experiments.run import load_data

    for spec in ("carpark", "victoria_park/full"):
        with pytest.raises(DataError, match=rf"data.camera_time_offset_s = -0.1 .* '{spec}'"):
            load_sequence(spec, DataConfig(camera_time_offset_s=-0.1))
    with pytest.raises(DataError, match="data.camera_time_offset_s = -0.1 .* 'sim'"):
        load_data(load_config("configs/sim.yaml", ["data.camera_time_offset_s=-0.1"]), "sim")
    with pytest.raises(ConfigError, match="data.camera_time_offset_s"):
        load_config("configs/utias.yaml", ["data.camera_time_offset_s=1.5"])


def _sightings(where: dict, n: int = 200) -> list:
    """Measurement rows (every 0.1 s) of the barcodes in ``where`` (barcode -> world (x, y)) from
    write_dataset's default true trajectory."""
    rows = []
    for i in range(2, n - 1, 5):
        t = 0.02 * i
        x, y, th = 0.1 * t, -0.2 * t, 0.3 + 0.05 * t
        for bc, (lx, ly) in where.items():
            rows.append((t, bc, float(np.hypot(lx - x, ly - y)), float(np.arctan2(ly - y, lx - x) - th)))
    return rows


def test_landmark_swap_detected_from_sightings(tmp_data_root):
    """A swap is found from where the robot sees the landmarks, in any dataset (not assumed for
    Dataset1): barcodes 18 (subject 11) and 61 (subject 17) seen at each other's listed position."""
    meas = _sightings({18: (-4.0, 0.5), 61: (5.0, 5.0), 72: (1.0, 2.0)})
    write_dataset(tmp_data_root, ds="MRCLAM_Dataset9", robot=3, meas=meas)
    seq = load_utias("utias/MRCLAM_Dataset9/Robot3")
    assert seq.report["landmark_swap_fixed"] == [11, 17]
    lm = dict(zip(seq.truth.landmark_ids.tolist(), seq.truth.landmarks.tolist()))
    assert lm[11] == [-4.0, 0.5] and lm[17] == [5.0, 5.0] and lm[6] == [1.0, 2.0]
    # seen where listed: no swap, Dataset1 included
    write_dataset(
        tmp_data_root, ds="MRCLAM_Dataset1", robot=3, meas=_sightings({18: (5.0, 5.0), 61: (-4.0, 0.5), 72: (1.0, 2.0)})
    )
    seq = load_utias("utias/MRCLAM_Dataset1/Robot3")
    assert "landmark_swap_fixed" not in seq.report
    assert seq.report["landmark_swap_check"] == "checked against the sightings"


def test_no_robot_truth(tmp_data_root):
    """Without RobotN_Groundtruth.dat (MRCLAM Datasets 3, 4): no pose truth, start at the first
    odometry row at the origin; without Landmark_Groundtruth.dat: no landmark truth."""

    def drop(files):
        files["Robot1_Groundtruth.dat"] = None

    write_dataset(tmp_data_root, ds="MRCLAM_Dataset3", mutate=drop)
    seq = load_utias("utias/MRCLAM_Dataset3/Robot1")
    assert not seq.truth.pose_mask.any() and seq.report["groundtruth"] == "absent"
    assert seq.meta["t0"] == 0.0 and np.all(seq.pose0 == 0.0) and seq.steps.num_steps == 199
    assert seq.report["landmark_swap_check"] == "no robot ground truth" and len(seq.truth.landmarks) == 4

    def drop_all(files):
        files["Robot1_Groundtruth.dat"] = files["Landmark_Groundtruth.dat"] = None

    write_dataset(tmp_data_root, ds="MRCLAM_Dataset4", mutate=drop_all)
    seq = load_utias("utias/MRCLAM_Dataset4/Robot1")
    assert len(seq.truth.landmarks) == 0 and not any("Groundtruth" in f for f in seq.meta["files"])


def test_odom_scale_and_shift(tmp_data_root):
    from dslam.data.utias import modify_commands

    u = np.stack([np.arange(6.0), 10 + np.arange(6.0)], 1)
    np.testing.assert_allclose(modify_commands(u, (0.5, 2.0), 0.0), u * [0.5, 2.0])
    np.testing.assert_allclose(modify_commands(u, (1.0, 1.0), 0.04)[:, 0], [0, 0, 0, 1, 2, 3])  # 2 steps later
    np.testing.assert_allclose(modify_commands(u, (1.0, 1.0), -0.02)[:, 0], [1, 2, 3, 4, 5, 5])
    with pytest.raises(DataError, match="odom_shift_s = 0.03 is not a whole number"):
        modify_commands(u, (1.0, 1.0), 0.03)
    write_dataset(tmp_data_root)
    a = load_utias("utias/MRCLAM_Dataset7/Robot1")
    b = load_utias("utias/MRCLAM_Dataset7/Robot1", odom_scale=(0.6, 1.4), odom_shift_s=0.1)
    np.testing.assert_allclose(b.steps.u, a.steps.u * [0.6, 1.4])  # constant commands: the shift holds them
    assert b.report["odometry_modified"] == {"scale": [0.6, 1.4], "shift_s": 0.1}
    assert "odometry_modified" not in a.report


def test_max_time(tmp_data_root):
    write_dataset(tmp_data_root)
    seq = load_utias("utias/MRCLAM_Dataset7/Robot1", max_time_s=0.5)
    assert seq.steps.num_steps == 25 and np.isclose(seq.steps.t[-1], 0.5)
    assert seq.report["odometry_after_max_time"] == 174 and seq.report["measurements_after_max_time"] == 1


def test_groundtruth_off_grid_interpolated(tmp_data_root):
    t = 0.013 + 0.05 * np.arange(80)
    gt = [(ti, ti, 2 * ti, float(np.angle(np.exp(1j * (3.0 + ti))))) for ti in t]  # stored in (-pi, pi]: wraps
    write_dataset(tmp_data_root, gt=gt)
    seq = load_utias("utias/MRCLAM_Dataset7/Robot1")
    tr = seq.truth
    assert seq.report["groundtruth_on_grid"] == 0
    g = seq.steps.t
    inside = (g >= t[0]) & (g <= t[-1])
    np.testing.assert_array_equal(tr.pose_mask, inside)
    np.testing.assert_allclose(tr.pose[inside, 1], 2 * g[inside], atol=1e-6)
    np.testing.assert_allclose(np.angle(np.exp(1j * (tr.pose[inside, 2] - 3.0 - g[inside]))), 0, atol=1e-6)
    # t0 = first grid time with truth (0.02), pose0 interpolated there
    assert np.isclose(seq.meta["t0"], 0.02) and np.isclose(seq.pose0[0], 0.02, atol=1e-6)


def test_groundtruth_with_gaps_snapped(tmp_data_root):
    t = 0.02 * np.array([0, 1, 2, 5, 6, 9])
    write_dataset(tmp_data_root, gt=[(ti, ti, 0.0, 0.0) for ti in t])
    seq = load_utias("utias/MRCLAM_Dataset7/Robot1")
    assert seq.report["groundtruth_on_grid"] == 2
    np.testing.assert_array_equal(np.nonzero(seq.truth.pose_mask)[0], [0, 1, 4, 5, 8])


def test_groundtruth_with_gaps_after_1000_s_is_snapped_not_interpolated(tmp_data_root):
    """After 1000 s the times print at 0.1 s, five grid rows alike: a late start and a missing row
    there still snap (each row within its printed precision), with no truth made up in the gap."""
    i = np.arange(50010, 50200)
    i = np.delete(i, [57, 58, 59])  # a 0.08 s gap (4 steps, 3 rows missing)
    t = 0.02 * i
    write_dataset(tmp_data_root, n=50300, gt=[(ti, ti, 0.0, 0.0) for ti in t], meas=[(1000.5, 72, 2.0, 0.1)])
    seq = load_utias("utias/MRCLAM_Dataset7/Robot1")
    assert seq.report["groundtruth_on_grid"] == 2
    m = seq.truth.pose_mask
    assert m.sum() == i.size - 1  # every row but the first (t0)
    got = seq.steps.t[m]
    err = seq.truth.pose[m, 0] - got  # x = the row's true time
    assert np.max(np.abs(err)) <= 0.1 + 1e-9  # each row within its printed 0.1 s
    assert np.max(np.abs(seq.truth.pose[m, 0] - t[1:])) < 1e-3  # rows keep their own values
    assert np.isclose(seq.meta["t0"], t[0]) and np.isclose(seq.pose0[0], t[0])  # the late start: exact
    assert np.all(np.abs(err[:40]) < 1e-9)  # and the rows up to the gap


RAW_T0 = 1248272272.839  # a raw MRCLAM file's first odometry time (absolute Unix seconds)


def test_raw_absolute_irregular_times_are_resampled(tmp_data_root):
    """The publisher's raw files: absolute, irregular times. Times become relative to the
    first odometry row, the commands are held from row to row onto the 0.02 s grid, the
    measurements snap to it and the ground truth (100 Hz, off the grid) is interpolated."""
    t_odo = np.array([0.0, 0.013, 0.016, 0.05, 0.071, 0.0805, 0.0999, 0.13, 0.149, 0.171, 0.2])
    v = 0.1 * np.arange(1, t_odo.size + 1)
    t_gt = 0.0045 + 0.01 * np.arange(21)

    def raw(files):
        files["Robot1_Odometry.dat"] = HEADER + "".join(f"{RAW_T0 + a:.4f} {b:.3f} 0.05\n" for a, b in zip(t_odo, v))
        files["Robot1_Groundtruth.dat"] = HEADER + "".join(f"{RAW_T0 + a:.4f} {a:.6f} {-a:.6f} 0.3\n" for a in t_gt)
        files["Robot1_Measurement.dat"] = HEADER + "".join(
            f"{RAW_T0 + a:.3f} {b} 2.0 0.1\n" for a, b in ((-1.0, 72), (0.041, 72), (0.119, 27), (0.5, 72))
        )

    write_dataset(tmp_data_root, mutate=raw)
    seq = load_utias("utias/MRCLAM_Dataset7/Robot1")
    st, r = seq.steps, seq.report
    validate_steps(st)
    assert r["odometry_raw_origin_s"] == pytest.approx(RAW_T0) and r["odometry_grid_rows"] == 11
    assert r["odometry_raw_median_interval_s"] == pytest.approx(np.median(np.diff(t_odo)), abs=1e-6)
    i0 = int(round(seq.meta["t0"] / 0.02))
    assert i0 == 1  # truth starts at 0.0045 s: first grid time 0.02
    np.testing.assert_allclose(st.t, 0.02 * np.arange(i0 + 1, 11))
    # the same steps as the publisher's resampled file with the held commands on the grid
    held = [0.1, 0.3, 0.3, 0.4, 0.5, 0.7, 0.7, 0.8, 0.9, 1.0, 1.1]  # last row at or before 0.02 i

    def grid(files):
        files["Robot1_Odometry.dat"] = "".join(f"{0.02 * i:.5g} {b:.3f} 0.05\n" for i, b in enumerate(held))

    write_dataset(
        tmp_data_root,
        ds="MRCLAM_Dataset8",
        mutate=grid,
        gt=[(0.02 * i, 0.02 * i, -0.02 * i, 0.3) for i in range(1, 11)],
        meas=[(0.04, 72, 2.0, 0.1)],
    )
    ref = load_utias("utias/MRCLAM_Dataset8/Robot1").steps
    np.testing.assert_allclose(st.u, ref.u, atol=1e-12)
    np.testing.assert_allclose(st.t, ref.t, atol=1e-12)
    assert r["groundtruth_on_grid"] == 0
    np.testing.assert_allclose(seq.truth.pose[:, 0], st.t, atol=1e-6)  # x = t (interpolated)
    # measurements: the one before the origin and the one after the odometry are dropped
    assert r["measurements_outside_odometry_dropped"] == 2 and r["measurements"] == 2
    np.testing.assert_array_equal(np.nonzero(st.z_mask.any(1))[0] + i0 + 1, [2, 6])  # 0.041 -> 0.04, 0.119 -> 0.12


def test_raw_times_going_backwards(tmp_data_root):
    def raw(files):
        files["Robot1_Odometry.dat"] = "".join(f"{RAW_T0 + a:.3f} 0.1 0.0\n" for a in (0.0, 0.02, 0.01, 0.04))

    write_dataset(tmp_data_root, mutate=raw)
    with pytest.raises(DataError, match=r"Robot1_Odometry.dat' field 'time' goes backwards at line 3 \(row 2\)"):
        load_utias("utias/MRCLAM_Dataset7/Robot1")


def test_missing_files(tmp_data_root):
    with pytest.raises(DataError, match="datasets present under .*: \\[\\]"):
        load_utias("utias/MRCLAM_Dataset1/Robot1")
    write_dataset(tmp_data_root, robot=2)
    with pytest.raises(DataError, match=r"Robot1_Odometry.dat.*DSLAM_DATA.*robots present in .*\['Robot2'\]"):
        load_utias("utias/MRCLAM_Dataset7/Robot1")
    with pytest.raises(DataError, match=r"datasets present under .*\['MRCLAM_Dataset7'\]"):
        load_utias("utias/MRCLAM_Dataset3/Robot2")

    def no_bar(files):
        files["Barcodes.dat"] = None

    write_dataset(tmp_data_root, ds="MRCLAM_Dataset8", mutate=no_bar)
    with pytest.raises(DataError, match="Barcodes.dat"):
        load_utias("utias/MRCLAM_Dataset8/Robot1")


def _edit_line(name, i, line):
    """A ``write_dataset`` mutation: line ``i`` of file ``name`` becomes ``line`` (None: deleted)."""

    def mutate(files):
        lines = files[name].splitlines()
        if line is None:
            del lines[i]
        else:
            lines[i] = line
        files[name] = "\n".join(lines) + "\n"

    return mutate


def _replace(name, old, new):
    def mutate(files):
        files[name] = files[name].replace(old, new)

    return mutate


def _set_file(name, text):
    def mutate(files):
        files[name] = text

    return mutate


BAD_ROWS = {  # case: (write_dataset keyword arguments, expected message)
    "NaN": (
        {"mutate": _edit_line("Robot1_Measurement.dat", 3, "0.06 72 nan 0.1")},
        "Robot1_Measurement.dat' line 4 field 'range': NaN or inf",
    ),
    "columns": (
        {"mutate": _edit_line("Robot1_Odometry.dat", 10, "0.2 0.1")},
        "Robot1_Odometry.dat' line 11: 2 columns, expected 3",
    ),
    "text": (
        {"mutate": _replace("Landmark_Groundtruth.dat", "3.0 -1.0", "3.0 abc")},
        "Landmark_Groundtruth.dat' line 4 field 'y': not a number",
    ),
    "skipped row": (
        {"mutate": _edit_line("Robot1_Odometry.dat", 50, None)},
        r"line 51 \(row 50\) field 'time'.*not on the 0.02 s grid",
    ),
    "time backwards": (
        {"meas": [(0.5, 72, 1.0, 0.0), (0.3, 72, 1.0, 0.0)]},
        r"Robot1_Measurement.dat' field 'time' goes backwards at line 2 \(row 1\)",
    ),
    "empty": ({"mutate": _set_file("Robot1_Odometry.dat", "# nothing\n")}, "Robot1_Odometry.dat' has no data rows"),
}


@pytest.mark.parametrize("case", list(BAD_ROWS))
def test_bad_rows(tmp_data_root, case):
    kwargs, message = BAD_ROWS[case]
    write_dataset(tmp_data_root, **kwargs)
    with pytest.raises(DataError, match=message):
        load_utias("utias/MRCLAM_Dataset7/Robot1")


def test_no_measurements_is_fine(tmp_data_root):
    write_dataset(tmp_data_root, meas=[])
    seq = load_utias("utias/MRCLAM_Dataset7/Robot1")
    assert not seq.steps.z_mask.any() and seq.steps.max_obs == 1


# --------------------------------------------------------------------------- real data


@pytest.mark.parametrize("robot", [1, 2, 3, 4, 5])
def test_real_robot(utias_root, robot):
    seq = load_utias(f"utias/MRCLAM_Dataset1/Robot{robot}")
    st, tr, r = seq.steps, seq.truth, seq.report
    validate_steps(st)
    assert r["odometry_rows"] == 75000 and st.num_steps == 74999 and r["groundtruth_on_grid"] == 1
    np.testing.assert_allclose(st.t, 0.02 * np.arange(1, 75000))
    assert tr.pose_mask.all() and tr.heading_mask.all()
    assert r["landmark_swap_fixed"] == [11, 17]
    robot_frac = r["measurements_robot_dropped"] / r["measurement_rows"]
    assert 0.10 <= robot_frac <= 0.25
    assert r["measurements_unknown_barcode_dropped"] <= 5 and r["measurements_outside_odometry_dropped"] == 0
    assert 0.01 <= r["repeated_measurements_2s"] / r["measurements"] <= 0.15
    ids = st.z_id[st.z_mask]
    assert ids.min() >= 6 and ids.max() <= 20
    # measured ranges agree with Vicon truth (after the Dataset1 swap, landmarks 11 and 17 too)
    k, m = np.nonzero(st.z_mask)
    lm = dict(zip(tr.landmark_ids.tolist(), tr.landmarks))
    xy = np.array([lm[int(i)] for i in st.z_id[k, m]])
    err = st.z[k, m, 0] - np.hypot(*(xy - tr.pose[k, :2]).T)
    for subject in (11, 17):
        assert np.median(np.abs(err[st.z_id[k, m] == subject])) < 0.3
    assert np.median(np.abs(err)) < 0.2
