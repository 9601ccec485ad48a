"""UTIAS MRCLAM: one robot of one dataset, spec ``utias/MRCLAM_DatasetK/RobotN``.

Files (under ``$DSLAM_DATA/utias/MRCLAM_DatasetK/``): ``Barcodes.dat``,
``Landmark_Groundtruth.dat``, ``RobotN_Odometry.dat``, ``RobotN_Measurement.dat``,
``RobotN_Groundtruth.dat`` (``#`` comment lines; see the datasets README).

Stream built by :func:`load_utias` (control ``"unicycle"``, ``u = (v, omega)``):

* Time grid: the odometry rows lie on an exact 0.02 s grid from t = 0, printed with
  5 significant digits (0.1 s resolution after 1000 s). Row i is taken to be at
  ``t = 0.02 * i`` after checking that the printed time agrees within its printing
  precision (half a unit of the 5th significant digit); a disagreement is a
  DataError naming the row.
* Raw files, as the publisher distributes them: the odometry's first time is not 0
  (absolute Unix times, irregular rows, full precision). Then every file's times are
  taken relative to the first odometry row, and the commands are held from row to
  row and sampled on the 0.02 s grid (:func:`resample_raw_odometry`); the report
  gives the origin (``odometry_raw_origin_s``) and the median row interval.
* Ground truth (Vicon): on the same grid; checked the same way row by row. If it is
  not (a gap, a late start), its rows are snapped to the grid when each can take a grid
  time within its printed precision, in order (rows printed alike after 1000 s take
  consecutive grid times, so a gap among them is placed at their end: within 0.1 s),
  else linearly interpolated onto the grid (heading unwrapped); the report says which
  (``groundtruth_on_grid``).
  ``pose0`` is the first ground-truth pose; ``t0`` its grid time.
* Measurements: time snapped to the grid; barcode -> subject via ``Barcodes.dat``;
  robot barcodes (subjects 1-5), barcodes not in ``Barcodes.dat`` and times outside
  the odometry span (or at/before ``t0``, where no update can happen) are dropped and
  counted. ``z_id`` = landmark subject number (6..20 in Dataset1). All rows at one
  grid time form one frame (M = largest frame). Rows that exactly repeat another row
  of the same frame (same time, barcode, range, bearing) are dropped and counted
  (``duplicate_rows_dropped``); repeats of an earlier (barcode, range, bearing) within
  2 s at a *different* time are counted (``repeated_measurements_2s``) and kept, unless
  ``drop_repeats_s`` is given: then a row repeating an earlier one (kept or not) within
  that many seconds is dropped (``repeated_measurements_dropped``). Such a repeat is a
  stale reading: while the robot moves, the true range and bearing change.
* Landmark truth from ``Landmark_Groundtruth.dat`` (ids = subject). Swapped subjects are
  detected, not assumed (:func:`detect_landmark_swaps`): with robot ground truth, each
  landmark's sightings are placed in the room from the true poses, and a subject whose listed
  position is far from its sightings while another's listed position is at them takes that
  position (Dataset1: subjects 11 and 17; report ``landmark_swap_fixed``). Without robot truth
  no check can be made (``landmark_swap_check``: ``"no robot ground truth"``); the map metrics
  match by position, so a swap does not change them.
* Optional files: without ``RobotN_Groundtruth.dat`` (MRCLAM Datasets 3 and 4, a new robot)
  the sequence has no pose truth (``truth.pose_mask`` all False, report
  ``groundtruth: "absent"``), starts at the first odometry row (``t0 = 0``) at the origin
  (``pose0 = 0``: the start pose defines the frame). Without ``Landmark_Groundtruth.dat`` the
  landmark truth is empty. Barcodes, odometry and measurements are always required.
* ``odom_scale = (kv, kw)`` multiplies the recorded commands and ``odom_shift_s`` moves them
  later by that many seconds (whole 0.02 s grid steps; the first / last command is held at
  the ends): synthetic calibration errors for tests, defaults (1, 1) and 0 leave the data
  unchanged.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import numpy as np

from dslam.data import paths
from dslam.data.stream import DataError, GroundTruth, Sequence, merge_events, validate_steps

DATASET = "utias"
GRID_DT = 0.02
#: Subjects that are robots (their barcodes are not landmarks).
ROBOT_SUBJECTS = (1, 2, 3, 4, 5)
#: Landmark swap detection: a listed position this far [m] from the median of its sightings is
#: suspect, and is swapped with another subject's if each lies within SWAP_NEAR_M of the other's sightings.
SWAP_FAR_M = 1.0
SWAP_NEAR_M = 0.5
#: Fewest sightings of a subject for the check.
SWAP_MIN_SIGHTINGS = 20
SPEC_RE = re.compile(r"^utias/(MRCLAM_Dataset\d+)/Robot(\d+)$")
#: Window [s] for counting repeats of an earlier (barcode, range, bearing).
REPEAT_WINDOW_S = 2.0
#: Significant digits of the printed time columns.
TIME_SIG_DIGITS = 5


def parse_spec(spec: str) -> tuple[str, int]:
    """``'utias/MRCLAM_DatasetK/RobotN'`` -> (``'MRCLAM_DatasetK'``, N); DataError otherwise."""
    m = SPEC_RE.match(spec.strip().rstrip("/"))
    if not m:
        raise DataError(
            f"{DATASET}: malformed spec {spec!r}; expected 'utias/MRCLAM_DatasetK/RobotN' "
            f"(e.g. 'utias/MRCLAM_Dataset1/Robot1')"
        )
    return m.group(1), int(m.group(2))


def _available(folder: Path) -> str:
    if not folder.is_dir():
        root = paths.data_root() / DATASET
        have = sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
        return f"datasets present under {root.resolve()}: {have}"
    robots = sorted({m.group(1) for p in folder.iterdir() for m in [re.match(r"^(Robot\d+)_\w+\.dat$", p.name)] if m})
    return f"robots present in {folder.resolve()}: {robots}"


def read_table(dataset: str, relpath: str, ncols: int, names: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Read a whitespace table with ``#`` comments -> (rows (N, ncols), 1-based file line of each row).

    DataError (naming file, field and line) for a missing file, a wrong column count,
    a non-numeric entry, NaN or inf.
    """
    lines = paths.read_text(dataset, relpath).splitlines()
    idx = [i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    line_no = np.asarray(idx, dtype=np.int64) + 1
    if not idx:
        return np.zeros((0, ncols)), line_no
    data = [lines[i].split("#", 1)[0] for i in idx]
    try:
        arr = np.loadtxt(data, dtype=np.float64, ndmin=2)
    except ValueError:
        arr = None
    if arr is None or arr.shape[1] != ncols:
        for j, s in enumerate(data):
            parts = s.split()
            if len(parts) != ncols:
                raise DataError(
                    f"{dataset}: file '{relpath}' line {line_no[j]}: {len(parts)} columns, expected "
                    f"{ncols} ({', '.join(names)}): {s.strip()!r}"
                )
            for name, p in zip(names, parts):
                try:
                    float(p)
                except ValueError:
                    raise DataError(
                        f"{dataset}: file '{relpath}' line {line_no[j]} field '{name}': not a number ({p!r})"
                    ) from None
        raise DataError(f"{dataset}: file '{relpath}': cannot parse as a {ncols}-column table")
    bad = ~np.isfinite(arr)
    if bad.any():
        j, c = map(int, np.argwhere(bad)[0])
        raise DataError(
            f"{dataset}: file '{relpath}' line {line_no[j]} field '{names[c]}': NaN or inf ({data[j].strip()!r})"
        )
    return arr, line_no


def time_tolerance(t: np.ndarray, sig: int = TIME_SIG_DIGITS) -> np.ndarray:
    """Half a unit of the last printed digit of times printed with ``sig`` significant digits."""
    a = np.abs(np.asarray(t, dtype=np.float64))
    mag = np.floor(np.log10(np.where(a > 0, a, 1.0)))
    tol = 0.5 * 10.0 ** (mag - (sig - 1))
    return np.where(a > 0, tol, 0.0) * (1 + 1e-6) + 1e-9


def check_grid(t: np.ndarray, lines: np.ndarray, relpath: str, field: str = "time") -> None:
    """DataError unless row i's printed time equals 0.02 * i within its printing precision."""
    grid = GRID_DT * np.arange(t.shape[0])
    bad = np.nonzero(np.abs(t - grid) > time_tolerance(t))[0]
    if bad.size:
        i = int(bad[0])
        raise DataError(
            f"{DATASET}: file '{relpath}' line {lines[i]} (row {i}) field '{field}': time {float(t[i])!r} "
            f"is not on the {GRID_DT} s grid (expected {grid[i]:.5g} for row {i} within "
            f"{time_tolerance(t[i : i + 1])[0]:.2g} s); the rows must be one every {GRID_DT} s from 0"
        )


#: Timing tolerance [s] for full-precision (raw, absolute) timestamps; the raw files print milliseconds.
RAW_TIME_TOL_S = 1e-6


def resample_raw_odometry(odo: np.ndarray, folder: str, relpath: str, lines=None) -> tuple[np.ndarray, float]:
    """Raw odometry rows (time, v, omega) at irregular absolute times -> ``(u (n, 2), origin)``.

    The commands are held from each row to the next (zero-order hold, as commands are)
    and sampled on the grid ``origin + 0.02 i``, ``origin`` = the first row's time, up to
    the last row's time. DataError if the times go backwards.
    """
    t = odo[:, 0]
    paths.check_increasing(t, folder, relpath, "time", strict=False, lines=lines)
    rel = t - t[0]
    n = int(np.floor(rel[-1] / GRID_DT + 1e-9)) + 1
    g = GRID_DT * np.arange(n)
    # the last row at or before each grid time (1 us of slack for the rounding of t - t[0])
    j = np.searchsorted(rel, g + RAW_TIME_TOL_S, side="right") - 1
    return odo[j, 1:3], float(t[0])


def _groundtruth_on_grid(
    gt: np.ndarray, lines: np.ndarray, relpath: str, n_grid: int, report: dict, raw: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth -> (poses (n_grid, 3), mask (n_grid,)) on the odometry grid.

    ``raw``: the times are full-precision (relative to the odometry's origin), so a row
    counts as on the grid only within :data:`RAW_TIME_TOL_S`, not within a 5-digit print."""
    t = gt[:, 0]
    tol = (lambda x: np.full(np.shape(x), RAW_TIME_TOL_S)) if raw else time_tolerance  # noqa: E731
    pose = np.zeros((n_grid, 3))
    mask = np.zeros(n_grid, dtype=bool)
    grid = GRID_DT * np.arange(gt.shape[0])
    if np.all(np.abs(t - grid) <= tol(t)):  # row i at 0.02 i (the README's case)
        n = min(n_grid, gt.shape[0])
        pose[:n], mask[:n] = gt[:n, 1:4], True
        report["groundtruth_on_grid"] = 1
        report["groundtruth_rows_outside_odometry"] = int(gt.shape[0] - n)
        return pose, mask
    paths.check_increasing(t, DATASET, relpath, "time", strict=False, lines=lines)
    # rows on the grid with gaps: each row takes the first grid index after the previous row's that its
    # printed time allows. After 1000 s several rows print alike (0.1 s); they take consecutive indices,
    # so a gap among them is placed after them, within the printing precision. The rows before the
    # first row whose index is forced take the last indices they allow instead: a late start's missing
    # rows are the first ones of their printed time.
    lo = np.ceil((t - tol(t)) / GRID_DT - 1e-9).astype(np.int64)
    hi = np.floor((t + tol(t)) / GRID_DT + 1e-9).astype(np.int64)
    k = np.arange(t.shape[0])
    idx = k + np.maximum.accumulate(lo - k)  # idx[i] = max(lo[i], idx[i-1] + 1)
    if np.all(idx <= hi):  # then late >= idx >= lo as well
        late = k + np.minimum.accumulate((hi - k)[::-1])[::-1]  # late[i] = min(hi[i], late[i+1] - 1)
        forced = np.nonzero(idx == late)[0]
        head = forced[0] if forced.size else 0
        idx[:head] = late[:head]
        ok = (idx >= 0) & (idx < n_grid)
        pose[idx[ok]], mask[idx[ok]] = gt[ok, 1:4], True
        report["groundtruth_on_grid"] = 2
        report["groundtruth_rows_outside_odometry"] = int(np.count_nonzero(~ok))
        return pose, mask
    # off the grid: interpolate (heading unwrapped) inside the ground truth's span
    u, first = np.unique(t, return_index=True)
    th = np.unwrap(gt[first, 3])
    g = GRID_DT * np.arange(n_grid)
    inside = (g >= u[0]) & (g <= u[-1])
    pose[inside, 0] = np.interp(g[inside], u, gt[first, 1])
    pose[inside, 1] = np.interp(g[inside], u, gt[first, 2])
    pose[inside, 2] = np.angle(np.exp(1j * np.interp(g[inside], u, th)))
    mask[inside] = True
    report["groundtruth_on_grid"] = 0
    report["groundtruth_rows_outside_odometry"] = int(np.count_nonzero((t < 0) | (t > g[-1])))
    return pose, mask


def sighting_positions(pose: np.ndarray, mask: np.ndarray, mi: np.ndarray, meas: np.ndarray) -> np.ndarray:
    """(K, 2) world positions of measurements ``meas`` (K, 4: time, barcode, range, bearing) at grid
    indices ``mi`` (K,) from the true poses ``pose`` (n, 3) with ``mask`` (n,); NaN without a pose."""
    out = np.full((mi.shape[0], 2), np.nan)
    ok = (mi >= 0) & (mi < pose.shape[0])
    ok[ok] = mask[mi[ok]]
    p = pose[mi[ok]]
    a = p[:, 2] + meas[ok, 3]
    out[ok] = p[:, :2] + meas[ok, 2:3] * np.stack([np.cos(a), np.sin(a)], axis=1)
    return out


def detect_landmark_swaps(subj_lm: np.ndarray, lm_xy: np.ndarray, sight_subj: np.ndarray, sight_xy: np.ndarray) -> list:
    """Pairs ``(a, b)`` of landmark subjects whose listed positions are swapped.

    ``subj_lm`` (L,), ``lm_xy`` (L, 2): the landmark file; ``sight_subj`` (K,), ``sight_xy`` (K, 2):
    each sighting's subject and world position (NaN rows ignored). A subject with at least
    :data:`SWAP_MIN_SIGHTINGS` sightings whose median lies more than :data:`SWAP_FAR_M` from its
    listed position is suspect; two suspects ``a``, ``b`` are a swap when each one's median lies
    within :data:`SWAP_NEAR_M` of the other's listed position."""
    med = {}
    for s in subj_lm:
        xy = sight_xy[(sight_subj == s) & np.isfinite(sight_xy[:, 0])]
        if xy.shape[0] >= SWAP_MIN_SIGHTINGS:
            med[int(s)] = np.median(xy, axis=0)
    pos = {int(s): lm_xy[i] for i, s in enumerate(subj_lm)}
    bad = [s for s in med if np.linalg.norm(med[s] - pos[s]) > SWAP_FAR_M]
    pairs, used = [], set()
    for a in bad:
        for b in bad:
            if (
                a < b
                and a not in used
                and b not in used
                and np.linalg.norm(med[a] - pos[b]) <= SWAP_NEAR_M
                and np.linalg.norm(med[b] - pos[a]) <= SWAP_NEAR_M
            ):
                pairs.append((a, b))
                used.update((a, b))
    return pairs


def modify_commands(u: np.ndarray, scale=(1.0, 1.0), shift_s: float = 0.0, where: str = "") -> np.ndarray:
    """Commands ``u`` (n, 2) on the 0.02 s grid scaled by ``scale`` (kv, kw) and moved ``shift_s``
    seconds later (a whole number of grid steps, DataError otherwise; ends hold the first / last row)."""
    n = int(np.round(shift_s / GRID_DT))
    if abs(shift_s / GRID_DT - n) > 1e-6:
        raise DataError(
            f"{where}: data.odom_shift_s = {shift_s} is not a whole number of odometry grid steps "
            f"({GRID_DT} s); use a multiple of {GRID_DT} s (e.g. {n * GRID_DT:.2f})"
        )
    out = u * np.asarray(scale, np.float64)[None, :]
    if n != 0 and u.shape[0]:
        idx = np.clip(np.arange(u.shape[0]) - n, 0, u.shape[0] - 1)
        out = out[idx]
    return out


def load_utias(
    spec: str = "utias/MRCLAM_Dataset1/Robot1",
    max_time_s: Optional[float] = None,
    drop_repeats_s: Optional[float] = None,
    camera_time_offset_s: float = 0.0,
    odom_scale=(1.0, 1.0),
    odom_shift_s: float = 0.0,
) -> Sequence:
    """Load one MRCLAM robot as a :class:`Sequence` (see the module docstring).

    ``max_time_s`` keeps grid times ``t - t_first <= max_time_s`` with ``t_first = 0``
    (the odometry's first row). ``drop_repeats_s``: drop rows that exactly repeat an
    earlier (barcode, range, bearing) within this many seconds (None: keep them).
    ``camera_time_offset_s``: a whole number of grid steps (DataError otherwise) that moves every
    measurement from the step it is put in as logged, before the drops by time (at or before t0,
    outside the odometry, after ``max_time_s``); 0 keeps the stamps as logged.
    ``odom_scale``, ``odom_shift_s``: see the module docstring (defaults: unchanged).
    """
    if drop_repeats_s is not None and not drop_repeats_s > 0:
        raise DataError(f"{spec}: drop_repeats_s must be > 0 seconds (or None to keep repeats), got {drop_repeats_s!r}")
    if not np.isfinite(camera_time_offset_s):
        raise DataError(
            f"{spec}: data.camera_time_offset_s must be a finite number of seconds, got {camera_time_offset_s!r}"
        )
    shift = int(np.round(camera_time_offset_s / GRID_DT))
    if abs(camera_time_offset_s / GRID_DT - shift) > 1e-6:
        raise DataError(
            f"{spec}: data.camera_time_offset_s = {camera_time_offset_s} is not a whole number of "
            f"odometry grid steps ({GRID_DT} s): the resampled files' stamps sit on that grid, so a fraction of "
            f"a step would round some readings one way and some the other (the offset moves every "
            f"reading by whole steps, raw files' too); use a multiple of {GRID_DT} s "
            f"(e.g. {shift * GRID_DT:.2f} or {(shift + np.sign(camera_time_offset_s / GRID_DT - shift)) * GRID_DT:.2f})"
        )
    ds, robot = parse_spec(spec)
    folder = f"{DATASET}/{ds}"
    rn = f"Robot{robot}"
    base = paths.dataset_dir(folder)
    has_gt = (base / f"{rn}_Groundtruth.dat").is_file() or not base.is_dir()
    has_lmk = (base / "Landmark_Groundtruth.dat").is_file()
    for suffix in ("Odometry", "Measurement") + (("Groundtruth",) if has_gt else ()):
        if not (base / f"{rn}_{suffix}.dat").is_file():
            try:
                paths.require_file(folder, f"{rn}_{suffix}.dat")
            except DataError as e:
                raise DataError(f"{e} {_available(base)}") from None

    bar, bar_ln = read_table(folder, "Barcodes.dat", 2, ("subject", "barcode"))
    if has_lmk:
        lmk, lmk_ln = read_table(folder, "Landmark_Groundtruth.dat", 5, ("subject", "x", "y", "x_std", "y_std"))
    else:
        lmk = np.zeros((0, 5))
    odo, odo_ln = read_table(folder, f"{rn}_Odometry.dat", 3, ("time", "v", "omega"))
    meas, meas_ln = read_table(folder, f"{rn}_Measurement.dat", 4, ("time", "barcode", "range", "bearing"))
    if has_gt:
        gt, gt_ln = read_table(folder, f"{rn}_Groundtruth.dat", 4, ("time", "x", "y", "theta"))
    else:
        gt, gt_ln = np.zeros((0, 4)), np.zeros(0, np.int64)
    checks = [(bar, "Barcodes.dat"), (odo, f"{rn}_Odometry.dat")]
    checks += [(lmk, "Landmark_Groundtruth.dat")] if has_lmk else []
    checks += [(gt, f"{rn}_Groundtruth.dat")] if has_gt else []
    for arr, rel in checks:
        if arr.shape[0] == 0:
            raise DataError(f"{folder}: file '{rel}' has no data rows (an empty sequence)")

    report: dict = {}
    # --- odometry on the grid
    report["odometry_rows"] = int(odo.shape[0])
    raw = abs(odo[0, 0]) > time_tolerance(odo[:1, 0])[0]
    if not raw:  # the README's files: row i at 0.02 i from t = 0, checked
        check_grid(odo[:, 0], odo_ln, f"{rn}_Odometry.dat")
        u_all = odo[:, 1:3]
    else:  # the publisher's raw files: absolute, irregular times
        u_all, origin = resample_raw_odometry(odo, folder, f"{rn}_Odometry.dat", odo_ln)
        meas, gt = meas.copy(), gt.copy()
        meas[:, 0] -= origin
        gt[:, 0] -= origin
        report["odometry_raw_origin_s"] = origin
        report["odometry_raw_median_interval_s"] = float(np.median(np.diff(odo[:, 0]))) if len(odo) > 1 else 0.0
        report["odometry_grid_rows"] = int(u_all.shape[0])
    n_grid = u_all.shape[0]
    grid = GRID_DT * np.arange(n_grid)
    if tuple(odom_scale) != (1.0, 1.0) or odom_shift_s != 0.0:
        u_all = modify_commands(u_all, odom_scale, odom_shift_s, where=spec)
        report["odometry_modified"] = {"scale": [float(x) for x in odom_scale], "shift_s": float(odom_shift_s)}

    # --- ground truth on the grid
    if has_gt:
        gpose, gmask = _groundtruth_on_grid(gt, gt_ln, f"{rn}_Groundtruth.dat", n_grid, report, raw=raw)
    else:  # no robot truth: start at the first odometry row, at the origin
        gpose, gmask = np.zeros((n_grid, 3)), np.zeros(n_grid, dtype=bool)
        report["groundtruth"] = "absent"
    if has_gt and not gmask.any():
        raise DataError(
            f"{folder}: file '{rn}_Groundtruth.dat': no ground-truth pose inside the odometry's "
            f"time span 0..{grid[-1]:.2f} s"
        )
    i0 = int(np.argmax(gmask)) if has_gt else 0
    t0 = float(grid[i0])
    pose0 = gpose[i0].copy()
    report["odometry_rows_before_t0"] = i0  # not steps; the row at t0 is the first control
    n_keep = n_grid
    if max_time_s is not None:
        n_keep = min(n_grid, int(np.floor(max_time_s / GRID_DT + 1e-9)) + 1)
        report["odometry_after_max_time"] = int(n_grid - n_keep)
    if n_keep <= i0 + 1:
        raise DataError(
            f"{folder}: {rn}: no odometry step after t0={t0} s"
            f"{'' if max_time_s is None else f' within max_time_s={max_time_s}'} (an empty sequence)"
        )

    # --- barcodes -> subjects, landmark truth
    bar = bar.astype(np.int64)
    b2s = {int(b): int(s) for s, b in bar}
    subj_lm = lmk[:, 0].astype(np.int64)
    lm_xy = lmk[:, 1:3].copy()
    if np.unique(subj_lm).size != subj_lm.size:
        raise DataError(f"{folder}: file 'Landmark_Groundtruth.dat' field 'subject': a subject is listed twice")

    # --- measurements
    rel_m = f"{rn}_Measurement.dat"
    report["measurement_rows"] = int(meas.shape[0])
    if meas.shape[0]:
        paths.check_increasing(meas[:, 0], folder, rel_m, "time", row_name="row", lines=meas_ln)
    mt = meas[:, 0]
    mi = np.round(mt / GRID_DT).astype(np.int64) + shift  # the offset moves each reading by whole steps
    barcode = meas[:, 1].astype(np.int64)
    if np.any(meas[:, 1] != barcode):
        j = int(np.argmax(meas[:, 1] != barcode))
        raise DataError(f"{folder}: file '{rel_m}' line {meas_ln[j]} field 'barcode': not an integer ({meas[j, 1]})")
    subj = np.array([b2s.get(int(b), -1) for b in barcode], dtype=np.int64)
    is_robot = np.isin(subj, ROBOT_SUBJECTS)
    unknown = subj < 0
    outside = (mi < 0) | (mi >= n_grid)
    early = ~outside & (mi <= i0)
    late = ~outside & (mi >= n_keep)
    keep = ~is_robot & ~unknown & ~outside & ~early & ~late
    report["measurements_robot_dropped"] = int(np.count_nonzero(is_robot))
    report["measurements_unknown_barcode_dropped"] = int(np.count_nonzero(unknown))
    report["measurements_outside_odometry_dropped"] = int(np.count_nonzero(outside & ~is_robot & ~unknown))
    report["measurements_at_or_before_t0_dropped"] = int(np.count_nonzero(early & ~is_robot & ~unknown))
    if max_time_s is not None:
        report["measurements_after_max_time"] = int(np.count_nonzero(late & ~is_robot & ~unknown))
    report["measurements_no_landmark_truth"] = (
        int(np.count_nonzero(keep & ~np.isin(subj, subj_lm))) if has_lmk else None
    )
    # landmark subjects swapped in the file: detected from the sightings placed by the robot truth
    if has_gt and has_lmk:
        sxy = sighting_positions(gpose, gmask, mi, meas)
        sk = keep & np.isin(subj, subj_lm)
        swaps = detect_landmark_swaps(subj_lm, lm_xy, subj[sk], sxy[sk])
        for a, b in swaps:
            ia, ib = int(np.nonzero(subj_lm == a)[0][0]), int(np.nonzero(subj_lm == b)[0][0])
            lm_xy[[ia, ib]] = lm_xy[[ib, ia]]
        if swaps:
            report["landmark_swap_fixed"] = [int(x) for ab in swaps for x in ab]
        report["landmark_swap_check"] = "checked against the sightings"
    else:
        report["landmark_swap_check"] = "no robot ground truth" if has_lmk else "no landmark truth"
    report["measurement_times_coarse"] = int(np.count_nonzero(keep & (mt >= 1000.0)))
    # exact duplicates within a frame (dropped) and repeats of an earlier reading (kept)
    key = np.stack([mi, barcode, np.round(meas[:, 2] * 1e6), np.round(meas[:, 3] * 1e6)], axis=1)
    kk = np.nonzero(keep)[0]
    _, first = np.unique(key[kk], axis=0, return_index=True)
    dup = np.ones(kk.size, dtype=bool)
    dup[first] = False
    keep[kk[dup]] = False
    report["duplicate_rows_dropped"] = int(dup.sum())
    kk = np.nonzero(keep)[0]
    last_seen: dict = {}
    n_rep = 0
    stale = np.zeros(keep.shape, dtype=bool)
    for j in kk:
        k2 = (int(barcode[j]), int(key[j, 2]), int(key[j, 3]))
        tj = mi[j] * GRID_DT
        if k2 in last_seen:
            gap = tj - last_seen[k2]
            n_rep += gap <= REPEAT_WINDOW_S + 1e-9
            stale[j] = drop_repeats_s is not None and gap <= drop_repeats_s + 1e-9
        last_seen[k2] = tj
    report["repeated_measurements_2s"] = int(n_rep)
    if drop_repeats_s is not None:
        keep &= ~stale
        report["repeated_measurements_dropped"] = int(stale.sum())

    # frames: one per grid index with kept measurements
    kk = np.nonzero(keep)[0]
    fidx, inv = np.unique(mi[kk], return_inverse=True)
    frames = [[] for _ in fidx]
    ids = [[] for _ in fidx]
    for j, f in zip(kk, inv):
        frames[f].append(meas[j, 2:4])
        ids[f].append(subj[j])
    frames = [np.asarray(f).reshape(-1, 2) for f in frames]
    ids = [np.asarray(i, dtype=np.int32) for i in ids]

    steps, info = merge_events(grid[:n_keep], u_all[:n_keep], grid[fidx], frames, ids, t0=t0)
    validate_steps(steps, where=spec)
    # step k ends at grid index i0 + 1 + k
    gi = i0 + 1 + np.arange(steps.num_steps)
    if not np.allclose(steps.t, grid[gi]):
        raise AssertionError("internal: UTIAS steps are not on the odometry grid")
    truth = GroundTruth(
        pose=np.where(gmask[gi, None], gpose[gi], 0.0),
        pose_mask=gmask[gi].copy(),
        heading_mask=gmask[gi].copy(),
        landmarks=lm_xy,
        landmark_ids=subj_lm,
    )
    report.update(
        {
            "measurements": int(keep.sum()),
            "frames": int(len(frames)),
            "max_obs_per_frame": int(steps.max_obs),
            "steps": int(steps.num_steps),
            "groundtruth_steps": int(truth.pose_mask.sum()),
        }
    )
    meta = {
        "dataset": ds,
        "robot": robot,
        "t0": t0,
        "grid_dt": GRID_DT,
        "files": [
            str(base / n)
            for n in ("Barcodes.dat",)
            + (("Landmark_Groundtruth.dat",) if has_lmk else ())
            + (f"{rn}_Odometry.dat", rel_m)
            + ((f"{rn}_Groundtruth.dat",) if has_gt else ())
        ],
        "has_robot_truth": bool(has_gt),
        "has_landmark_truth": bool(has_lmk),
        "barcode_to_subject": b2s,
        "landmark_std": lmk[:, 3:5].copy(),
        "bearing_offset_deg": 0.0,
        "camera_time_offset_s": float(camera_time_offset_s),
        "duplicates": "exact same-frame duplicates dropped; earlier repeats "
        + ("kept" if drop_repeats_s is None else f"within {drop_repeats_s} s dropped"),
    }
    return Sequence(name=spec, steps=steps, pose0=pose0, control="unicycle", truth=truth, report=report, meta=meta)
