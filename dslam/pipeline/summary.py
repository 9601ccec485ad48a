"""What a run reports: the final map, ``summary.json``'s numbers and the terminal table."""

from __future__ import annotations

from typing import Optional

import numpy as np

from dslam import metrics
from dslam.data.stream import Sequence
from dslam.filter.state import DECISION_NAMES, UPDATE, FilterResult
from dslam.pipeline.health import input_checks


def final_map(result: FilterResult):
    """Active landmarks: (K, 2) means, (K, 2, 2) covariances, (K,) ids."""
    st = result.final
    active = np.asarray(st.active)
    N = active.shape[0]
    lms = np.asarray(st.mean)[3:].reshape(N, 2)[active]
    cov = np.asarray(st.cov)[3:, 3:].reshape(N, 2, N, 2)
    covs = np.stack([cov[j, :, j, :] for j in np.nonzero(active)[0]]) if active.any() else np.zeros((0, 2, 2))
    return lms, covs, np.asarray(st.ids)[active]


def map_to_truth_by_id(lms, ids, true_lms, true_ids, outlier_m: float = 1.0):
    """(R (2, 2), t (2,)) moving the estimated landmarks ``lms`` (K, 2) with ``ids`` (K,) onto the
    true ones (L, 2) with ``true_ids`` (L,) (least squares over the ids in both; refitted without
    the pairs more than ``outlier_m`` off), or None with fewer than 3 common ids."""
    idx = {int(i): j for j, i in enumerate(np.asarray(true_ids))}
    pairs = [(k, idx[int(i)]) for k, i in enumerate(np.asarray(ids)) if int(i) in idx]
    if len(pairs) < 3:
        return None
    a = np.asarray(lms, np.float64)[[p[0] for p in pairs]]
    b = np.asarray(true_lms, np.float64)[[p[1] for p in pairs]]
    r, t = metrics.umeyama_se2(a, b)
    res = np.linalg.norm(metrics.apply_se2(r, t, a) - b, axis=1)
    keep = res <= outlier_m
    if 3 <= keep.sum() < len(pairs):
        r, t = metrics.umeyama_se2(a[keep], b[keep])
    return r, t


def summarize(
    seq: Sequence,
    result: FilterResult,
    runtime_s: float,
    compile_s: Optional[float] = None,
    match_radius: float = 1.0,
    assoc_mode: Optional[str] = None,
) -> dict:
    """``summary.json`` content: accuracy, consistency, association counts, timing.

    Against a non-truth reference (``seq.reference``, e.g. Victoria Park's batch solution)
    the ``reference_*`` keys of :func:`dslam.metrics.reference_report`: the map is paired
    by landmark id when the association was known (``assoc_mode`` ``"known"``, or None,
    and every observation of the stream has an id), else by one-to-one matching.
    ``reference_status`` says which reference was used, or why there is none."""
    pose = np.asarray(result.out.pose, np.float64)
    pose_cov = np.asarray(result.out.pose_cov, np.float64)
    lms, _, lm_ids = final_map(result)
    dec = np.asarray(result.out.decision)
    nis = np.asarray(result.out.nis, np.float64)
    s: dict = {"dataset": seq.name, "steps": int(pose.shape[0])}
    none_keys = [
        "ate_rmse_m",
        "ate_max_m",
        "ate_last30_rmse_m",
        "ate_last30_aligned_rmse_m",
        "ate_aligned_rmse_m",
        "ate_aligned_max_m",
        "ate_heading_rmse_deg",
        "landmark_rmse_m",
        "landmark_mean_m",
        "landmark_max_m",
        "landmark_aligned_rmse_m",
        "landmarks_true",
        "landmarks_matched",
        "landmarks_missed",
        "landmarks_spurious",
        "nees_mean",
        "nees_lo",
        "nees_hi",
        "nees_inside",
        "nees_last30_mean",
        "nees_last30_inside",
    ]
    s.update({k: None for k in none_keys})
    truth = seq.truth
    if truth is not None and truth.pose_mask.any():
        s.update(metrics.ate_report(pose, truth))
        T = pose.shape[0]
        last30 = np.arange(T) >= T - int(round(0.3 * T))  # the car park's held-out part, as split_points cuts it
        tail = truth._replace(pose_mask=truth.pose_mask & last30)
        if tail.pose_mask.any():
            r = metrics.ate_report(pose, tail)
            s.update(ate_last30_rmse_m=r["ate_rmse_m"], ate_last30_aligned_rmse_m=r["ate_aligned_rmse_m"])
        n, d = metrics.pose_nees_main(pose, pose_cov, truth)
        rep = metrics.consistency_report(n, dof=d)  # NaN steps (no truth of that dof) are ignored
        s.update(nees_mean=rep["mean"], nees_lo=rep["lo"], nees_hi=rep["hi"], nees_inside=rep["inside"], nees_dof=d)
        if np.isfinite(n[last30]).any():
            rep = metrics.consistency_report(n[last30], dof=d)
            s.update(nees_last30_mean=rep["mean"], nees_last30_inside=rep["inside"])
    else:
        s["trajectory_metrics"] = "absent: the dataset has no robot ground truth (ATE and NEES are null, not computed)"
    if truth is not None and len(truth.landmarks) and not truth.pose_mask.any():
        # no robot truth: the map is in the start pose's frame, so it is moved onto the landmark truth
        # by the SE(2) transform of its landmarks matched by id (a robust fit: pairs more than 1 m off
        # after a first fit, e.g. a swapped pair in the file, are left out of the second)
        tr = map_to_truth_by_id(lms, lm_ids, truth.landmarks, truth.landmark_ids)
        if tr is not None:
            lms = metrics.apply_se2(tr[0], tr[1], lms)
            s["landmark_frame"] = "the map aligned onto the landmark truth by SE(2) on the landmark ids"
    if truth is not None and len(truth.landmarks):
        s.update(metrics.landmark_report(lms, truth.landmarks, radius=match_radius))
    if seq.reference is not None:
        zid, zm = np.asarray(seq.steps.z_id), np.asarray(seq.steps.z_mask, bool)
        by_id = assoc_mode in (None, "known") and bool(zm.any()) and bool((zid[zm] >= 0).all())
        s.update(metrics.reference_report(pose, lms, lm_ids, seq.reference, by_id=by_id))
    elif seq.reference_landmarks is not None and len(seq.reference_landmarks):
        ref = metrics.landmark_report(lms, seq.reference_landmarks, radius=match_radius)
        s.update({"reference_" + k: v for k, v in ref.items()})
    if "reference_status" in seq.meta:
        s["reference_status"] = seq.meta["reference_status"]
    upd = dec == UPDATE
    s["nis_mean"] = float(nis[upd].mean()) if upd.any() else None
    lo, hi = metrics.chi2_bounds(2, 1)
    s["nis_lo"], s["nis_hi"] = lo, hi
    s["landmarks_estimated"] = int(lms.shape[0])
    for code, name in enumerate(DECISION_NAMES):
        if name != "none":
            s[f"obs_{name}"] = int((dec == code).sum())
    it = result.out.iterated
    s["obs_iterated"] = None if it is None else int((np.asarray(it) > 0).sum())
    rec = result.out.recovered  # recover.enable: divergence recoveries
    s["recoveries"] = None if rec is None else int((np.asarray(rec) > 0).sum())
    s["runtime_s"] = float(runtime_s)
    s["compile_s"] = None if compile_s is None else float(compile_s)
    s["steps_per_s"] = float(pose.shape[0] / runtime_s) if runtime_s > 0 else None
    s.update(input_checks(seq, s))  # data_report, truth coverage, warnings
    return s


SUMMARY_ROWS = [
    ("steps", "steps", "{:d}"),
    ("ate_rmse_m", "ATE RMSE [m]", "{:.3f}"),
    ("ate_aligned_rmse_m", "ATE aligned [m]", "{:.3f}"),
    ("landmark_rmse_m", "landmark RMSE [m]", "{:.3f}"),
    ("landmarks_matched", "landmarks matched", "{:d}"),
    ("landmarks_true", "landmarks true", "{:d}"),
    ("landmarks_spurious", "landmarks spurious", "{:d}"),
    ("landmarks_estimated", "landmarks estimated", "{:d}"),
    ("reference_pose_rmse_m", "pose RMSE vs ref [m]", "{:.3f}"),
    ("reference_pose_max_m", "pose max vs ref [m]", "{:.3f}"),
    ("reference_map_rmse_m", "map RMSE vs ref [m]", "{:.3f}"),
    ("reference_landmarks_matched", "ref landmarks paired", "{:d}"),
    ("nees_mean", "pose NEES mean", "{:.2f}"),
    ("nis_mean", "NIS mean", "{:.2f}"),
    ("obs_update", "updates", "{:d}"),
    ("obs_new", "new landmarks", "{:d}"),
    ("obs_ambiguous", "ambiguous", "{:d}"),
    ("obs_dropped", "dropped (full)", "{:d}"),
    ("obs_rejected", "rejected (outlier)", "{:d}"),
    ("obs_deferred", "deferred (new)", "{:d}"),
    ("obs_iterated", "iterated updates", "{:d}"),
    ("recoveries", "recoveries", "{:d}"),
    ("compile_s", "compile [s]", "{:.2f}"),
    ("runtime_s", "forward [s]", "{:.3f}"),
]


def format_summary(summary: dict) -> str:
    """A short two-column table for the terminal."""
    lines = []
    for key, label, fmt in SUMMARY_ROWS:
        v = summary.get(key)
        text = "-" if v is None else fmt.format(v)
        lines.append(f"  {label:<22} {text:>12}")
    if summary.get("trajectory_metrics"):
        lines.append(f"  note: trajectory metrics {summary['trajectory_metrics']}")
    for w in summary.get("warnings") or ():
        lines.append(f"  warning: {w}")
    return "\n".join(lines)
