"""Car park loader: beacon extraction, synthetic bad data, real-data sanity checks."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io

from dslam.data.carpark import NUM_BEAMS, VEHICLE, beam_angles, dead_reckon_track, extract_beacons, load_carpark
from dslam.data.stream import DataError, validate_steps

FAR = 81.9  # the laser's "no return" range


def scan(runs):
    """A scan with high-intensity returns: runs = [(first_beam, ranges...)]."""
    r = np.full(NUM_BEAMS, FAR)
    inten = np.zeros(NUM_BEAMS, dtype=np.uint16)
    for first, *rr in runs:
        k = np.arange(first, first + len(rr))
        r[k] = rr
        inten[k] = 8192
    return r, inten


# --------------------------------------------------------------------------- extract_beacons


def test_beam_angles():
    a = beam_angles()
    assert a.shape == (361,) and a[0] == 0 and np.isclose(a[180], np.pi / 2) and np.isclose(a[360], np.pi)


def test_single_beam():
    r, i = scan([(100, 10.0)])
    z = extract_beacons(r, i)
    np.testing.assert_allclose(z, [[10.0, np.deg2rad(50.0)]])


def test_run_centre_and_pole_radius():
    r, i = scan([(10, 5.0, 5.2, 5.1)])
    z = extract_beacons(r, i, pole_radius=0.05)
    np.testing.assert_allclose(z, [[5.1 + 0.05, np.deg2rad(5.5)]])


def test_runs_separated_by_gap():
    r, i = scan([(10, 5.0, 5.0), (13, 5.0)])  # beam 12 is low intensity
    st = {}
    z = extract_beacons(r, i, stats=st)
    np.testing.assert_allclose(z, [[5.0, np.deg2rad(5.25)], [5.0, np.deg2rad(6.5)]])
    assert st == {"runs": 2, "runs_split": 0, "dropped_by_range": 0, "detections": 2}


def test_adjacent_runs_split_by_range_jump():
    r, i = scan([(40, 6.0, 6.1, 9.0, 9.1)])  # two poles adjacent in angle at 6 and 9 m
    st = {}
    z = extract_beacons(r, i, stats=st)
    np.testing.assert_allclose(z, [[6.05, np.deg2rad(20.25)], [9.05, np.deg2rad(21.25)]])
    assert st["runs_split"] == 1 and st["runs"] == 2
    # a larger threshold merges them; a smaller one splits every step
    assert extract_beacons(r, i, range_jump=5.0).shape == (1, 2)
    assert extract_beacons(r, i, range_jump=0.05).shape == (4, 2)


def test_runs_at_scan_edges():
    r, i = scan([(0, 3.0, 3.0), (359, 4.0, 4.0)])
    z = extract_beacons(r, i)
    np.testing.assert_allclose(z, [[3.0, np.deg2rad(0.25)], [4.0, np.deg2rad(179.75)]])
    r, i = scan([(0, 3.0), (360, 4.0)])
    np.testing.assert_allclose(extract_beacons(r, i), [[3.0, 0.0], [4.0, np.pi]])


def test_out_of_range_runs_dropped():
    r, i = scan([(10, 0.5, 0.6), (50, 12.0), (90, 31.0), (120, 30.0), (150, 1.0)])
    st = {}
    z = extract_beacons(r, i, stats=st)
    np.testing.assert_allclose(z[:, 0], [12.0, 30.0, 1.0])
    assert st["dropped_by_range"] == 2 and st["detections"] == 3
    assert extract_beacons(r, i, range_min=0.0, range_max=100.0).shape == (5, 2)


def test_empty_scan_and_intensity_threshold():
    r = np.full(NUM_BEAMS, 10.0)
    z = extract_beacons(r, np.zeros(NUM_BEAMS))
    assert z.shape == (0, 2)
    inten = np.zeros(NUM_BEAMS)
    inten[5] = 8192
    inten[100] = 100
    assert extract_beacons(r, inten).shape == (2, 2)  # default: > 0
    assert extract_beacons(r, inten, min_intensity=8192).shape == (1, 2)


def test_shape_mismatch():
    with pytest.raises(ValueError):
        extract_beacons(np.zeros(361), np.zeros(360))


# --------------------------------------------------------------------------- synthetic files


def write_carpark(root, T=6.0, v=2.0, steer=0.0, phi0=0.3, mutate=None, skip=()):
    """A tiny car park log: the car drives from (1, 2) at heading phi0, one beacon ahead."""
    d = root / "carpark"
    d.mkdir(parents=True, exist_ok=True)
    t_vs = 10.0 + np.arange(0, T, 0.025)
    vel = np.full(t_vs.shape, v)
    st = np.full(t_vs.shape, steer)
    t_g = 10.01 + np.arange(0, T - 0.1, 0.2)
    tr = dead_reckon_track(t_vs, vel, st, t_g[0], t_g)
    c, s = np.cos(phi0), np.sin(phi0)
    gx = 1.0 + c * tr[:, 0] - s * tr[:, 1]
    gy = 2.0 + s * tr[:, 0] + c * tr[:, 1]
    t_l = 10.05 + np.arange(0, T - 0.2, 0.2)
    laser = np.full((t_l.size, NUM_BEAMS), FAR)
    inten = np.zeros((t_l.size, NUM_BEAMS), dtype=np.uint16)
    laser[:, 178:181] = 8.0
    inten[:, 178:181] = 8192
    data = dict(
        Time_VS=t_vs[None],
        Velocity=vel[None],
        Steering=st[None],
        TimeLaser=t_l[None],
        Laser=laser,
        Intensity=inten,
        TimeGPS=t_g[None],
        GPSLon=gx[None],
        GPSLat=gy[None],
    )
    if mutate:
        mutate(data)
    for k in skip:
        data.pop(k, None)
    if "data_set.mat" not in skip:
        scipy.io.savemat(str(d / "data_set.mat"), data)
    if "beac_juan3.mat" not in skip:
        scipy.io.savemat(str(d / "beac_juan3.mat"), {"estbeac": np.array([[5.0, 5.0], [6.0, -1.0]])})
    return data


def test_synthetic_load(tmp_data_root):
    data = write_carpark(tmp_data_root)
    seq = load_carpark()
    validate_steps(seq.steps)
    assert seq.control == "ackermann" and seq.name == "carpark"
    assert seq.meta["L"] == 2.83 and seq.meta["H"] == 0.76 and seq.meta["a"] == 3.78 and seq.meta["b"] == 0.50
    st, tr = seq.steps, seq.truth
    t_g = data["TimeGPS"].ravel()
    assert seq.meta["t0"] == t_g[0] and st.t[0] > t_g[0]
    np.testing.assert_allclose(st.dt, np.diff(np.concatenate([[t_g[0]], st.t])))
    # every GPS fix after t0 is a truth step, no heading truth
    assert tr.pose_mask.sum() == t_g.size - 1 and not tr.heading_mask.any()
    np.testing.assert_allclose(st.t[tr.pose_mask], t_g[1:])
    np.testing.assert_allclose(tr.pose[tr.pose_mask, 0], data["GPSLon"].ravel()[1:])
    np.testing.assert_array_equal(tr.landmark_ids, [0, 1])
    # one detection per frame, unknown ids, beam 179 -> bearing 89.5 deg
    assert st.max_obs == 1 and st.z_mask.sum() == data["TimeLaser"].size and (st.z_id == -1).all()
    np.testing.assert_allclose(st.z[st.z_mask], [[8.0, np.deg2rad(89.5)]] * int(st.z_mask.sum()))
    # control in force: zero-order hold of (v, steer)
    np.testing.assert_allclose(st.u, np.tile([2.0, 0.0], (st.num_steps, 1)))
    np.testing.assert_allclose(seq.pose0, [1.0, 2.0, 0.3], atol=1e-9)
    r = seq.report
    assert r["frames"] == data["TimeLaser"].size and r["detections"] == r["frames"]
    assert r["odometry_samples"] == data["Time_VS"].size and r["gps_fixes"] == t_g.size
    assert r["events_before_t0"] == 1  # the first odometry sample precedes the first fix
    assert all(isinstance(v, (int, float)) for v in r.values())


def test_dead_reckoning_is_the_published_ackermann_circle():
    """dead_reckon_track (which also makes the synthetic GPS tracks here) against the closed form,
    with the datasets README's vehicle numbers written out: constant encoder speed and steering
    move the rear-axle centre on a circle, the laser frame rigidly at (a, b) from it."""
    L, H, a, b = 2.83, 0.76, 3.78, 0.50
    ve, steer = 2.0, 0.28
    t_odo = 10.0 + np.arange(0, 6.0, 0.025)
    times = 10.3 + np.arange(0, 5.0, 0.2)
    got = dead_reckon_track(t_odo, np.full(t_odo.shape, ve), np.full(t_odo.shape, steer), 10.3, times)
    vc = ve / (1 - np.tan(steer) * H / L)
    w = vc * np.tan(steer) / L
    phi = w * (times - 10.3)
    rear = np.stack([-a + vc / w * np.sin(phi), -b + vc / w * (1 - np.cos(phi))], axis=1)
    laser = rear + np.stack([a * np.cos(phi) - b * np.sin(phi), a * np.sin(phi) + b * np.cos(phi)], axis=1)
    np.testing.assert_allclose(got[:, :2], laser, atol=1e-9)
    np.testing.assert_allclose(got[:, 2], phi, atol=1e-12)


def test_synthetic_heading_while_turning(tmp_data_root):
    """The laser frame side-slips while steering: the plain chord is biased, the odometry fit is not."""
    write_carpark(tmp_data_root, steer=0.28, phi0=-2.2)
    odo = load_carpark(heading_method="odometry")
    chord = load_carpark(heading_method="chord")
    assert abs(np.angle(np.exp(1j * (odo.pose0[2] + 2.2)))) < 1e-6
    assert abs(np.rad2deg(np.angle(np.exp(1j * (chord.pose0[2] + 2.2))))) > 15
    fixed = load_carpark(initial_heading_deg=-112.0)
    assert np.isclose(fixed.pose0[2], np.deg2rad(-112.0)) and fixed.meta["initial_heading_source"] == "config"
    with pytest.raises(ValueError, match="heading_method"):
        load_carpark(heading_method="bogus")


def test_heading_fit_uses_every_fix(tmp_data_root):
    """heading_method 'fit' rotates the dead-reckoned track onto all fixes in the window:
    exact on a noise-free turning track, and with GPS noise closer to the truth than the
    last-fix estimate on average (one fix's noise against the window's)."""
    from dslam.data.carpark import heading_from_track

    data = write_carpark(tmp_data_root, steer=0.28, phi0=-2.2)
    fit = load_carpark(heading_method="fit", heading_from_gps_s=3.0)
    assert abs(np.angle(np.exp(1j * (fit.pose0[2] + 2.2)))) < 1e-9
    assert fit.meta["initial_heading_source"] == "gps_track_3.0s_fit"
    t_g, gx, gy = (data[k].ravel() for k in ("TimeGPS", "GPSLon", "GPSLat"))
    odo = tuple(data[k].ravel() for k in ("Time_VS", "Velocity", "Steering"))
    rng = np.random.default_rng(0)
    err = {"last": [], "fit": []}
    for _ in range(200):
        nx, ny = gx + rng.normal(0, 0.02, gx.shape), gy + rng.normal(0, 0.02, gy.shape)
        nx[0], ny[0] = gx[0], gy[0]  # the first fix is the origin of both
        for k, f in (("last", False), ("fit", True)):
            h = heading_from_track(t_g, nx, ny, 3.0, odo, fit=f)
            err[k].append(np.angle(np.exp(1j * (h + 2.2))))
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    assert rms["fit"] < 0.8 * rms["last"], rms
    with pytest.raises(ValueError, match="needs the odometry"):
        heading_from_track(t_g, gx, gy, 3.0, None, fit=True)
    with pytest.raises(DataError, match="data.heading_from_gps_s"):
        heading_from_track(t_g, gx, gy, 0.01, odo, fit=True)


def test_synthetic_max_time(tmp_data_root):
    write_carpark(tmp_data_root)
    seq = load_carpark(max_time_s=2.0)
    assert seq.steps.t[-1] <= 10.0 + 2.0 + 1e-9
    assert seq.report["frames_after_max_time"] > 0 and seq.report["odometry_after_max_time"] > 0
    assert seq.report["frames"] + seq.report["frames_after_max_time"] == 29


def test_missing_file(tmp_data_root):
    with pytest.raises(DataError, match="DSLAM_DATA") as e:
        load_carpark()
    assert str(tmp_data_root / "carpark" / "data_set.mat") in str(e.value)
    write_carpark(tmp_data_root, skip=("beac_juan3.mat",))
    with pytest.raises(DataError, match="beac_juan3.mat"):
        load_carpark()


@pytest.mark.parametrize("var", ["Velocity", "TimeLaser", "GPSLat", "Intensity"])
def test_missing_variable(tmp_data_root, var):
    write_carpark(tmp_data_root, skip=(var,))
    with pytest.raises(DataError, match=f"carpark.*data_set.mat.*'{var}'"):
        load_carpark()


def test_wrong_shapes(tmp_data_root):
    def laser_cols(d):
        d["Laser"] = d["Laser"][:, :360]
        d["Intensity"] = d["Intensity"][:, :360]

    write_carpark(tmp_data_root, mutate=laser_cols)
    with pytest.raises(DataError, match="'Laser' has shape .*361"):
        load_carpark()

    def vel_len(d):
        d["Velocity"] = d["Velocity"][:, :-3]

    write_carpark(tmp_data_root, mutate=vel_len)
    with pytest.raises(DataError, match="different lengths"):
        load_carpark()

    def vel_matrix(d):
        d["Velocity"] = np.ones((3, 4))

    write_carpark(tmp_data_root, mutate=vel_matrix)
    with pytest.raises(DataError, match="'Velocity' has shape"):
        load_carpark()


def test_nan_names_row(tmp_data_root):
    def nan(d):
        d["Laser"][7, 20] = np.nan

    write_carpark(tmp_data_root, mutate=nan)
    with pytest.raises(DataError, match="'Laser' has NaN or inf at row 7"):
        load_carpark()

    def inf(d):
        d["Steering"][0, 11] = np.inf

    write_carpark(tmp_data_root, mutate=inf)
    with pytest.raises(DataError, match="'Steering' has NaN or inf at row 11"):
        load_carpark()


def test_non_monotonic_names_row(tmp_data_root):
    def back(d):
        d["TimeGPS"][0, 5] = d["TimeGPS"][0, 3]

    write_carpark(tmp_data_root, mutate=back)
    with pytest.raises(DataError, match="'TimeGPS' does not increase at row 5"):
        load_carpark()


def test_empty(tmp_data_root):
    def no_gps(d):
        for k in ("TimeGPS", "GPSLon", "GPSLat"):
            d[k] = np.zeros((1, 0))

    write_carpark(tmp_data_root, mutate=no_gps)
    with pytest.raises(DataError, match="no GPS fix"):
        load_carpark()
    write_carpark(tmp_data_root, v=0.0)  # standing still: no heading from the track
    with pytest.raises(DataError, match="initial_heading_deg"):
        load_carpark()
    assert load_carpark(initial_heading_deg=10.0).steps.num_steps > 0


# --------------------------------------------------------------------------- real data


def gps_heading(seq_t, tg, gx, gy, tv, steer):
    """Laser-frame heading from the GPS track: track direction minus the side-slip angle."""
    vx, vy = np.gradient(gx, tg), np.gradient(gy, tg)
    track = np.interp(seq_t, tg, np.unwrap(np.arctan2(vy, vx)))
    ta = np.tan(np.interp(seq_t, tv, steer))
    L, a, b = VEHICLE["L"], VEHICLE["a"], VEHICLE["b"]
    return track - np.arctan2(ta * a / L, 1 - ta * b / L)


def test_real_first_20s(carpark_root):
    seq = load_carpark(max_time_s=20.0)
    validate_steps(seq.steps)
    r = seq.report
    assert 80 <= r["frames"] <= 100 and 750 <= r["odometry_samples"] <= 810 and 95 <= r["gps_fixes"] <= 105
    assert 1.0 <= r["detections_per_frame"] <= 3.0
    # initial heading: GPS chord corrected by the dead-reckoned chord (-127.67 deg); the laser fit to
    # the surveyed beacons gives ~-127.3 deg. Half a degree: a wrong lever arm b or a 10 % short a is
    # 1-2 deg off
    assert abs(seq.meta["initial_heading_deg"] - (-127.5)) < 0.5
    assert seq.steps.t[-1] - seq.meta["t_first"] <= 20.0 + 1e-9

    # detections of the first 10 s, projected from the GPS position (= the laser frame) with the
    # GPS-track heading, lie on the surveyed beacons
    mat = scipy.io.loadmat(str(carpark_root / "carpark" / "data_set.mat"))
    tg, gx, gy = (mat[k].ravel() for k in ("TimeGPS", "GPSLon", "GPSLat"))
    tv, steer = mat["Time_VS"].ravel(), mat["Steering"].ravel()
    st = seq.steps
    sel = st.t - st.t[0] <= 10.0
    k, m = np.nonzero(st.z_mask & sel[:, None])
    assert k.size > 30
    x, y = np.interp(st.t[k], tg, gx), np.interp(st.t[k], tg, gy)
    phi = gps_heading(st.t[k], tg, gx, gy, tv, steer)
    ang = phi + st.z[k, m, 1] - np.pi / 2
    p = np.stack([x + st.z[k, m, 0] * np.cos(ang), y + st.z[k, m, 0] * np.sin(ang)], axis=1)
    d = np.linalg.norm(p[:, None] - seq.truth.landmarks[None], axis=2).min(axis=1)
    # measured: median 0.094 m, all within 0.32 m (a 2 deg bearing bias puts the median near 0.5 m)
    assert np.mean(d < 0.5) >= 0.9, f"median distance {np.median(d):.2f} m"
    assert np.median(d) < 0.15


def test_real_full_counts(carpark_root):
    seq = load_carpark()
    r = seq.report
    assert r["frames"] == 586 and r["odometry_samples"] == 5001 and r["gps_fixes"] == 626
    assert r["gps_truth_steps"] == 625 and seq.truth.landmarks.shape == (15, 2)
    assert (r["detections"], r["detections_dropped_by_range"], r["high_intensity_runs"]) == (960, 4, 964)
    assert seq.steps.max_obs >= 3
    ref = load_carpark(max_time_s=112.0)
    assert ref.steps.t[-1] <= ref.meta["t_first"] + 112.0


def test_laser_time_offset_shifts_every_scan_and_only_the_scans(tmp_data_root):
    """data.laser_time_offset_s: each frame becomes a step at its stamp plus the offset (the
    laser's latency); the odometry and GPS steps keep their times; the meta records it."""
    data = write_carpark(tmp_data_root)
    t_l, t_g = data["TimeLaser"].ravel(), data["TimeGPS"].ravel()
    plain, shifted = load_carpark(), load_carpark(laser_time_offset_s=-0.03)
    for seq, off in ((plain, 0.0), (shifted, -0.03)):
        fs = np.asarray(seq.meta["frame_step"])
        assert fs.size == t_l.size and seq.meta["laser_time_offset_s"] == off
        np.testing.assert_allclose(seq.steps.t[fs], t_l + off, atol=1e-12)
        np.testing.assert_allclose(seq.steps.t[seq.truth.pose_mask], t_g[1:], atol=1e-12)
    assert int(shifted.steps.z_mask.sum()) == int(plain.steps.z_mask.sum())
    # the odometry samples after t0 are steps at their own times in both
    t_vs = data["Time_VS"].ravel()
    for seq in (plain, shifted):
        assert np.isin(np.round(t_vs[t_vs > t_g[0]], 9), np.round(seq.steps.t, 9)).all()
    # a shift that moves the first scan to before the first GPS fix (t0) drops it, counted
    early = load_carpark(laser_time_offset_s=-0.05)
    assert early.report["frames_at_or_before_t0_dropped"] == 1 and plain.report["frames_at_or_before_t0_dropped"] == 0
    assert int(early.steps.z_mask.sum()) == int(plain.steps.z_mask.sum()) - 1
    with pytest.raises(DataError, match="data.laser_time_offset_s must be finite"):
        load_carpark(laser_time_offset_s=float("nan"))


def test_laser_time_offset_is_the_car_parks_only_and_bounded():
    from dslam.config import ConfigError, load_config
    from dslam.config.schema import DataConfig
    from dslam.data.registry import load_sequence

    with pytest.raises(DataError, match=r"data.laser_time_offset_s = 0.05 .* 'utias/MRCLAM_Dataset1/Robot1'"):
        load_sequence("utias/MRCLAM_Dataset1/Robot1", DataConfig(laser_time_offset_s=0.05))
    with pytest.raises(ConfigError, match="data.laser_time_offset_s"):
        load_config("configs/carpark_thesis.yaml", ["data.laser_time_offset_s=2.0"])
    # the simulator (which `dslam run` builds without the registry) refuses it too
    from dslam.experiments.run import load_data

    for spec in ("sim", "sim:3"):
        with pytest.raises(DataError, match=f"data.laser_time_offset_s = 0.05 .* '{spec}'"):
            load_data(load_config("configs/sim.yaml", ["data.laser_time_offset_s=0.05"]), spec)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_eval_says_when_the_checkpoint_read_the_laser_stamps_otherwise(carpark_root, tmp_path):
    """The committed car-park checkpoint was trained on stamps shifted by the config's offset;
    evaluated with the stamps as logged it runs, and the log says so."""
    from dslam.config import load_config
    from dslam.learn.train import evaluate

    cfg = load_config("configs/carpark_learned.yaml", ["data.laser_time_offset_s=0.0", "output.plots=false"])
    lines = []
    evaluate(cfg, "results/carpark_learned/checkpoint.eqx", out_dir=tmp_path, log=lines.append)
    trained = load_config("configs/carpark_learned.yaml").data.laser_time_offset_s
    assert any(
        f"trained on data read with data.laser_time_offset_s={trained}; this evaluation reads them with "
        "data.laser_time_offset_s=0.0" in m
        for m in lines
    ), lines
