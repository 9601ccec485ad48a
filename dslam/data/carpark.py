"""ACFR car park dataset (``carpark``): odometry, laser beacons and GPS.

Files (under ``$DSLAM_DATA/carpark/``): ``data_set.mat`` and ``beac_juan3.mat``
(see the datasets README).

Stream built by :func:`load_carpark` (control ``"ackermann"``):

* odometry ``u = (Velocity, Steering)`` at ``Time_VS`` (encoder speed [m/s],
  steering [rad]), zero-order hold between samples;
* one observation frame per laser scan at ``TimeLaser``: the beacon detections of
  :func:`extract_beacons`, as (range [m], bearing [rad]) in the laser's 0..pi
  convention (the 90 deg beam looks forward, so the measurement model adds
  ``+pi/2``: expected bearing = atan2(dy, dx) - phi + pi/2); ids unknown (-1);
* one step per GPS fix at ``TimeGPS`` carrying the ground-truth position
  (``GPSLon`` = x east, ``GPSLat`` = y north; no heading).

Time origin: ``t0`` is the **first GPS fix** (the initial position is that fix, so
placing the initial pose at that instant is exact). Events before it (the first
odometry sample, 23 ms earlier in the real log) are not steps, but the odometry
sample in force at ``t0`` is still the first step's control. ``max_time_s`` keeps
events with ``t - t_first <= max_time_s`` where ``t_first`` is the first event of
the log over all sensors (the reference EKF "first 112 s of the log").

Initial pose: position = the first GPS fix (the GPS positions are those of the
laser-carrying frame itself: projecting the detections from them with the GPS-track
heading puts them within ~0.1 m of the surveyed beacons, an antenna at the rear
axle would put them ~3.8 m off). Heading: ``initial_heading_deg`` if given, else
from the GPS track over the first ``heading_from_gps_s`` seconds, corrected with the
dead-reckoned odometry for the turn and the laser frame's side-slip
(``heading_method="odometry"``, -127.7 deg on the real log over 1 s; the
least-squares fit of the dead-reckoned track to every fix of the window,
``heading_method="fit"``, -127.6 / -127.4 / -127.4 deg over 1 / 3 / 5 s; the plain
chord ``atan2`` of ``heading_method="chord"`` gives -99.4 deg; the dataset's reference
EKF uses -112 deg and fixes it with GPS during the first second).

Landmark truth: ``estbeac`` (15 surveyed beacons), ``landmark_ids = arange(15)``;
the observations carry no association (``z_id = -1``).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from dslam.config.schema import CARPARK_HEADING_METHODS
from dslam.data import paths
from dslam.data.stream import DataError, GroundTruth, Sequence, merge_events, validate_steps

DATASET = "carpark"
DATA_FILE = "data_set.mat"
BEACON_FILE = "beac_juan3.mat"

#: Vehicle parameters (Guivant & Nebot): wheelbase L, encoder offset H, laser at (a, b).
VEHICLE = {"L": 2.83, "H": 0.76, "a": 3.78, "b": 0.50}
#: Number of beams per scan and the angular step (0.5 deg).
NUM_BEAMS = 361
BEAM_STEP = np.pi / 360.0


def beam_angles(num_beams: int = NUM_BEAMS) -> np.ndarray:
    """Bearing of each beam [rad]: beam k (0-based) points at k/2 degrees."""
    return np.arange(num_beams) * BEAM_STEP


def extract_beacons(
    ranges: np.ndarray,
    intensity: np.ndarray,
    min_intensity: float = 1,
    range_min: float = 1.0,
    range_max: float = 30.0,
    pole_radius: float = 0.0,
    range_jump: float = 0.5,
    stats: Optional[dict] = None,
) -> np.ndarray:
    """Beacon detections of one laser scan.

    A beacon is a run of adjacent beams whose ``intensity >= min_intensity``. A run is
    split where the range between two adjacent high-intensity beams jumps by more than
    ``range_jump`` (two poles adjacent in angle at different ranges). Each run gives
    one detection at its centre: range = mean range of its beams + ``pole_radius``,
    bearing = mean beam angle [rad] (laser convention, 0..pi). Runs whose mean beam
    range lies outside ``[range_min, range_max]`` are dropped (the check uses the
    measured range, before the pole radius is added).

    Args:
        ranges: (B,) ranges [m] of the scan's beams (beam k at k/2 degrees).
        intensity: (B,) reflectivity of each return.
        stats: optional dict; the counts ``runs``, ``runs_split`` (extra runs created
            by range jumps), ``dropped_by_range`` and ``detections`` are added to it.

    Returns:
        (n, 2) array of (range, bearing), in increasing bearing.
    """
    r = np.asarray(ranges, dtype=np.float64).reshape(-1)
    inten = np.asarray(intensity).reshape(-1)
    if r.shape != inten.shape:
        raise ValueError(f"ranges {r.shape} and intensity {inten.shape} differ")
    hi = inten >= min_intensity
    idx = np.nonzero(hi)[0]
    if idx.size == 0:
        out = np.zeros((0, 2))
        n_runs = n_split = n_drop = 0
    else:
        # a new run starts where the beams are not adjacent, or the range jumps
        gap = np.diff(idx) > 1
        jump = np.abs(np.diff(r[idx])) > range_jump
        start = np.concatenate([[True], gap | jump])
        n_split = int(np.count_nonzero(jump & ~gap))
        label = np.cumsum(start) - 1
        n_runs = int(label[-1]) + 1
        count = np.bincount(label, minlength=n_runs)
        mean_r = np.bincount(label, weights=r[idx], minlength=n_runs) / count
        mean_b = np.bincount(label, weights=idx * BEAM_STEP, minlength=n_runs) / count
        keep = (mean_r >= range_min) & (mean_r <= range_max)
        n_drop = int(np.count_nonzero(~keep))
        out = np.stack([mean_r[keep] + pole_radius, mean_b[keep]], axis=1)
    if stats is not None:
        for k, v in (
            ("runs", n_runs),
            ("runs_split", n_split),
            ("dropped_by_range", n_drop),
            ("detections", out.shape[0]),
        ):
            stats[k] = stats.get(k, 0) + v
    return out


#: Timestamp jitter allowed at the end of the heading window [s] (a fix at 1.001 s counts for 1 s).
WINDOW_TOL_S = 0.01


def dead_reckon_track(
    t_odo: np.ndarray,
    v_e: np.ndarray,
    steer: np.ndarray,
    t_start: float,
    times: np.ndarray,
    vehicle: Optional[dict] = None,
) -> np.ndarray:
    """Dead-reckoned poses (x, y, phi) of the laser frame at ``times`` (>= ``t_start``).

    Starts at the origin with heading 0 at ``t_start`` and integrates the Ackermann
    kinematic model of the datasets README exactly (the rear-axle centre moves on a
    circular arc, the laser frame is rigidly attached at (a, b)), with the odometry
    ``(v_e, steer)`` held constant from each sample to the next (before the first
    sample: the first sample). ``vehicle`` holds L, H, a, b (default: the car park's).
    """
    p = dict(VEHICLE if vehicle is None else vehicle)
    L, H, a, b = p["L"], p["H"], p["a"], p["b"]
    times = np.asarray(times, dtype=np.float64)
    order = np.argsort(times, kind="stable")
    out = np.zeros((times.shape[0], 3))
    xa, ya = -a, -b  # rear-axle centre when the laser frame is at the origin, heading 0
    phi = 0.0
    t_cur = float(t_start)
    k = max(int(np.searchsorted(t_odo, t_cur, side="right")) - 1, 0)
    for qi in order:
        tq = float(times[qi])
        while t_cur < tq:
            t_next = float(t_odo[k + 1]) if k + 1 < t_odo.shape[0] else np.inf
            tb = min(tq, t_next) if t_next > t_cur else tq
            h = tb - t_cur
            tan_a = np.tan(steer[k])
            vc = v_e[k] / (1.0 - tan_a * H / L)
            w = vc / L * tan_a
            if abs(w * h) > 1e-9:
                xa += vc / w * (np.sin(phi + w * h) - np.sin(phi))
                ya += vc / w * (np.cos(phi) - np.cos(phi + w * h))
            else:
                xa += vc * h * np.cos(phi + 0.5 * w * h)
                ya += vc * h * np.sin(phi + 0.5 * w * h)
            phi += w * h
            t_cur = tb
            if t_cur >= t_next:
                k += 1
        c, s_ = np.cos(phi), np.sin(phi)
        out[qi] = (xa + c * a - s_ * b, ya + s_ * a + c * b, phi)
    return out


def dead_reckon(
    t_odo: np.ndarray, v_e: np.ndarray, steer: np.ndarray, t_start: float, t_end: float, vehicle: Optional[dict] = None
) -> np.ndarray:
    """Pose (x, y, phi) at ``t_end`` of the laser frame, from the origin at ``t_start``
    (see :func:`dead_reckon_track`). Used to fix the initial heading from the GPS track."""
    return dead_reckon_track(t_odo, v_e, steer, t_start, np.array([t_end]), vehicle)[0]


def track_rotation(d: np.ndarray, g: np.ndarray) -> float:
    """The rotation [rad] about the origin that best maps the displacements ``d`` (n, 2)
    onto ``g`` (n, 2) in least squares: ``atan2(sum d x g, sum d . g)``."""
    return float(np.arctan2(np.sum(d[:, 0] * g[:, 1] - d[:, 1] * g[:, 0]), np.sum(d * g)))


def heading_from_track(
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    duration_s: float,
    odometry: Optional[tuple] = None,
    vehicle: Optional[dict] = None,
    min_displacement: float = 0.1,
    fit: bool = False,
) -> float:
    """Initial heading [rad] at ``t[0]`` from the GPS track over the first ``duration_s``.

    Uses the displacement from the first fix to the last fix within the window.
    Without ``odometry`` the result is the chord direction ``atan2(dy, dx)``. With
    ``odometry = (t_odo, v_e, steer)`` the chord is compared with the dead-reckoned
    displacement over the same interval started at heading 0
    (:func:`dead_reckon`): heading = chord angle - dead-reckoned angle. This removes
    both the turn during the window and the laser frame's side-slip (the laser sits
    a = 3.78 m ahead of the rear axle, so while steering it does not move along its
    heading: about 22 deg at the car park's start).

    ``fit`` (needs ``odometry``): instead of the last fix alone, every fix in the window:
    the rotation about the first fix that best maps the dead-reckoned track (started at
    heading 0) onto the GPS track in least squares, ``atan2(sum d x g, sum d . g)`` with
    ``d``, ``g`` the dead-reckoned and GPS displacements from the first fix. With n fixes
    the GPS noise enters about sqrt(n) times less than through one chord.
    """
    sel = np.nonzero(t - t[0] <= duration_s + WINDOW_TOL_S)[0]
    if fit:
        if odometry is None:
            raise ValueError("heading_from_track: fit=True needs the odometry")
        g = np.stack([x[sel] - x[0], y[sel] - y[0]], axis=1)
        moved = float(np.hypot(*g[-1]))
        if sel.shape[0] < 2 or moved < min_displacement:
            raise DataError(
                f"{DATASET}: file '{DATA_FILE}' fields 'GPSLon'/'GPSLat': the GPS track moves "
                f"{moved:.3f} m over the first {duration_s} s ({sel.shape[0]} fixes), too little to "
                f"fix the initial heading; set data.initial_heading_deg or a longer data.heading_from_gps_s"
            )
        return track_rotation(dead_reckon_track(*odometry, float(t[0]), t[sel], vehicle)[:, :2], g)
    j = int(sel[-1])
    d = np.hypot(x[j] - x[0], y[j] - y[0])
    if j == 0 or d < min_displacement:
        raise DataError(
            f"{DATASET}: file '{DATA_FILE}' fields 'GPSLon'/'GPSLat': the GPS track moves {d:.3f} m over "
            f"the first {duration_s} s (rows 0..{j}), too little to fix the initial heading; set "
            f"data.initial_heading_deg or a longer data.heading_from_gps_s"
        )
    chord = float(np.arctan2(y[j] - y[0], x[j] - x[0]))
    if odometry is None:
        return chord
    dr = dead_reckon(*odometry, float(t[0]), float(t[j]), vehicle)
    if np.hypot(dr[0], dr[1]) < min_displacement:
        raise DataError(
            f"{DATASET}: file '{DATA_FILE}' fields 'Velocity'/'Steering': the odometry moves "
            f"{np.hypot(dr[0], dr[1]):.3f} m over the GPS heading window (GPS rows 0..{j}), too little "
            f"to fix the initial heading; set data.initial_heading_deg or heading_method='chord'"
        )
    return float(np.arctan2(np.sin(chord - np.arctan2(dr[1], dr[0])), np.cos(chord - np.arctan2(dr[1], dr[0]))))


def load_carpark(
    max_time_s: Optional[float] = None,
    initial_heading_deg: Optional[float] = None,
    heading_from_gps_s: float = 1.0,
    pole_radius_m: float = 0.0,
    min_intensity: float = 1,
    range_min: float = 1.0,
    range_max: float = 30.0,
    range_jump: float = 0.5,
    heading_method: str = "odometry",
    laser_time_offset_s: float = 0.0,
) -> Sequence:
    """Load the car park log as a :class:`Sequence` (see the module docstring).

    Args:
        max_time_s: keep events with ``t - t_first <= max_time_s`` (None = all).
        initial_heading_deg: initial heading; None = from the GPS track over the first
            ``heading_from_gps_s`` seconds (see ``heading_method``).
        heading_method: ``"odometry"`` (default): chord of the GPS track minus the
            dead-reckoned chord over the same window, i.e. the laser frame's true heading
            (about -127.5 deg on the real log); ``"fit"``: the least-squares rotation of the
            dead-reckoned track onto every GPS fix in the window; ``"chord"``: the plain
            ``atan2`` of the GPS displacement (about -100 deg on the real log, biased by the
            turn and the laser frame's side-slip). See :func:`heading_from_track`.
        pole_radius_m, min_intensity, range_min, range_max, range_jump: beacon extraction,
            see :func:`extract_beacons`.
        laser_time_offset_s: added to every ``TimeLaser`` stamp before the events are merged
            (the laser's latency against the odometry and GPS clocks; negative: a scan was taken
            before its stamp). The cut by ``max_time_s`` and the frames at or before ``t0``
            follow the shifted times.
    """
    mat, _ = paths.load_mat(DATASET, DATA_FILE)
    f = DATA_FILE
    t_vs = paths.mat_var(mat, "Time_VS", DATASET, f, vector=True)
    vel = paths.mat_var(mat, "Velocity", DATASET, f, vector=True)
    steer = paths.mat_var(mat, "Steering", DATASET, f, vector=True)
    paths.check_lengths(DATASET, f, Time_VS=t_vs, Velocity=vel, Steering=steer)
    t_l = paths.mat_var(mat, "TimeLaser", DATASET, f, vector=True)
    laser = paths.mat_var(mat, "Laser", DATASET, f, shape=(None, None))
    inten = paths.mat_var(mat, "Intensity", DATASET, f, shape=(None, None))
    if laser.shape[0] != t_l.shape[0]:
        raise DataError(
            f"{DATASET}: file '{f}' field 'Laser' has shape {laser.shape}, expected "
            f"({t_l.shape[0]}, {NUM_BEAMS}) to match 'TimeLaser'"
        )
    if laser.shape[1] != NUM_BEAMS:
        raise DataError(f"{DATASET}: file '{f}' field 'Laser' has shape {laser.shape}, expected (N, {NUM_BEAMS}) beams")
    if inten.shape != laser.shape:
        raise DataError(
            f"{DATASET}: file '{f}' field 'Intensity' has shape {inten.shape}, expected {laser.shape} like 'Laser'"
        )
    t_g = paths.mat_var(mat, "TimeGPS", DATASET, f, vector=True)
    gx = paths.mat_var(mat, "GPSLon", DATASET, f, vector=True)
    gy = paths.mat_var(mat, "GPSLat", DATASET, f, vector=True)
    paths.check_lengths(DATASET, f, TimeGPS=t_g, GPSLon=gx, GPSLat=gy)
    for name, a in (
        ("Time_VS", t_vs),
        ("Velocity", vel),
        ("Steering", steer),
        ("TimeLaser", t_l),
        ("Laser", laser),
        ("Intensity", inten),
        ("TimeGPS", t_g),
        ("GPSLon", gx),
        ("GPSLat", gy),
    ):
        paths.check_finite(a, DATASET, f, name)
    for name, a in (("Time_VS", t_vs), ("TimeLaser", t_l), ("TimeGPS", t_g)):
        paths.check_increasing(a, DATASET, f, name, strict=True)
    if not np.isfinite(laser_time_offset_s):
        raise DataError(f"{DATASET}: data.laser_time_offset_s must be finite seconds, got {laser_time_offset_s!r}")
    t_l = t_l + float(laser_time_offset_s)

    bmat, _ = paths.load_mat(DATASET, BEACON_FILE)
    beacons = paths.mat_var(bmat, "estbeac", DATASET, BEACON_FILE, shape=(None, 2))
    paths.check_finite(beacons, DATASET, BEACON_FILE, "estbeac")

    report: dict = {}
    nonempty = [a for a in (t_vs, t_l, t_g) if a.size]
    if not nonempty:
        raise DataError(f"{DATASET}: file '{f}' has no events (Time_VS, TimeLaser and TimeGPS are empty)")
    t_first = float(min(a[0] for a in nonempty))
    if max_time_s is not None:
        t_end = t_first + float(max_time_s)
        for name, t in (("odometry", t_vs), ("frames", t_l), ("gps", t_g)):
            report[f"{name}_after_max_time"] = int(np.count_nonzero(t > t_end))
        ko, kl, kg = t_vs <= t_end, t_l <= t_end, t_g <= t_end
        t_vs, vel, steer = t_vs[ko], vel[ko], steer[ko]
        t_l, laser, inten = t_l[kl], laser[kl], inten[kl]
        t_g, gx, gy = t_g[kg], gx[kg], gy[kg]
    if t_g.size == 0:
        raise DataError(
            f"{DATASET}: file '{f}' field 'TimeGPS': no GPS fix"
            f"{'' if max_time_s is None else f' within max_time_s={max_time_s}'}; "
            f"the initial pose needs the first fix"
        )
    if t_vs.size == 0:
        raise DataError(
            f"{DATASET}: file '{f}' field 'Time_VS': no odometry"
            f"{'' if max_time_s is None else f' within max_time_s={max_time_s}'}"
        )

    t0 = float(t_g[0])
    if initial_heading_deg is not None:
        phi0 = float(np.deg2rad(initial_heading_deg))
        heading_src = "config"
    else:
        if heading_method not in CARPARK_HEADING_METHODS:
            raise ValueError(
                f"heading_method must be one of {', '.join(CARPARK_HEADING_METHODS)}, got {heading_method!r}"
            )
        odo = None if heading_method == "chord" else (t_vs, vel, steer)
        phi0 = heading_from_track(t_g, gx, gy, heading_from_gps_s, odo, fit=heading_method == "fit")
        heading_src = f"gps_track_{heading_from_gps_s}s_{heading_method}"
    pose0 = np.array([gx[0], gy[0], phi0])

    stats: dict = {}
    frames = [
        extract_beacons(laser[i], inten[i], min_intensity, range_min, range_max, pole_radius_m, range_jump, stats)
        for i in range(t_l.shape[0])
    ]
    n_det = [fr.shape[0] for fr in frames]

    # GPS fixes after t0 become steps carrying the truth (the first fix is pose0)
    steps, info = merge_events(t_vs, np.stack([vel, steer], axis=1), t_l, frames, extra_t=t_g, t0=t0)
    validate_steps(steps, where=DATASET)
    T = steps.num_steps
    pose = np.zeros((T, 3))
    pose_mask = np.zeros(T, dtype=bool)
    after = t_g > t0
    k = info["extra_step"][after]
    pose[k, 0], pose[k, 1] = gx[after], gy[after]
    pose_mask[k] = True
    truth = GroundTruth(
        pose=pose,
        pose_mask=pose_mask,
        heading_mask=np.zeros(T, dtype=bool),
        landmarks=beacons,
        landmark_ids=np.arange(beacons.shape[0]),
    )

    report.update(
        {
            "frames": int(t_l.shape[0]),
            "frames_without_detections": int(sum(n == 0 for n in n_det)),
            "detections": int(stats.get("detections", 0)),
            "detections_per_frame": float(np.mean(n_det)) if n_det else 0.0,
            "high_intensity_runs": int(stats.get("runs", 0)),
            "runs_split": int(stats.get("runs_split", 0)),
            "detections_dropped_by_range": int(stats.get("dropped_by_range", 0)),
            "odometry_samples": int(t_vs.shape[0]),
            "gps_fixes": int(t_g.shape[0]),
            "gps_truth_steps": int(np.count_nonzero(pose_mask)),
            "events_before_t0": int(np.count_nonzero(t_vs < t0) + np.count_nonzero(t_l < t0)),
            "frames_at_or_before_t0_dropped": int(np.count_nonzero(t_l <= t0)),
            "steps": int(T),
        }
    )
    meta = dict(VEHICLE)
    meta.update(
        {
            "bearing_offset_deg": 90.0,
            "t0": t0,
            "t_first": t_first,
            "t0_source": "first GPS fix",
            "laser_time_offset_s": float(laser_time_offset_s),
            "initial_heading_source": heading_src,
            "initial_heading_deg": float(np.rad2deg(phi0)),
            "files": [str(paths.dataset_dir(DATASET) / DATA_FILE), str(paths.dataset_dir(DATASET) / BEACON_FILE)],
            "extraction": {
                "min_intensity": min_intensity,
                "range_min": range_min,
                "range_max": range_max,
                "pole_radius": pole_radius_m,
                "range_jump": range_jump,
            },
            "gps_step": info["extra_step"][after],
            "frame_step": info["frame_step"],
        }
    )
    return Sequence(name=DATASET, steps=steps, pose0=pose0, control="ackermann", truth=truth, report=report, meta=meta)
