"""ACFR Victoria Park: the g2o pose-landmark graphs and the raw dead reckoning + GPS.

Specs:

* ``victoria_park/full`` (``victoriaPark-full.g2o``, known association) and
  ``victoria_park/noassoc`` (``victoriaPark-noassoc.g2o``): :func:`load_g2o`.
  Control ``"se2"``: one step per odometry edge, ``u = (dx, dy, dtheta)`` the
  increment in the previous pose's frame, ``u_cov = inv(information)``. Time is the
  **pose index** (``t[k] = k + 1``, ``dt = 1``); ``max_time_s`` therefore counts
  poses. The observations of pose ``k`` (robot-frame ``(x, y)``) become
  (range, bearing) at the step that reaches pose ``k``, with
  ``z_cov = J inv(info) J^T``. The sensor bearing offset is 0 (meta
  ``bearing_offset_deg``). ``z_id`` holds the original g2o landmark vertex id
  (int32; pose and landmark vertex ids interleave in this file, so landmark ids are
  neither compact nor small) for ``full`` and -1 for ``noassoc``. There is no
  ground truth (``truth = None``). The graph's vertices are **not** an estimate of
  the truth: they are the odometry edges composed one after another (dead
  reckoning, their map drifted by tens of metres); they are kept only as
  ``meta['g2o_vertex_poses']`` / ``meta['g2o_vertex_landmarks']`` (ids
  ``meta['g2o_landmark_ids']``) and never used as a reference.
  The reference is the batch maximum a posteriori solution of the full graph,
  ``batch_reference_poses.csv`` (vertex id, x, y, theta) and
  ``batch_reference_landmarks.csv`` (vertex id, x, y) (see the datasets README),
  read by :func:`read_batch_reference` when both files are present: it becomes
  ``seq.reference`` (poses aligned with the steps, landmarks with their vertex ids)
  and ``seq.reference_landmarks`` (ids in ``meta['reference_landmark_ids']``). It is
  for evaluation only. Without the files there is no reference (``None``;
  ``meta['reference_status']`` says why).
* ``victoria_park/aa3`` (``aa3_dr.mat``, ``aa3_gpsx.mat``): :func:`load_aa3`.
  Control ``"ackermann"`` ``u = (speed, steering)``, GPS positions as truth (no
  heading), no observations (M = 1, all masked).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from dslam.data import paths
from dslam.data.carpark import dead_reckon_track, track_rotation
from dslam.data.stream import PAD_RANGE, DataError, GroundTruth, Sequence, Steps, merge_events, validate_steps

DATASET = "victoria_park"
G2O_FILES = {"full": "victoriaPark-full.g2o", "noassoc": "victoriaPark-noassoc.g2o"}
DR_FILE = "aa3_dr.mat"
GPS_FILE = "aa3_gpsx.mat"
#: The batch maximum a posteriori solution of the full graph (evaluation reference, not truth).
REFERENCE_POSES_FILE = "batch_reference_poses.csv"
REFERENCE_LANDMARKS_FILE = "batch_reference_landmarks.csv"
#: Car parameters from the publisher's info.txt.
VEHICLE = {"L": 2.83, "H": 0.76, "a": 0.95, "b": 0.50}

_NFIELDS = {"VERTEX_SE2": 4, "VERTEX_XY": 3, "EDGE_SE2": 11, "EDGE_SE2_XY": 7, "DATA_FEATURE_POINTXY": 7, "FIX": 1}


# ---------------------------------------------------------------------------
# batch reference (CSV)
# ---------------------------------------------------------------------------


def read_reference_csv(
    path, columns: tuple, dataset: str = DATASET, relpath: Optional[str] = None
) -> tuple[np.ndarray, np.ndarray]:
    """One reference CSV: a header line naming ``columns``, then one row per vertex.

    The first column is an integer vertex id (unique), the others finite floats.
    Returns (ids (N,) int64, values (N, len(columns) - 1) float64). DataError naming
    the file and the 1-based line for a wrong header, a wrong field count, a
    non-numeric or non-finite field, or a repeated id.
    """
    relpath = relpath or str(path)
    ids, vals, seen = [], [], {}
    lines = paths.read_text(dataset, relpath, path).splitlines()
    if not lines or [c.strip() for c in lines[0].split(",")] != list(columns):
        got = lines[0].strip() if lines else "an empty file"
        raise DataError(f"{dataset}: file '{relpath}' line 1: expected the header {','.join(columns)!r}, got {got!r}")
    for ln, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = [p.strip() for p in line.split(",")]
        if len(parts) != len(columns):
            raise DataError(
                f"{dataset}: file '{relpath}' line {ln}: {len(parts)} fields, expected "
                f"{len(columns)} ({','.join(columns)}): {line.strip()!r}"
            )
        try:
            vid = int(parts[0])
            row = [float(v) for v in parts[1:]]
        except ValueError as exc:
            raise DataError(
                f"{dataset}: file '{relpath}' line {ln}: a non-numeric field (the id must be an "
                f"integer): {line.strip()!r}"
            ) from exc
        if not np.all(np.isfinite(row)):
            raise DataError(f"{dataset}: file '{relpath}' line {ln}: NaN or inf: {line.strip()!r}")
        if vid in seen:
            raise DataError(f"{dataset}: file '{relpath}' line {ln}: vertex id {vid} already given on line {seen[vid]}")
        seen[vid] = ln
        ids.append(vid)
        vals.append(row)
    return (
        np.asarray(ids, dtype=np.int64).reshape(-1),
        np.asarray(vals, dtype=np.float64).reshape(-1, len(columns) - 1),
    )


def read_batch_reference(dataset: str = DATASET) -> tuple[Optional[dict], str]:
    """The batch reference of the full graph, if both CSVs are in the dataset folder.

    Returns (``{"pose_ids", "poses" (P, 3), "landmark_ids", "landmarks" (K, 2)}`` or
    None, a status line for ``meta['reference_status']``). Malformed files raise
    DataError (:func:`read_reference_csv`).
    """
    d = paths.dataset_dir(dataset)
    missing = [f for f in (REFERENCE_POSES_FILE, REFERENCE_LANDMARKS_FILE) if not (d / f).is_file()]
    if missing:
        return None, (
            f"no reference: {' and '.join(missing)} not found in {d} (no reference metrics; "
            f"the g2o vertices are dead reckoning, not a reference)"
        )
    pid, poses = read_reference_csv(
        d / REFERENCE_POSES_FILE, ("vertex_id", "x_m", "y_m", "theta_rad"), dataset, REFERENCE_POSES_FILE
    )
    lid, lms = read_reference_csv(
        d / REFERENCE_LANDMARKS_FILE, ("vertex_id", "x_m", "y_m"), dataset, REFERENCE_LANDMARKS_FILE
    )
    both = np.intersect1d(pid, lid)
    if both.size:
        raise DataError(
            f"{dataset}: files '{REFERENCE_POSES_FILE}' and '{REFERENCE_LANDMARKS_FILE}' both give "
            f"vertex id {int(both[0])} (a vertex is a pose or a landmark)"
        )
    return (
        {"pose_ids": pid, "poses": poses, "landmark_ids": lid, "landmarks": lms},
        f"batch reference: {REFERENCE_POSES_FILE} ({pid.size} poses), {REFERENCE_LANDMARKS_FILE} "
        f"({lid.size} landmarks)",
    )


def _reference_for_steps(ref: dict, pose_ids: np.ndarray, extra: int, T: int, report: dict) -> GroundTruth:
    """The batch reference at the end of each step (step k ends at pose k + 1 - extra)."""
    row_of = {int(v): i for i, v in enumerate(ref["pose_ids"])}
    end = np.arange(T) + 1 - extra
    rows = np.array([row_of.get(int(pose_ids[k]), -1) for k in end], dtype=np.int64)
    mask = rows >= 0
    pose = np.zeros((T, 3))
    pose[mask] = ref["poses"][rows[mask]]
    report["reference_poses_missing"] = int(np.count_nonzero(~mask))
    return GroundTruth(
        pose=pose,
        pose_mask=mask,
        heading_mask=mask.copy(),
        landmarks=ref["landmarks"].copy(),
        landmark_ids=ref["landmark_ids"].copy(),
    )


# ---------------------------------------------------------------------------
# g2o
# ---------------------------------------------------------------------------


def parse_g2o(path, dataset: str = DATASET, relpath: Optional[str] = None) -> dict:
    """Parse a 2-D g2o file into arrays (errors name file, tag and line number, 1-based).

    Returns a dict with ``pose_ids`` (P,), ``poses`` (P, 3) in file order,
    ``landmark_ids`` (K,), ``landmarks`` (K, 2), ``edges`` (E, 2) int ids with
    ``edge_meas`` (E, 3), ``edge_info`` (E, 6) and ``edge_line`` (E,), ``obs``
    (N, 2) int (pose id, landmark id; landmark id -1 for ``DATA_FEATURE_POINTXY``,
    which belongs to the last ``VERTEX_SE2`` before it) with ``obs_xy`` (N, 2),
    ``obs_info`` (N, 3), ``obs_line`` (N,), ``fixed`` ids, ``feature_fields`` (the
    two leading fields of the ``DATA_FEATURE_POINTXY`` lines) and ``skipped`` tag counts.
    """
    relpath = relpath or str(path)
    pose_ids, poses, pose_line = [], [], []
    lm_ids, lms, lm_line = [], [], []
    edges, emeas, einfo, eline = [], [], [], []
    obs, oxy, oinfo, oline = [], [], [], []
    fixed, feat_fields = [], set()
    skipped: dict = {}
    last_pose = None
    for ln, line in enumerate(paths.read_text(dataset, relpath, path).splitlines(), start=1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        tag = parts[0]
        if tag not in _NFIELDS:  # refused, like an undeclared pose: never dropped unsaid
            raise DataError(
                f"{dataset}: file '{relpath}' line {ln}: unknown tag {tag!r} (this loader reads "
                f"{', '.join(_NFIELDS)}); remove the line or fix the tag"
            )
        n = _NFIELDS[tag]
        if len(parts) - 1 < n:
            raise DataError(
                f"{dataset}: file '{relpath}' line {ln}: {tag} has {len(parts) - 1} fields, "
                f"expected {n}: {line.strip()!r}"
            )
        try:
            vals = [float(v) for v in parts[1 : n + 1]]
        except ValueError as exc:
            raise DataError(
                f"{dataset}: file '{relpath}' line {ln}: {tag} has a non-numeric field: {line.strip()!r}"
            ) from exc
        if not np.all(np.isfinite(vals)):
            raise DataError(f"{dataset}: file '{relpath}' line {ln}: {tag} has NaN or inf: {line.strip()!r}")
        if tag == "VERTEX_SE2":
            last_pose = int(vals[0])
            pose_ids.append(last_pose)
            poses.append(vals[1:4])
            pose_line.append(ln)
        elif tag == "VERTEX_XY":
            lm_ids.append(int(vals[0]))
            lms.append(vals[1:3])
            lm_line.append(ln)
        elif tag == "EDGE_SE2":
            edges.append((int(vals[0]), int(vals[1])))
            emeas.append(vals[2:5])
            einfo.append(vals[5:11])
            eline.append(ln)
        elif tag == "EDGE_SE2_XY":
            obs.append((int(vals[0]), int(vals[1])))
            oxy.append(vals[2:4])
            oinfo.append(vals[4:7])
            oline.append(ln)
        elif tag == "DATA_FEATURE_POINTXY":
            if last_pose is None:
                raise DataError(
                    f"{dataset}: file '{relpath}' line {ln}: DATA_FEATURE_POINTXY before any "
                    f"VERTEX_SE2 (a feature belongs to the pose vertex before it)"
                )
            feat_fields.add((parts[1], parts[2]))
            obs.append((last_pose, -1))
            oxy.append(vals[2:4])
            oinfo.append(vals[4:7])
            oline.append(ln)
        elif tag == "FIX":
            fixed.append(int(vals[0]))

    def arr(x, shape, dtype=np.float64):
        return np.asarray(x, dtype=dtype).reshape(shape)

    return {
        "pose_ids": arr(pose_ids, (-1,), np.int64),
        "poses": arr(poses, (-1, 3)),
        "pose_line": arr(pose_line, (-1,), np.int64),
        "landmark_ids": arr(lm_ids, (-1,), np.int64),
        "landmarks": arr(lms, (-1, 2)),
        "landmark_line": arr(lm_line, (-1,), np.int64),
        "edges": arr(edges, (-1, 2), np.int64),
        "edge_meas": arr(emeas, (-1, 3)),
        "edge_info": arr(einfo, (-1, 6)),
        "edge_line": arr(eline, (-1,), np.int64),
        "obs": arr(obs, (-1, 2), np.int64),
        "obs_xy": arr(oxy, (-1, 2)),
        "obs_info": arr(oinfo, (-1, 3)),
        "obs_line": arr(oline, (-1,), np.int64),
        "fixed": fixed,
        "feature_fields": sorted(feat_fields),
        "skipped": skipped,
    }


def _info_to_cov(info: np.ndarray, lines: np.ndarray, dim: int, dataset: str, relpath: str, tag: str) -> np.ndarray:
    """Upper-triangular information entries (row-major) -> covariance matrices."""
    n = info.shape[0]
    I = np.zeros((n, dim, dim))
    iu = np.triu_indices(dim)
    I[:, iu[0], iu[1]] = info
    I[:, iu[1], iu[0]] = info
    eig = np.linalg.eigvalsh(I) if n else np.zeros((0, dim))
    bad = np.nonzero(eig[:, 0] <= 0)[0] if n else np.zeros(0, dtype=int)
    if bad.size:
        i = int(bad[0])
        raise DataError(
            f"{dataset}: file '{relpath}' line {int(lines[i])}: {tag} information matrix is not "
            f"positive definite: {info[i].tolist()}"
        )
    return np.linalg.inv(I)


def rb_from_xy(xy: np.ndarray, cov_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Robot-frame points (N, 2) and covariances (N, 2, 2) -> (range, bearing) and J cov J^T."""
    x, y = xy[:, 0], xy[:, 1]
    r = np.hypot(x, y)
    z = np.stack([r, np.arctan2(y, x)], axis=1)
    J = np.zeros((xy.shape[0], 2, 2))
    J[:, 0, 0], J[:, 0, 1] = x / r, y / r
    J[:, 1, 0], J[:, 1, 1] = -y / r**2, x / r**2
    return z, J @ cov_xy @ np.swapaxes(J, 1, 2)


def scale_increments(u: np.ndarray, u_cov: Optional[np.ndarray], scale) -> tuple:
    """SE(2) odometry increments ``u`` (T, 3) = (dx, dy, dtheta) with dx, dy multiplied by
    ``scale[0]`` and dtheta by ``scale[1]``; their covariances ``u_cov`` (T, 3, 3) or None
    scaled to match (D C D, D = diag(s_t, s_t, s_r)). Returns (u, u_cov), new arrays."""
    s_t, s_r = (float(x) for x in scale)
    d = np.array([s_t, s_t, s_r])
    return u * d, (None if u_cov is None else u_cov * d[:, None] * d[None, :])


def load_g2o(
    variant: str = "full",
    max_time_s: Optional[float] = None,
    with_reference: bool = True,
    odom_scale: tuple = (1.0, 1.0),
) -> Sequence:
    """Victoria Park g2o graph (``variant`` ``"full"`` or ``"noassoc"``) as an ``se2`` stream.

    Pose order is the file order of the ``VERTEX_SE2`` lines; the first is ``pose0``
    and step ``k`` (0-based) moves from pose ``k`` to pose ``k + 1`` with the
    ``EDGE_SE2`` between them (which must exist in that direction). Other
    ``EDGE_SE2`` (loop closures) are dropped and counted. Observations of pose 0
    get an extra first step with ``dt = 0`` and a zero control (an exact no-op
    prediction) at ``t = 0``.

    ``max_time_s`` keeps poses with index <= max_time_s (time = pose index here).

    ``odom_scale = (s_t, s_r)`` multiplies every odometry increment's ``dx``, ``dy`` by
    ``s_t`` and its ``dtheta`` by ``s_r`` (their ``u_cov`` by the same factors on both
    sides): a scale error to undo, as ``dslam eval`` does with a checkpoint's
    ``calibration.odom_scale`` (default: as in the file). Recorded in
    ``report['odometry_modified']``.

    With ``with_reference`` and both batch reference CSVs present
    (:func:`read_batch_reference`), ``seq.reference`` holds the reference pose at the
    end of each step (matched by pose vertex id; poses it lacks are masked and counted
    in ``report['reference_poses_missing']``) and its landmarks with their vertex ids,
    which are the full file's landmark ids (the ids ``z_id`` carries with known
    association); ``seq.reference_landmarks`` is that map. Otherwise both are None and
    ``meta['reference_status']`` says why.

    For ``noassoc`` with ``with_reference`` and the full file present,
    ``meta['reference_z_id']`` holds the full file's association for the same
    observations (for evaluating data association), matched by (pose, x, y): within a
    pose the two files list the observations in different orders (kept: each stream
    keeps its file's order).
    """
    if variant not in G2O_FILES:
        raise DataError(f"{DATASET}: unknown g2o variant {variant!r}; valid: {sorted(G2O_FILES)}")
    rel = G2O_FILES[variant]
    path = paths.require_file(DATASET, rel)
    g = parse_g2o(path, DATASET, rel)
    P = g["pose_ids"].shape[0]
    if P < 2:
        raise DataError(
            f"{DATASET}: file '{rel}' has {P} VERTEX_SE2 pose vertices, need at least 2 (an empty sequence)"
        )
    ids = g["pose_ids"]
    _, first = np.unique(ids, return_index=True)
    if first.shape[0] != P:
        dup = np.setdiff1d(np.arange(P), first)[0]
        raise DataError(
            f"{DATASET}: file '{rel}' line {int(g['pose_line'][dup])}: VERTEX_SE2 id {ids[dup]} "
            f"declared twice (first on line {int(g['pose_line'][list(ids).index(ids[dup])])})"
        )
    seen_lm: dict = {}
    pose_line_of = {int(v): int(ln) for v, ln in zip(ids, g["pose_line"])}
    for v, ln in zip(g["landmark_ids"], g.get("landmark_line", np.zeros(len(g["landmark_ids"]), np.int64))):
        v, ln = int(v), int(ln)
        if v in seen_lm:
            raise DataError(
                f"{DATASET}: file '{rel}' line {ln}: VERTEX_XY id {v} declared twice (first on line "
                f"{seen_lm[v]}): give each landmark vertex one line"
            )
        if v in pose_line_of:
            raise DataError(
                f"{DATASET}: file '{rel}' line {ln}: VERTEX_XY id {v} is also a VERTEX_SE2 id (line "
                f"{pose_line_of[v]}): a vertex id names one pose or one landmark"
            )
        seen_lm[v] = ln
    index_of = {int(v): i for i, v in enumerate(ids)}
    # odometry: edge (pose i -> pose i+1)
    eidx = np.full(P - 1, -1, dtype=np.int64)
    n_other = 0
    for e, (i, j) in enumerate(g["edges"]):
        a, b = index_of.get(int(i)), index_of.get(int(j))
        if a is None or b is None:
            raise DataError(
                f"{DATASET}: file '{rel}' line {int(g['edge_line'][e])}: EDGE_SE2 {i} {j} refers to "
                f"a pose vertex that is not declared"
            )
        if b == a + 1 and eidx[a] < 0:
            eidx[a] = e
        else:
            n_other += 1
    missing = np.nonzero(eidx < 0)[0]
    if missing.size:
        k = int(missing[0])
        raise DataError(
            f"{DATASET}: file '{rel}' field 'EDGE_SE2': no odometry edge from pose {ids[k]} to pose "
            f"{ids[k + 1]} (VERTEX_SE2 lines {int(g['pose_line'][k])} and "
            f"{int(g['pose_line'][k + 1])})"
        )
    u = g["edge_meas"][eidx]
    u_cov = _info_to_cov(g["edge_info"][eidx], g["edge_line"][eidx], 3, DATASET, rel, "EDGE_SE2")
    odometry_modified = None
    if tuple(float(x) for x in odom_scale) != (1.0, 1.0):
        u, u_cov = scale_increments(u, u_cov, odom_scale)
        odometry_modified = {"scale": [float(x) for x in odom_scale]}

    # observations
    obs_pose = np.array([index_of.get(int(p), -1) for p in g["obs"][:, 0]], dtype=np.int64)
    if (obs_pose < 0).any():
        i = int(np.argmax(obs_pose < 0))
        raise DataError(
            f"{DATASET}: file '{rel}' line {int(g['obs_line'][i])}: observation of pose "
            f"{g['obs'][i, 0]}, which is not a declared VERTEX_SE2"
        )
    lm_set = set(int(v) for v in g["landmark_ids"])
    report: dict = {"observations_in_file": int(g["obs"].shape[0])}
    obs_lm = g["obs"][:, 1].astype(np.int64)
    if variant == "full":
        undeclared = np.array([int(v) not in lm_set for v in obs_lm], dtype=bool)
        if undeclared.any():  # refused like an observation of an undeclared pose
            i = int(np.argmax(undeclared))
            raise DataError(
                f"{DATASET}: file '{rel}' line {int(g['obs_line'][i])}: observation of landmark "
                f"{int(obs_lm[i])}, which is not a declared VERTEX_XY"
            )
        report["observations_undeclared_landmark"] = 0
    r_xy = np.hypot(g["obs_xy"][:, 0], g["obs_xy"][:, 1])
    keep = r_xy > 1e-9
    report["observations_zero_range_dropped"] = int(np.count_nonzero(~keep))

    n_pose = P
    if max_time_s is not None:
        n_pose = min(P, int(np.floor(max_time_s)) + 1)
        if n_pose < 2:
            raise DataError(
                f"{DATASET}: file '{rel}': max_time_s={max_time_s} keeps no odometry step "
                f"(time = pose index for the g2o graphs)"
            )
        report["poses_after_max_time"] = int(P - n_pose)
        report["observations_after_max_time"] = int(np.count_nonzero(keep & (obs_pose >= n_pose)))
        keep &= obs_pose < n_pose

    cov_xy = _info_to_cov(
        g["obs_info"], g["obs_line"], 2, DATASET, rel, "EDGE_SE2_XY" if variant == "full" else "DATA_FEATURE_POINTXY"
    )
    z_all, zc_all = np.zeros((0, 2)), np.zeros((0, 2, 2))
    if keep.any():
        z_all, zc_all = rb_from_xy(g["obs_xy"][keep], cov_xy[keep])
    op = obs_pose[keep]
    oid = obs_lm[keep] if variant == "full" else -np.ones(op.shape[0], dtype=np.int64)
    n0 = int(np.count_nonzero(op == 0))
    report["pose0_observations"] = n0
    extra = 1 if n0 else 0  # a dt = 0 step at t = 0 for the observations of pose 0
    T = n_pose - 1 + extra
    step_of = op - 1 + extra  # pose k -> step k - 1 (+1 with the extra step)
    counts = np.bincount(step_of, minlength=T) if op.size else np.zeros(T, dtype=np.int64)
    M = max(1, int(counts.max()) if counts.size else 1)
    z = np.zeros((T, M, 2))
    z[..., 0] = PAD_RANGE
    z_mask = np.zeros((T, M), dtype=bool)
    z_id = -np.ones((T, M), dtype=np.int32)
    z_cov = np.tile(np.eye(2), (T, M, 1, 1))
    order = np.argsort(step_of, kind="stable")  # file order within a pose
    slot = np.zeros(op.shape[0], dtype=np.int64)
    if op.size:
        so = step_of[order]
        starts = np.concatenate([[0], np.nonzero(np.diff(so))[0] + 1])
        run_start = np.repeat(starts, np.diff(np.concatenate([starts, [so.size]])))
        slot[order] = np.arange(so.size) - run_start
    z[step_of, slot] = z_all
    z_mask[step_of, slot] = True
    z_id[step_of, slot] = oid.astype(np.int32)
    z_cov[step_of, slot] = zc_all

    uu, ucov = u[: n_pose - 1], u_cov[: n_pose - 1]
    t = np.arange(1, n_pose, dtype=np.float64)
    dt = np.ones(n_pose - 1)
    if extra:
        uu = np.concatenate([np.zeros((1, 3)), uu])
        ucov = np.concatenate([np.zeros((1, 3, 3)), ucov])
        t = np.concatenate([[0.0], t])
        dt = np.concatenate([[0.0], dt])
    steps = Steps(t=t, dt=dt, u=uu, z=z, z_mask=z_mask, z_id=z_id, u_cov=ucov, z_cov=z_cov)
    validate_steps(steps, where=f"{DATASET}/{variant}")

    report.update(
        {
            "poses": int(n_pose),
            "odometry_edges": int(n_pose - 1),
            "edges_not_odometry_dropped": int(n_other),
            "observations": int(op.shape[0]),
            "max_obs_per_step": int(M),
            "landmark_vertices": int(g["landmark_ids"].shape[0]),
            "unknown_lines_skipped": int(sum(g["skipped"].values())),
        }
    )
    if odometry_modified is not None:
        report["odometry_modified"] = odometry_modified
    meta = {
        "bearing_offset_deg": 0.0,
        "time_unit": "pose index",
        "file": str(path),
        "pose_ids": ids[:n_pose].copy(),
        # dead reckoning (the odometry edges composed), not an estimate of the truth
        "g2o_vertex_poses": g["poses"][:n_pose].copy(),
        "g2o_vertex_landmarks": g["landmarks"].copy(),
        "g2o_landmark_ids": g["landmark_ids"].copy(),
        "fixed_vertices": g["fixed"],
        "skipped_tags": g["skipped"],
        "z_id_convention": "original g2o landmark vertex id" if variant == "full" else "unknown (-1)",
    }
    if variant == "noassoc":
        meta["feature_fields"] = g["feature_fields"]
        if with_reference:
            _noassoc_reference(g, keep, step_of, slot, (T, M), meta, report)
    reference, ref_lms = None, None
    if with_reference:
        batch, meta["reference_status"] = read_batch_reference(DATASET)
        if batch is not None:
            reference = _reference_for_steps(batch, ids, extra, T, report)
            ref_lms = reference.landmarks
            meta["reference_landmark_ids"] = reference.landmark_ids.copy()
            meta["reference_files"] = [
                str(paths.dataset_dir(DATASET) / f) for f in (REFERENCE_POSES_FILE, REFERENCE_LANDMARKS_FILE)
            ]
    else:
        meta["reference_status"] = "no reference: not requested (with_reference=False)"
    return Sequence(
        name=f"{DATASET}/{variant}",
        steps=steps,
        pose0=g["poses"][0].copy(),
        control="se2",
        truth=None,
        report=report,
        reference_landmarks=ref_lms,
        meta=meta,
        reference=reference,
    )


def _noassoc_reference(g: dict, keep, step_of, slot, shape, meta: dict, report: dict) -> None:
    """The full file's association for the noassoc observations (``meta['reference_z_id']``), if
    they match, and its landmark vertex ids (``meta['g2o_landmark_ids']``)."""
    rel = G2O_FILES["full"]
    fpath = paths.dataset_dir(DATASET) / rel
    if not fpath.is_file():
        report["reference_from_full"] = 0
        return
    f = parse_g2o(fpath, DATASET, rel)
    # the two files list the same observations per pose, but not always in the same
    # order within a pose: match them by (pose id, x, y)
    lookup: dict = {}
    for (p, lm), xy in zip(f["obs"], f["obs_xy"]):
        lookup.setdefault((int(p), round(float(xy[0]), 6), round(float(xy[1]), 6)), []).append(int(lm))
    ids = []
    for (p, _), xy in zip(g["obs"][keep], g["obs_xy"][keep]):
        cand = lookup.get((int(p), round(float(xy[0]), 6), round(float(xy[1]), 6)))
        ids.append(cand.pop(0) if cand else None)
    same = f["obs"].shape == g["obs"].shape and all(i is not None for i in ids)
    report["reference_from_full"] = int(same)
    if not same:
        return
    zid = -np.ones(shape, dtype=np.int32)
    zid[step_of, slot] = np.asarray(ids, dtype=np.int32)
    meta["reference_z_id"] = zid
    meta["g2o_landmark_ids"] = f["landmark_ids"].copy()
    meta["reference_file"] = str(fpath)


# ---------------------------------------------------------------------------
# aa3: raw dead reckoning + GPS
# ---------------------------------------------------------------------------


def filter_gps_jumps(
    t: np.ndarray, x: np.ndarray, y: np.ndarray, travelled: np.ndarray, jump_m: float = 5.0, min_run: int = 5
) -> tuple[np.ndarray, dict]:
    """Flag GPS fixes that jump away from the track.

    A fix is a jump if its distance from the last accepted fix exceeds the distance
    the vehicle travelled in between (``travelled``: cumulative odometry path length at
    each fix) by more than ``jump_m``. A plain "consecutive fixes more than ``jump_m``
    apart" test would flag every GPS gap the car drives through (most such pairs in
    aa3 are gaps of seconds, not jumps). If ``min_run`` consecutive rejected fixes
    agree with each other (the receiver settled on a new solution), they are accepted
    and the track re-anchors there (counted).

    Returns:
        (keep mask (N,), counts: ``consecutive_over_jump``, ``jumps_dropped``, ``reanchors``).
    """
    N = t.shape[0]
    keep = np.ones(N, dtype=bool)
    d_cons = np.hypot(np.diff(x), np.diff(y))
    stats = {"consecutive_over_jump": int(np.count_nonzero(d_cons > jump_m)), "jumps_dropped": 0, "reanchors": 0}
    if N == 0:
        return keep, stats
    last = 0
    pending: list[int] = []
    for i in range(1, N):
        ex = np.hypot(x[i] - x[last], y[i] - y[last]) - abs(travelled[i] - travelled[last])
        if ex <= jump_m:
            keep[pending] = False
            pending = []
            last = i
            continue
        if pending:
            p = pending[-1]
            ex_p = np.hypot(x[i] - x[p], y[i] - y[p]) - abs(travelled[i] - travelled[p])
            if ex_p > jump_m:  # not consistent with the pending run either: start a new run
                keep[pending] = False
                pending = []
        pending.append(i)
        if len(pending) >= min_run:
            stats["reanchors"] += 1
            last = pending[-1]
            pending = []
    keep[pending] = False
    stats["jumps_dropped"] = int(np.count_nonzero(~keep))
    return keep, stats


def _read_timed_vectors(relpath: str, names: tuple) -> list:
    """Vectors ``names`` of one .mat file, the first a time in ms (returned in s):
    equal lengths, finite, strictly increasing time (DataError naming file, field, row)."""
    mat, _ = paths.load_mat(DATASET, relpath)
    vecs = [paths.mat_var(mat, n, DATASET, relpath, vector=True) for n in names]
    paths.check_lengths(DATASET, relpath, **dict(zip(names, vecs)))
    for n, a in zip(names, vecs):
        paths.check_finite(a, DATASET, relpath, n)
    paths.check_increasing(vecs[0], DATASET, relpath, names[0], strict=True)
    vecs[0] = vecs[0] / 1000.0
    return vecs


def load_aa3(max_time_s: Optional[float] = None, jump_m: float = 5.0, heading_window_s: float = 60.0) -> Sequence:
    """Victoria Park raw log: ``aa3_dr.mat`` Ackermann odometry and ``aa3_gpsx.mat`` GPS truth.

    Times [ms] become seconds. ``t0`` is the first odometry sample; GPS fixes after
    it are steps with the truth position (fixes before ``t0`` are counted). GPS jumps
    are removed with :func:`filter_gps_jumps` (counted). No observations (M = 1, all
    masked). ``pose0``: position = median of the accepted fixes before the vehicle
    first moves (else the first accepted fix after ``t0``); heading = the rotation that
    best aligns the dead-reckoned track (vehicle model, started at heading 0) with the
    accepted GPS fixes of the first ``heading_window_s`` seconds after the car starts
    moving. The GPS frame is the fixes' own local frame (not the g2o graph's).
    ``max_time_s`` keeps events with ``t - t_first <= max_time_s``, ``t_first`` the
    first event of either file.
    """
    t_o, v, st = _read_timed_vectors(DR_FILE, ("time", "speed", "steering"))
    t_g, gx, gy = _read_timed_vectors(GPS_FILE, ("timeGps", "Lo_m", "La_m"))
    if t_o.size == 0:
        raise DataError(f"{DATASET}: file '{DR_FILE}' field 'time' is empty: no odometry")

    report: dict = {}
    t_first = float(min(t_o[0], t_g[0] if t_g.size else np.inf))
    if max_time_s is not None:
        t_end, odo_start = t_first + float(max_time_s), float(t_o[0])
        report["odometry_after_max_time"] = int(np.count_nonzero(t_o > t_end))
        report["gps_after_max_time"] = int(np.count_nonzero(t_g > t_end))
        ko, kg = t_o <= t_end, t_g <= t_end
        t_o, v, st = t_o[ko], v[ko], st[ko]
        t_g, gx, gy = t_g[kg], gx[kg], gy[kg]
        if t_o.size == 0:
            raise DataError(
                f"{DATASET}: no odometry within data.max_time_s={max_time_s} of the log's first event "
                f"(the GPS starts earlier; the first odometry sample is {odo_start - t_first:.3f} s in): "
                f"use a longer max_time_s"
            )
    t0 = float(t_o[0])
    # cumulative path length of the encoder wheel at each fix (zero-order hold)
    s = np.concatenate([[0.0], np.cumsum(np.abs(v[:-1]) * np.diff(t_o))])
    kk = np.clip(np.searchsorted(t_o, t_g, side="right") - 1, 0, None)
    trav = s[kk] + np.abs(v[kk]) * np.clip(t_g - t_o[kk], 0.0, None)
    keep, js = filter_gps_jumps(t_g, gx, gy, trav, jump_m)
    before = t_g <= t0
    report.update(
        {
            "odometry_samples": int(t_o.shape[0]),
            "gps_fixes": int(t_g.shape[0]),
            "gps_consecutive_over_jump_m": js["consecutive_over_jump"],
            "gps_jumps_dropped": js["jumps_dropped"],
            "gps_reanchors": js["reanchors"],
            "gps_at_or_before_t0": int(np.count_nonzero(before)),
        }
    )
    use = keep & ~before
    if not use.any():
        raise DataError(
            f"{DATASET}: file '{GPS_FILE}' field 'timeGps': no usable GPS fix after the first "
            f"odometry sample (t0={t0} s)"
        )

    # initial pose
    moving = np.nonzero(np.abs(v) > 0.1)[0]
    t_move = float(t_o[moving[0]]) if moving.size else np.inf
    still = keep & (t_g <= t_move)
    xy0 = (np.median(gx[still]), np.median(gy[still])) if still.any() else (gx[use][0], gy[use][0])
    win = use & (t_g > t_move) & (t_g <= t_move + heading_window_s)
    phi0 = 0.0
    if win.sum() >= 2:
        dr = dead_reckon_track(t_o, v, st, t0, t_g[win], VEHICLE)
        phi0 = track_rotation(dr[:, :2], np.stack([gx[win] - xy0[0], gy[win] - xy0[1]], axis=1))
        report["heading_fit_fixes"] = int(win.sum())
    else:
        report["heading_fit_fixes"] = 0
    pose0 = np.array([xy0[0], xy0[1], phi0])

    steps, info = merge_events(t_o, np.stack([v, st], axis=1), np.zeros(0), [], extra_t=t_g[use], t0=t0, max_obs=1)
    validate_steps(steps, where=f"{DATASET}/aa3")
    T = steps.num_steps
    pose = np.zeros((T, 3))
    mask = np.zeros(T, dtype=bool)
    k = info["extra_step"]
    pose[k, 0], pose[k, 1] = gx[use], gy[use]
    mask[k] = True
    truth = GroundTruth(
        pose=pose,
        pose_mask=mask,
        heading_mask=np.zeros(T, dtype=bool),
        landmarks=np.zeros((0, 2)),
        landmark_ids=np.zeros(0, dtype=np.int64),
    )
    report.update({"gps_truth_steps": int(mask.sum()), "steps": int(T)})
    meta = dict(VEHICLE)
    meta.update(
        {
            "bearing_offset_deg": 0.0,
            "t0": t0,
            "t_first": t_first,
            "t_move": t_move,
            "initial_heading_deg": float(np.rad2deg(phi0)),
            "jump_m": jump_m,
            "files": [str(paths.dataset_dir(DATASET) / DR_FILE), str(paths.dataset_dir(DATASET) / GPS_FILE)],
            "gps_keep": keep,
        }
    )
    return Sequence(
        name=f"{DATASET}/aa3", steps=steps, pose0=pose0, control="ackermann", truth=truth, report=report, meta=meta
    )
