"""What a run reports: the final map, ``summary.json``'s numbers and the terminal table."""

from __future__ import annotations

from typing import Optional

import numpy as np

from dslam import metrics
from dslam.data.stream import Sequence
from dslam.filter.state import DECISION_NAMES, UPDATE, FilterResult


def final_map(result: FilterResult):
    """Active landmarks: (K, 2) means, (K, 2, 2) covariances, (K,) ids."""
    st = result.final
    active = np.asarray(st.active)
    N = active.shape[0]
    lms = np.asarray(st.mean)[3:].reshape(N, 2)[active]
    cov = np.asarray(st.cov)[3:, 3:].reshape(N, 2, N, 2)
    covs = np.stack([cov[j, :, j, :] for j in np.nonzero(active)[0]]) if active.any() else np.zeros((0, 2, 2))
    return lms, covs, np.asarray(st.ids)[active]


def summarize(seq: Sequence, result: FilterResult, runtime_s: float, compile_s: Optional[float] = None,
              match_radius: float = 1.0) -> dict:
    """``summary.json`` content: accuracy, consistency, association counts, timing."""
    pose = np.asarray(result.out.pose, np.float64)
    pose_cov = np.asarray(result.out.pose_cov, np.float64)
    lms, _, _ = final_map(result)
    dec = np.asarray(result.out.decision)
    nis = np.asarray(result.out.nis, np.float64)
    s: dict = {"dataset": seq.name, "steps": int(pose.shape[0])}
    none_keys = ["ate_rmse_m", "ate_max_m", "ate_last30_rmse_m", "ate_last30_aligned_rmse_m", "ate_aligned_rmse_m", "ate_aligned_max_m", "ate_heading_rmse_deg",
                 "landmark_rmse_m", "landmark_mean_m", "landmark_max_m", "landmark_aligned_rmse_m",
                 "landmarks_true", "landmarks_matched", "landmarks_missed", "landmarks_spurious",
                 "nees_mean", "nees_lo", "nees_hi", "nees_inside", "nees_last30_mean", "nees_last30_inside"]
    s.update({k: None for k in none_keys})
    truth = seq.truth
    if truth is not None and truth.pose_mask.any():
        s.update(metrics.ate_report(pose, truth))
        T = pose.shape[0]
        last30 = np.arange(T) >= T - int(round(0.3 * T))   # the car park's held-out part, as split_points cuts it
        tail = truth._replace(pose_mask=truth.pose_mask & last30)
        if tail.pose_mask.any():
            r = metrics.ate_report(pose, tail)
            s.update(ate_last30_rmse_m=r["ate_rmse_m"], ate_last30_aligned_rmse_m=r["ate_aligned_rmse_m"])
        n, d = metrics.pose_nees_main(pose, pose_cov, truth)
        rep = metrics.consistency_report(n, dof=d)         # NaN steps (no truth of that dof) are ignored
        s.update(nees_mean=rep["mean"], nees_lo=rep["lo"], nees_hi=rep["hi"], nees_inside=rep["inside"],
                 nees_dof=d)
        if np.isfinite(n[last30]).any():
            rep = metrics.consistency_report(n[last30], dof=d)
            s.update(nees_last30_mean=rep["mean"], nees_last30_inside=rep["inside"])
    if truth is not None and len(truth.landmarks):
        s.update(metrics.landmark_report(lms, truth.landmarks, radius=match_radius))
    if seq.reference_landmarks is not None and len(seq.reference_landmarks):
        ref = metrics.landmark_report(lms, seq.reference_landmarks, radius=match_radius)
        s.update({"reference_" + k: v for k, v in ref.items()})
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
    s["runtime_s"] = float(runtime_s)
    s["compile_s"] = None if compile_s is None else float(compile_s)
    s["steps_per_s"] = float(pose.shape[0] / runtime_s) if runtime_s > 0 else None
    return s


SUMMARY_ROWS = [("steps", "steps", "{:d}"), ("ate_rmse_m", "ATE RMSE [m]", "{:.3f}"),
                ("ate_aligned_rmse_m", "ATE aligned [m]", "{:.3f}"),
                ("landmark_rmse_m", "landmark RMSE [m]", "{:.3f}"),
                ("landmarks_matched", "landmarks matched", "{:d}"),
                ("landmarks_true", "landmarks true", "{:d}"),
                ("landmarks_spurious", "landmarks spurious", "{:d}"),
                ("landmarks_estimated", "landmarks estimated", "{:d}"),
                ("nees_mean", "pose NEES mean", "{:.2f}"), ("nis_mean", "NIS mean", "{:.2f}"),
                ("obs_update", "updates", "{:d}"), ("obs_new", "new landmarks", "{:d}"),
                ("obs_ambiguous", "ambiguous", "{:d}"), ("obs_dropped", "dropped (full)", "{:d}"),
                ("obs_rejected", "rejected (outlier)", "{:d}"), ("obs_deferred", "deferred (new)", "{:d}"),
                ("obs_iterated", "iterated updates", "{:d}"),
                ("compile_s", "compile [s]", "{:.2f}"), ("runtime_s", "forward [s]", "{:.3f}")]


def format_summary(summary: dict) -> str:
    """A short two-column table for the terminal."""
    lines = []
    for key, label, fmt in SUMMARY_ROWS:
        v = summary.get(key)
        text = "-" if v is None else fmt.format(v)
        lines.append(f"  {label:<22} {text:>12}")
    return "\n".join(lines)
