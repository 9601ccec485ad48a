"""Evaluation metrics: trajectory error, map error and filter consistency.

NumPy / SciPy, float64, pure functions. Every dict returned here holds only
JSON-friendly values: Python ``float`` / ``int`` / ``bool`` / ``None`` and
lists of them (never NumPy scalars or arrays).

Conventions:
    * A pose is ``(x, y, heading)`` [m, m, rad]; positions are ``(x, y)``.
    * Errors are *estimate minus truth*; heading errors are wrapped to (-pi, pi].
    * A metric over an empty set is ``None`` (never 0, never NaN).

Contents:
    * angles: :func:`wrap_angle`
    * rigid alignment: :func:`umeyama_se2`, :func:`apply_se2`
    * trajectory: :func:`ate`, :func:`ate_report`, :func:`rpe`
    * map: :func:`match_landmarks`, :func:`landmark_report`, :func:`start_rotation`
    * against a non-truth reference (trajectory and map): :func:`reference_report`
    * consistency: :func:`nees`, :func:`chi2_bounds`, :func:`pose_nees`,
      :func:`consistency_report`
"""

from __future__ import annotations

from typing import Optional

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from dslam.data.stream import GroundTruth

_TWO_PI = 2.0 * np.pi


# --------------------------------------------------------------------------- helpers


def _f(x) -> Optional[float]:
    """Python float, or None for None."""
    return None if x is None else float(x)


def _stats(errors: np.ndarray) -> dict:
    """rmse / max / mean of a 1-D array of non-negative errors (None if empty)."""
    errors = np.asarray(errors, dtype=np.float64).reshape(-1)
    if errors.size == 0:
        return {"rmse": None, "max": None, "mean": None}
    return {
        "rmse": float(np.sqrt(np.mean(errors**2))),
        "max": float(np.max(errors)),
        "mean": float(np.mean(errors)),
    }


def _xy(a, name: str) -> np.ndarray:
    """(N, 2) float64 array, or raise."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1 and a.size == 0:
        a = a.reshape(0, 2)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{name} must be (N, 2), got shape {a.shape}")
    return a


def _poses(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be (T, 3), got shape {a.shape}")
    return a


# --------------------------------------------------------------------------- angles


def wrap_angle(a):
    """Wrap angles to the half-open interval (-pi, pi].

    ``+pi`` and ``-pi`` both map to ``+pi``; even multiples of pi map to 0.

    Args:
        a: scalar or array of angles [rad].

    Returns:
        float64 of the same shape (a NumPy scalar, which is a ``float``, for
        scalar input).
    """
    a = np.asarray(a, dtype=np.float64)
    w = np.pi - np.mod(np.pi - a, _TWO_PI)
    return w[()] if w.ndim == 0 else w


# --------------------------------------------------------------------------- alignment


def umeyama_se2(src, dst) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid SE(2) alignment (rotation + translation, no scale).

    Finds the proper rotation ``R`` (det +1) and translation ``t`` minimising
    ``sum_i ||R @ src[i] + t - dst[i]||^2`` (Umeyama 1991 / Kabsch, with the
    determinant correction so that reflected data never yields a reflection).

    Degenerate input (N < 2, or all ``src`` or all ``dst`` points coincident)
    leaves the rotation undetermined; then ``R = I`` and ``t`` matches the
    centroids.

    Args:
        src: (N, 2) points to be moved, N >= 1.
        dst: (N, 2) target points.

    Returns:
        (R, t): R (2, 2) rotation, t (2,) translation, so that
        ``apply_se2(R, t, src) ~= dst``.
    """
    src = _xy(src, "src")
    dst = _xy(dst, "dst")
    if src.shape != dst.shape:
        raise ValueError(f"src {src.shape} and dst {dst.shape} differ in shape")
    if src.shape[0] == 0:
        raise ValueError("umeyama_se2 needs at least one point pair")
    mu_s = src.mean(axis=0)
    mu_d = dst.mean(axis=0)
    xs = src - mu_s
    xd = dst - mu_d
    h = xs.T @ xd  # (2, 2) cross-covariance (unnormalised)
    scale = np.sqrt(np.sum(xs**2) * np.sum(xd**2))
    if scale == 0.0 or np.max(np.abs(h)) <= 1e-15 * scale:
        r = np.eye(2)
    else:
        u, _, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(vt.T @ u.T))
        if d == 0.0:
            d = 1.0
        r = vt.T @ np.diag([1.0, d]) @ u.T
    t = mu_d - r @ mu_s
    return r, t


def apply_se2(R, t, pts) -> np.ndarray:
    """Apply ``p -> R @ p + t`` to every row.

    Args:
        R: (2, 2) rotation.
        t: (2,) translation.
        pts: (N, 2) points.

    Returns:
        (N, 2) transformed points.
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    return _xy(pts, "pts") @ R.T + t


# --------------------------------------------------------------------------- trajectory


def ate(est_xy, true_xy, align: bool = False) -> dict:
    """Absolute trajectory (position) error.

    Args:
        est_xy: (N, 2) estimated positions.
        true_xy: (N, 2) true positions, row-matched with ``est_xy``.
        align: if True, first move ``est_xy`` by the least-squares rigid SE(2)
            transform onto ``true_xy`` (:func:`umeyama_se2`).

    Returns:
        dict ``rmse``, ``max``, ``mean`` [m] of the per-row Euclidean error
        (None where N == 0) and ``n`` (N).
    """
    est_xy = _xy(est_xy, "est_xy")
    true_xy = _xy(true_xy, "true_xy")
    if est_xy.shape != true_xy.shape:
        raise ValueError(f"est_xy {est_xy.shape} and true_xy {true_xy.shape} differ in shape")
    n = est_xy.shape[0]
    if n and align:
        r, t = umeyama_se2(est_xy, true_xy)
        est_xy = apply_se2(r, t, est_xy)
    out = _stats(np.linalg.norm(est_xy - true_xy, axis=1))
    out["n"] = int(n)
    return out


def ate_report(est_pose, truth: GroundTruth) -> dict:
    """ATE summary of an estimated trajectory against ground truth.

    Only steps with ``truth.pose_mask`` are used. The heading RMSE uses the
    steps where both ``pose_mask`` and ``heading_mask`` hold, and is computed
    without alignment (wrapped difference).

    Args:
        est_pose: (T, 3) estimated poses at the end of each step.
        truth: :class:`GroundTruth` with ``pose`` (T, 3).

    Returns:
        dict with ``ate_rmse_m``, ``ate_max_m`` (no alignment),
        ``ate_aligned_rmse_m``, ``ate_aligned_max_m`` (after the best rigid SE(2)
        alignment of the estimated onto the true positions),
        ``ate_heading_rmse_deg`` (None where no step has heading truth) and
        ``ate_n`` (number of steps with position truth). Errors are None when
        ``ate_n == 0``.
    """
    est_pose = _poses(est_pose, "est_pose")
    true_pose = _poses(truth.pose, "truth.pose")
    if est_pose.shape != true_pose.shape:
        raise ValueError(f"est_pose {est_pose.shape} and truth.pose {true_pose.shape} differ")
    mask = np.asarray(truth.pose_mask, dtype=bool)
    hmask = mask & np.asarray(truth.heading_mask, dtype=bool)
    raw = ate(est_pose[mask, :2], true_pose[mask, :2], align=False)
    ali = ate(est_pose[mask, :2], true_pose[mask, :2], align=True)
    heading = None
    if hmask.any():
        dth = wrap_angle(est_pose[hmask, 2] - true_pose[hmask, 2])
        heading = float(np.degrees(np.sqrt(np.mean(dth**2))))
    return {
        "ate_rmse_m": raw["rmse"],
        "ate_max_m": raw["max"],
        "ate_aligned_rmse_m": ali["rmse"],
        "ate_aligned_max_m": ali["max"],
        "ate_heading_rmse_deg": heading,
        "ate_n": int(mask.sum()),
    }


def _relative(p_i: np.ndarray, p_j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """inv(P_i) o P_j for (N, 3) pose rows: body-frame translation (N, 2), angle (N,)."""
    d = p_j[:, :2] - p_i[:, :2]
    c, s = np.cos(p_i[:, 2]), np.sin(p_i[:, 2])
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
    return local, wrap_angle(p_j[:, 2] - p_i[:, 2])


def rpe(est_pose, true_pose, mask, delta: int = 1, has_heading: bool = True) -> dict:
    """Relative pose error over gaps of ``delta`` among the masked steps.

    Pairs: let ``s_0 < s_1 < ...`` be the step indices where ``mask`` holds;
    the pairs are ``(i, j) = (s_k, s_{k+delta})``, i.e. the gap is counted in
    masked steps (with full truth this is the ordinary step gap ``delta``).

    With heading truth (``has_heading=True``) the relative motions are
    ``Q = inv(P_i) o P_j`` (body frame of ``P_i``) for estimate and truth, and
    the error is ``E = inv(Q_true) o Q_est``: the translation error is
    ``||t(E)|| = ||t(Q_est) - t(Q_true)||`` and the rotation error is
    ``|wrap(theta(Q_est) - theta(Q_true))|``.

    Without heading truth (``has_heading=False``, e.g. GPS) the body frame of
    the true pose is unknown, so a translation-only RPE is computed from the
    travelled straight-line distances: the error is
    ``| ||p_j - p_i||_est - ||p_j - p_i||_true |``; ``rot_rmse_deg`` is None.
    (This is a lower bound on the full translation RPE.)

    Args:
        est_pose: (T, 3) estimated poses.
        true_pose: (T, 3) true poses (heading ignored when ``has_heading`` is False).
        mask: (T,) bool, steps with truth.
        delta: gap >= 1 in masked steps.
        has_heading: whether ``true_pose[:, 2]`` is valid on the masked steps.

    Returns:
        dict ``trans_rmse`` [m], ``rot_rmse_deg`` [deg] (None without heading),
        ``n`` (number of pairs). Errors are None when there are no pairs.
    """
    est_pose = _poses(est_pose, "est_pose")
    true_pose = _poses(true_pose, "true_pose")
    if est_pose.shape != true_pose.shape:
        raise ValueError(f"est_pose {est_pose.shape} and true_pose {true_pose.shape} differ")
    mask = np.asarray(mask, dtype=bool).reshape(-1)
    if mask.shape[0] != est_pose.shape[0]:
        raise ValueError(f"mask has {mask.shape[0]} steps, poses have {est_pose.shape[0]}")
    delta = int(delta)
    if delta < 1:
        raise ValueError(f"delta must be >= 1, got {delta}")
    idx = np.flatnonzero(mask)
    n = max(idx.size - delta, 0)
    if n == 0:
        return {"trans_rmse": None, "rot_rmse_deg": None, "n": 0}
    i, j = idx[:-delta], idx[delta:]
    if has_heading:
        t_est, a_est = _relative(est_pose[i], est_pose[j])
        t_true, a_true = _relative(true_pose[i], true_pose[j])
        e_t = np.linalg.norm(t_est - t_true, axis=1)
        e_r = wrap_angle(a_est - a_true)
        rot = float(np.degrees(np.sqrt(np.mean(e_r**2))))
    else:
        d_est = np.linalg.norm(est_pose[j, :2] - est_pose[i, :2], axis=1)
        d_true = np.linalg.norm(true_pose[j, :2] - true_pose[i, :2], axis=1)
        e_t = np.abs(d_est - d_true)
        rot = None
    return {"trans_rmse": float(np.sqrt(np.mean(e_t**2))), "rot_rmse_deg": rot, "n": int(n)}


# --------------------------------------------------------------------------- map


def match_landmarks(est, true, radius: float = 1.0) -> dict:
    """Optimal one-to-one matching of estimated to true landmarks.

    Solves an assignment problem (``scipy.optimize.linear_sum_assignment``) on
    the Euclidean distance matrix. Pairs farther apart than ``radius`` are not
    matches: they cost a constant larger than the sum of all admissible
    distances, so the assignment first maximises the number of pairs within
    ``radius`` and then minimises their total distance; a far pair never
    blocks a valid one. Assigned pairs beyond ``radius`` are dropped.
    Estimated rows with non-finite coordinates (e.g. uninitialised slots) are
    not estimates: they never match and are not counted as spurious.

    Args:
        est: (K, 2) estimated landmark positions.
        true: (L, 2) true landmark positions.
        radius: gating distance [m]; a pair at exactly ``radius`` matches.

    Returns:
        dict with
            ``pairs``: list of ``(est_index, true_index)``, sorted by est index;
            ``errors``: list of the matched pairs' distances [m] (same order);
            ``rmse``, ``mean``, ``max``: of ``errors`` (None if no matches);
            ``matched``: number of pairs;
            ``missed``: number of true landmarks not matched;
            ``spurious``: number of (finite) estimated landmarks not matched;
            ``missed_indices``, ``spurious_indices``: the corresponding indices.
    """
    est = _xy(est, "est")
    true = _xy(true, "true")
    radius = float(radius)
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    k, l = est.shape[0], true.shape[0]
    rows: np.ndarray = np.zeros(0, dtype=int)
    cols: np.ndarray = np.zeros(0, dtype=int)
    dist = np.zeros((k, l))
    if k and l:
        dist = np.linalg.norm(est[:, None, :] - true[None, :, :], axis=2)
        valid = dist <= radius  # False for NaN
        if valid.any():
            big = (min(k, l) + 1) * float(np.max(dist[valid])) + 1.0
            cost = np.where(valid, dist, big)
            r, c = linear_sum_assignment(cost)
            keep = valid[r, c]
            rows, cols = r[keep], c[keep]
            order = np.argsort(rows, kind="stable")
            rows, cols = rows[order], cols[order]
    errors = dist[rows, cols] if rows.size else np.zeros(0)
    out = {
        "pairs": [(int(a), int(b)) for a, b in zip(rows, cols)],
        "errors": [float(e) for e in errors],
    }
    out.update(_stats(errors))
    out["matched"] = int(rows.size)
    out["missed"] = int(l - rows.size)
    finite = np.flatnonzero(np.all(np.isfinite(est), axis=1))
    spurious = np.setdiff1d(finite, rows)
    out["spurious"] = int(spurious.size)
    out["missed_indices"] = [int(b) for b in np.setdiff1d(np.arange(l), cols)]
    out["spurious_indices"] = [int(a) for a in spurious]
    return out


#: The fewest matched landmarks an aligned landmark metric is computed from (a rigid SE(2)
#: alignment has 3 degrees of freedom: it fits two points almost exactly).
MIN_ALIGNED_MATCHES = 3


def aligned_match_ok(matched: int, n_true: int, n_est: int) -> bool:
    """Whether a match of ``matched`` pairs between ``n_est`` estimated and ``n_true`` true
    landmarks supports an aligned landmark metric: at least :data:`MIN_ALIGNED_MATCHES` pairs and
    at least half of the smaller of the two maps matched. Otherwise the alignment fits the few
    matched points to themselves (2 of 15 matched, 13 spurious gave 0.003 m) and the metric is
    undefined (None)."""
    return matched >= MIN_ALIGNED_MATCHES and 2 * matched >= min(int(n_true), int(n_est))


def landmark_report(
    est,
    truth_landmarks,
    radius: float = 1.0,
    align_pose_est=None,
    align_pose_true=None,
) -> dict:
    """Map error summary.

    Optionally, the estimated map is first moved into the truth frame by the
    rigid SE(2) transform that best aligns a trajectory: pass
    ``align_pose_est`` and ``align_pose_true`` (row-matched (N, 2) positions or
    (N, 3) poses, e.g. the masked estimated and true trajectory); the
    transform from :func:`umeyama_se2` of their positions is applied to
    ``est`` before matching. Without them the map is used as is.

    Matching is :func:`match_landmarks` with ``radius``. Rows of ``est`` with
    non-finite coordinates (e.g. uninitialised slots) are not counted as
    estimated landmarks.

    Args:
        est: (K, 2) estimated landmark positions.
        truth_landmarks: (L, 2) true landmark positions.
        radius: matching gate [m].
        align_pose_est: (N, 2) or (N, 3) estimated trajectory, or None.
        align_pose_true: (N, 2) or (N, 3) true trajectory, or None.

    Returns:
        dict with ``landmark_rmse_m``, ``landmark_mean_m``, ``landmark_max_m``
        (matched pairs, None without matches), ``landmark_aligned_rmse_m`` (RMSE
        of the same pairs after the best rigid SE(2) alignment of the matched
        estimated landmarks onto their true positions; no re-matching; None where the match is
        degenerate, see :func:`aligned_match_ok`),
        ``landmarks_true`` (L), ``landmarks_estimated`` (finite rows of est),
        ``landmarks_matched``, ``landmarks_missed``, ``landmarks_spurious``.
    """
    est = _xy(est, "est")
    true = _xy(truth_landmarks, "truth_landmarks")
    if (align_pose_est is None) != (align_pose_true is None):
        raise ValueError("give both align_pose_est and align_pose_true, or neither")
    if align_pose_est is not None:
        pe = np.asarray(align_pose_est, dtype=np.float64)
        pt = np.asarray(align_pose_true, dtype=np.float64)
        if pe.ndim != 2 or pe.shape[1] not in (2, 3) or pe.shape != pt.shape:
            raise ValueError(f"align poses must be matching (N, 2) or (N, 3), got {pe.shape} and {pt.shape}")
        r, t = umeyama_se2(pe[:, :2], pt[:, :2])
        est = apply_se2(r, t, est)
    finite = np.all(np.isfinite(est), axis=1)
    m = match_landmarks(est, true, radius)
    aligned = None
    if m["matched"] and aligned_match_ok(m["matched"], true.shape[0], int(finite.sum())):
        a = np.array([p[0] for p in m["pairs"]])
        b = np.array([p[1] for p in m["pairs"]])
        aligned = ate(est[a], true[b], align=True)["rmse"]
    n_est = int(finite.sum())
    return {
        "landmark_rmse_m": m["rmse"],
        "landmark_mean_m": m["mean"],
        "landmark_max_m": m["max"],
        "landmark_aligned_rmse_m": aligned,
        "landmarks_true": int(true.shape[0]),
        "landmarks_estimated": n_est,
        "landmarks_matched": m["matched"],
        "landmarks_missed": m["missed"],
        "landmarks_spurious": m["spurious"],
    }


#: The distance within which an estimated landmark counts as finding a reference one (by matching).
REFERENCE_RADIUS_M = 5.0


def reference_report(
    est_pose, est_landmarks, est_ids, reference: GroundTruth, by_id: bool, radius: float = REFERENCE_RADIUS_M
) -> dict:
    """Trajectory and map error against a reference that is not ground truth (e.g. a batch
    smoother's solution), under keys that say so (``reference_*``).

    The pose error uses the steps with ``reference.pose_mask`` (no alignment; the reference
    and the filter share the first pose's frame). The map is paired with the reference
    **by landmark id** when ``by_id`` (known association: ``est_ids`` are the
    observations' ids, ``reference.landmark_ids`` the same id space; an estimated
    landmark whose id the reference lacks is spurious), else by the optimal one-to-one
    matching of :func:`match_landmarks` within ``radius``.

    Args:
        est_pose: (T, 3) estimated poses at the end of each step.
        est_landmarks: (K, 2) estimated landmarks; est_ids (K,) their ids.
        reference: :class:`GroundTruth` with ``pose`` (T, 3) and ``landmarks`` (L, 2).
        by_id: pair landmarks by id (True) or by matching (False).
        radius: the matching gate [m] (and the "within" distance counted in both cases).

    Returns:
        dict ``reference_pose_rmse_m``, ``reference_pose_max_m``,
        ``reference_pose_aligned_rmse_m`` (after the best rigid SE(2) alignment),
        ``reference_heading_rmse_deg``, ``reference_pose_n``, ``reference_map_rmse_m``,
        ``reference_map_mean_m``, ``reference_map_max_m`` (over the paired landmarks),
        ``reference_map_pairing`` (``"landmark id"`` or ``"one-to-one matching within R m"``),
        ``reference_landmarks`` (L), ``reference_landmarks_estimated`` (K finite),
        ``reference_landmarks_matched``, ``reference_landmarks_missed``,
        ``reference_landmarks_spurious``, ``reference_landmarks_within_m`` (paired within
        ``radius``) and ``reference_radius_m``.
    """
    est_pose = _poses(est_pose, "est_pose")
    est = _xy(est_landmarks, "est_landmarks")
    ids = np.asarray(est_ids).reshape(-1)
    if ids.shape[0] != est.shape[0]:
        raise ValueError(f"est_ids has {ids.shape[0]} rows, est_landmarks {est.shape[0]}")
    ref_lm = _xy(reference.landmarks, "reference.landmarks")
    out = {}
    r = ate_report(est_pose, reference)
    out.update(
        reference_pose_rmse_m=r["ate_rmse_m"],
        reference_pose_max_m=r["ate_max_m"],
        reference_pose_aligned_rmse_m=r["ate_aligned_rmse_m"],
        reference_heading_rmse_deg=r["ate_heading_rmse_deg"],
        reference_pose_n=r["ate_n"],
    )
    finite = np.all(np.isfinite(est), axis=1)
    if by_id:
        row_of = {int(v): i for i, v in enumerate(np.asarray(reference.landmark_ids).reshape(-1))}
        pairs, used = [], set()
        for a in np.flatnonzero(finite):
            b = row_of.get(int(ids[a]), -1)
            if b >= 0 and b not in used:
                pairs.append((int(a), b))
                used.add(b)
        errors = np.array([np.linalg.norm(est[a] - ref_lm[b]) for a, b in pairs])
        st = _stats(errors)
        matched, within = len(pairs), int(np.count_nonzero(errors <= radius))
        pairing = "landmark id"
    else:
        m = match_landmarks(est, ref_lm, radius=radius)
        st = {"rmse": m["rmse"], "mean": m["mean"], "max": m["max"]}
        matched = within = m["matched"]
        pairing = f"one-to-one matching within {radius:g} m"
    n_est = int(finite.sum())
    out.update(
        reference_map_rmse_m=st["rmse"],
        reference_map_mean_m=st["mean"],
        reference_map_max_m=st["max"],
        reference_map_pairing=pairing,
        reference_landmarks=int(ref_lm.shape[0]),
        reference_landmarks_estimated=n_est,
        reference_landmarks_matched=int(matched),
        reference_landmarks_missed=int(ref_lm.shape[0] - matched),
        reference_landmarks_spurious=int(n_est - matched),
        reference_landmarks_within_m=int(within),
        reference_radius_m=float(radius),
    )
    return out


def start_rotation(est, true, origin, radius: float = 1.0) -> dict:
    """How much of a map's error is one rotation about the start: the SLAM gauge.

    A filter that starts at a known position can build a map whose shape is right
    and whose frame is turned about the start, for instance by the heading error it
    carried into the map (nothing it observes fixes the frame's heading). This fits the one
    rotation about ``origin`` that best moves the matched estimates onto their true
    positions (least squares, closed form) and reports it with the RMSE that is left. Matching is
    :func:`match_landmarks` with ``radius``, made once, before the rotation.

    Args:
        est: (K, 2) estimated landmark positions.
        true: (L, 2) true landmark positions.
        origin: (2,) the centre of the rotation (the start position).
        radius: matching gate [m].

    Returns:
        dict with ``rotation_deg`` (the rotation that takes the estimates onto the
        truth, counter-clockwise positive, in (-180, 180]) and ``rotated_rmse_m``
        (the matched pairs' RMSE after it); both None without matches.
    """
    est = _xy(est, "est")
    true = _xy(true, "true")
    o = _origin(origin)
    m = match_landmarks(est, true, radius)
    if not m["matched"]:
        return {"rotation_deg": None, "rotated_rmse_m": None}
    return rotation_about(est[[p[0] for p in m["pairs"]]], true[[p[1] for p in m["pairs"]]], o)


def _origin(origin) -> np.ndarray:
    o = np.asarray(origin, dtype=np.float64).reshape(-1)
    if o.shape != (2,) or not np.all(np.isfinite(o)):
        raise ValueError(f"origin must be a finite (2,) position, got {origin!r}")
    return o


def rotation_about(est, true, origin) -> dict:
    """The one rotation about ``origin`` that best moves the paired points ``est`` onto ``true``
    (least squares, closed form), and the RMSE left after it. A positive angle means the
    estimate lies clockwise of the truth. Points at the origin carry no angle; if every ``est``
    point is there, the angle is 0.

    Args:
        est, true: (N, 2) finite paired positions (row i of one is row i of the other), N >= 1.
        origin: (2,) finite, the centre of the rotation.

    Returns:
        dict with ``rotation_deg`` (counter-clockwise positive, in (-180, 180]) and
        ``rotated_rmse_m``.
    """
    o = _origin(origin)
    a, b = _xy(est, "est") - o, _xy(true, "true") - o
    if a.shape != b.shape or not len(a):
        raise ValueError(f"est and true must be paired (N, 2) positions with N >= 1, got {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("est and true must be finite (drop the rows with no estimate or no truth first)")
    # argmin_th sum |R(th) a - b|^2: th = atan2(sum a x b, sum a . b)
    th = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b)))
    c, s = np.cos(th), np.sin(th)
    moved = a @ np.array([[c, -s], [s, c]]).T
    return {
        "rotation_deg": float(np.degrees(wrap_angle(th))),
        "rotated_rmse_m": float(np.sqrt(np.mean(np.sum((moved - b) ** 2, axis=1)))),
    }


# --------------------------------------------------------------------------- consistency


def nees(err, cov) -> np.ndarray:
    """Normalised (estimation / innovation) error squared ``e^T P^-1 e``.

    Works for NEES and NIS alike. Angle components must already be wrapped by
    the caller. Uses a linear solve, not an inverse. Rows with any non-finite
    entry in ``err`` or ``cov`` give NaN, and so do rows whose covariance is
    numerically singular (reciprocal condition number below 1e-12, e.g. an
    exactly known initial pose) or not positive definite (a float32 run's
    near-zero covariance can round to a negative eigenvalue, and its "NEES"
    to a negative number): NEES is undefined there.

    Args:
        err: (T, d) errors (estimate minus truth, or innovations).
        cov: (T, d, d) covariances.

    Returns:
        (T,) float64.
    """
    err = np.asarray(err, dtype=np.float64)
    cov = np.asarray(cov, dtype=np.float64)
    if err.ndim != 2 or cov.shape != err.shape + (err.shape[1],):
        raise ValueError(f"err must be (T, d) and cov (T, d, d); got {err.shape}, {cov.shape}")
    out = np.full(err.shape[0], np.nan)
    ok = np.all(np.isfinite(err), axis=1) & np.all(np.isfinite(cov), axis=(1, 2))
    if ok.any():
        c = cov[ok]
        lam = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, 1, 2)))  # ascending
        ok[ok] = (lam[:, 0] > 0.0) & (lam[:, 0] > 1e-12 * lam[:, -1])  # PD, rcond = lam_min / lam_max
    if ok.any():
        e = err[ok]
        x = np.linalg.solve(cov[ok], e[:, :, None])[:, :, 0]
        out[ok] = np.sum(e * x, axis=1)
    return out


def chi2_bounds(dof: int, n_runs: int = 1, alpha: float = 0.05) -> tuple[float, float]:
    """Two-sided ``1 - alpha`` acceptance interval for an averaged NEES / NIS.

    The average of ``n_runs`` independent chi-square(``dof``) values is
    chi-square(``n_runs * dof``) / ``n_runs``.

    Args:
        dof: degrees of freedom of one value (state or measurement dimension).
        n_runs: number of values averaged (Monte Carlo runs).
        alpha: total tail probability.

    Returns:
        (lo, hi) Python floats:
        ``chi2.ppf(alpha/2, n_runs*dof)/n_runs``, ``chi2.ppf(1-alpha/2, n_runs*dof)/n_runs``.
    """
    dof, n_runs = int(dof), int(n_runs)
    if dof < 1 or n_runs < 1:
        raise ValueError(f"dof and n_runs must be >= 1, got {dof}, {n_runs}")
    k = n_runs * dof
    return (
        float(chi2.ppf(alpha / 2.0, k) / n_runs),
        float(chi2.ppf(1.0 - alpha / 2.0, k) / n_runs),
    )


def pose_nees(est_pose, est_cov, truth: GroundTruth, return_dof: bool = False):
    """Per-step pose NEES against ground truth.

    * steps with ``pose_mask`` and ``heading_mask``: 3-dof NEES of
      ``(dx, dy, wrap(dtheta))`` with the full 3x3 covariance;
    * steps with ``pose_mask`` only (e.g. GPS, no heading truth): 2-dof position
      NEES with the 2x2 position block of the covariance;
    * steps without ``pose_mask``: NaN.

    Because the dof can differ between steps, compare each group with its own
    :func:`chi2_bounds` (``return_dof=True`` gives the per-step dof).

    Args:
        est_pose: (T, 3) estimated poses.
        est_cov: (T, 3, 3) estimated pose covariances.
        truth: :class:`GroundTruth` with ``pose`` (T, 3).
        return_dof: also return the per-step dof.

    Returns:
        (T,) float64 NEES (NaN without truth); with ``return_dof`` the tuple
        ``(nees (T,), dof (T,) int: 3, 2, or 0 without truth)``.
    """
    est_pose = _poses(est_pose, "est_pose")
    true_pose = _poses(truth.pose, "truth.pose")
    est_cov = np.asarray(est_cov, dtype=np.float64)
    t = est_pose.shape[0]
    if true_pose.shape[0] != t or est_cov.shape != (t, 3, 3):
        raise ValueError(f"est_pose {est_pose.shape}, est_cov {est_cov.shape}, truth.pose {true_pose.shape} disagree")
    pmask = np.asarray(truth.pose_mask, dtype=bool)
    full = pmask & np.asarray(truth.heading_mask, dtype=bool)
    pos = pmask & ~full
    err = est_pose - true_pose
    err[:, 2] = wrap_angle(err[:, 2])
    out = np.full(t, np.nan)
    if full.any():
        out[full] = nees(err[full], est_cov[full])
    if pos.any():
        out[pos] = nees(err[pos, :2], est_cov[pos][:, :2, :2])
    if return_dof:
        dof = np.where(full, 3, np.where(pos, 2, 0)).astype(int)
        return out, dof
    return out


def pose_nees_main(est_pose, est_cov, truth: GroundTruth) -> tuple[np.ndarray, int]:
    """The per-step pose NEES that ``summary.json`` tests: :func:`pose_nees` on the steps of
    the largest dof present (3 with heading truth, else 2), NaN elsewhere.

    Returns ``(nees (T,), dof)``; dof is 2 when no step has truth (all NaN then)."""
    n, dof = pose_nees(est_pose, est_cov, truth, return_dof=True)
    d = int(np.max(dof)) if np.any(dof > 0) else 2
    return np.where(dof == d, n, np.nan), d


def consistency_report(nees_values, dof: int, n_runs: Optional[int] = None, alpha: float = 0.05) -> dict:
    """Chi-square consistency check of a NEES / NIS sequence.

    ``nees_values`` is either (T,) per-step values, each already the average of
    ``n_runs`` runs (default ``n_runs=1``), or (R, T) values of R runs, which
    are averaged over runs here (``n_runs`` then defaults to, and must equal,
    R). Non-finite steps (e.g. NaN where no truth) are ignored.

    Args:
        nees_values: (T,) or (R, T) NEES values of ``dof`` dof.
        dof: degrees of freedom of one value.
        n_runs: runs averaged per step.
        alpha: total tail probability of the bounds.

    Returns:
        dict with
            ``mean``: mean of the per-step values (None if none is finite);
            ``lo``, ``hi``: per-step bounds :func:`chi2_bounds` (dof, n_runs);
            ``inside``: ``lo <= mean <= hi`` (False if no values);
            ``fraction_inside``: fraction of steps whose value lies in [lo, hi]
            (expected ~ 1 - alpha for a consistent filter; None if no values);
            ``n_steps``: number of finite steps used;
            ``avg_lo``, ``avg_hi``, ``avg_inside``: the stricter time-average
            test, bounds ``chi2_bounds(dof, n_runs * n_steps)`` for ``mean``
            (assumes independence over time; None / False if no values);
            ``dof``, ``n_runs``.
    """
    v = np.asarray(nees_values, dtype=np.float64)
    if v.ndim == 2:
        if n_runs is not None and int(n_runs) != v.shape[0]:
            raise ValueError(f"nees_values has {v.shape[0]} runs but n_runs={n_runs}")
        n_runs = v.shape[0]
        v = v.mean(axis=0)  # NaN in any run -> NaN step, ignored below
    elif v.ndim == 1:
        n_runs = 1 if n_runs is None else int(n_runs)
    else:
        raise ValueError(f"nees_values must be (T,) or (R, T), got {v.shape}")
    lo, hi = chi2_bounds(dof, n_runs, alpha)
    v = v[np.isfinite(v)]
    n = int(v.size)
    out = {"lo": lo, "hi": hi, "dof": int(dof), "n_runs": int(n_runs), "n_steps": n}
    if n == 0:
        out.update(mean=None, inside=False, fraction_inside=None, avg_lo=None, avg_hi=None, avg_inside=False)
        return out
    mean = float(np.mean(v))
    avg_lo, avg_hi = chi2_bounds(dof, n_runs * n, alpha)
    out.update(
        mean=mean,
        inside=bool(lo <= mean <= hi),
        fraction_inside=float(np.mean((v >= lo) & (v <= hi))),
        avg_lo=avg_lo,
        avg_hi=avg_hi,
        avg_inside=bool(avg_lo <= mean <= avg_hi),
    )
    return out
