"""Is a finished filter run numerically sound? A covariance that stopped being positive definite.

NaN/inf is caught by :func:`dslam.pipeline.execute.check_finite`; a filter can also go wrong
while staying finite: with a tiny measurement noise (``noise.range_std_m=1e-12``) the update
``P - K S K^T`` loses its positive definiteness to rounding, pose variances turn negative and
NIS (``nu^T S^-1 nu`` with an indefinite ``S``) goes hugely negative while every number is
finite. :func:`covariance_fault` finds that after a run, from what every run brings back:

- every step's (3, 3) pose covariance: no variance may be < 0 and the smallest eigenvalue
  of the symmetrised matrix at least ``-tol * max(|eigenvalue|, tiny)``;
- every NIS value of an update (decision UPDATE) must be >= ``-tol`` (a negative NIS needs an
  indefinite innovation covariance);
- the final joint covariance of the pose and the active landmarks (same eigenvalue test).

``tol`` is ``sqrt(eps)`` of the run's float type (about 3e-4 in float32, 1.5e-8 in float64):
far above rounding of a healthy covariance, far below the faults seen (variances of -1e3,
NIS of -5.8e23). ``dslam run``/``eval`` raise :class:`DivergedError` (exit 2 naming the step
and the fields to change); a sweep point gets the status ``diverged ...``; a training window
is reported as diverged by the trainer.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from dslam.data.stream import DataError
from dslam.filter.state import UPDATE

#: The config fields whose values usually cause a non-positive-definite covariance.
FIX_HINT = (
    "raise noise.range_std_m / noise.bearing_std_deg (a measurement noise near zero makes the "
    "update lose positive definiteness to rounding)"
)


class DivergedError(DataError, FloatingPointError):
    """(exit 2 like every DataError; a FloatingPointError for older callers) The filter's covariance stopped being positive definite (or became non-finite)."""


def _tol(dtype) -> float:
    dt = np.dtype(dtype)
    if not np.issubdtype(dt, np.floating):
        dt = np.dtype(np.float64)
    return float(np.sqrt(np.finfo(dt).eps))


def _not_pd(mats: np.ndarray, tol: float) -> np.ndarray:
    """(..., n, n) -> (...) bool: not finite, a negative variance or an eigenvalue clearly below 0
    (positive semi-definite up to rounding passes: a variance of exactly 0 is a state known exactly)."""
    mats = np.asarray(mats, np.float64)
    if mats.shape[-1] == 0:
        return np.zeros(mats.shape[:-2], bool)
    diag = np.diagonal(mats, axis1=-2, axis2=-1)
    bad = ~np.isfinite(mats).all((-2, -1)) | (diag < 0).any(-1)  # exact zeros: a known value (init_std 0)
    ok = ~bad
    if ok.any():
        sym = 0.5 * (mats[ok] + np.swapaxes(mats[ok], -1, -2))
        ev = np.linalg.eigvalsh(sym)
        scale = np.maximum(np.abs(ev).max(-1), np.finfo(np.float64).tiny)
        bad[ok] = ev.min(-1) < -tol * scale
    return bad


def covariance_fault(result, t=None, dtype=None) -> Optional[str]:
    """None if the run's covariances are positive definite, else what went wrong first.

    Args:
        result: a :class:`~dslam.filter.state.FilterResult` (``out.pose_cov`` (T, 3, 3),
            ``out.nis`` (T, M) and ``out.decision`` (T, M) if present, ``final.cov`` (D, D),
            ``final.active`` (N,)).
        t: (T,) step times [s] for the message, or None.
        dtype: the run's float type (default: ``out.pose_cov``'s).
    """
    out = result.out
    pose_cov = np.asarray(out.pose_cov)
    tol_dtype = pose_cov.dtype if dtype is None else dtype
    tol = _tol(tol_dtype)

    def at(k: int) -> str:
        return f"step {k}" + ("" if t is None else f" (t={float(np.asarray(t)[k]):.3f} s)")

    bad = _not_pd(pose_cov.reshape(-1, 3, 3), tol)
    first_pose = int(np.argmax(bad)) if bad.any() else None
    first_nis = None
    if getattr(out, "nis", None) is not None and getattr(out, "decision", None) is not None:
        nis = np.asarray(out.nis, np.float64).reshape(pose_cov.shape[0], -1)
        dec = np.asarray(out.decision).reshape(nis.shape)
        neg = ((dec == UPDATE) & (nis < -tol)).any(1)
        if neg.any():
            first_nis = int(np.argmax(neg))
    if first_pose is not None and (first_nis is None or first_pose <= first_nis):
        k = first_pose
        var = np.diagonal(np.asarray(pose_cov[k], np.float64))
        return (
            f"the pose covariance is not positive definite from {at(k)} on "
            f"(variances {', '.join(f'{v:.3g}' for v in var)})"
        )
    if first_nis is not None:
        k = first_nis
        nis_k = np.asarray(out.nis, np.float64).reshape(pose_cov.shape[0], -1)[k]
        return (
            f"a negative NIS ({float(nis_k.min()):.3g}) at {at(k)}: the innovation covariance is not positive definite"
        )
    final = result.final
    if final is not None and getattr(final, "cov", None) is not None and np.ndim(final.cov) == 2:
        if state_not_pd(final, tol_dtype)[0]:
            return (
                f"the final joint covariance of the pose and its {int(np.asarray(final.active).sum())} "
                "landmarks is not positive definite"
            )
    return None


def state_not_pd(state, dtype=None) -> np.ndarray:
    """(B,) bool per lane of a batched :class:`~dslam.filter.state.SlamState` (``cov`` (B, D, D),
    ``active`` (B, N); unbatched: (1,)): the pose block or the joint covariance of the pose and the
    active landmarks is not positive (semi-)definite. A training window's state after its batch."""
    cov = np.asarray(state.cov)
    active = np.asarray(state.active, bool)
    tol = _tol(cov.dtype if dtype is None else dtype)
    if cov.ndim == 2:
        cov, active = cov[None], active[None]
    bad = _not_pd(cov[:, :3, :3], tol)
    for b in np.nonzero(~bad)[0]:
        j = np.nonzero(active[b])[0]
        idx = np.concatenate([np.arange(3), (3 + np.stack([2 * j, 2 * j + 1], 1)).reshape(-1)]).astype(int)
        bad[b] = _not_pd(cov[b][np.ix_(idx, idx)][None], tol)[0]
    return bad


def check_covariance(result, t, where: str, dtype=None) -> None:
    """Raise :class:`DivergedError` (``where``: what ran, e.g. "dataset 'sim' (float64)")."""
    fault = covariance_fault(result, t, dtype)
    if fault is not None:
        f32 = dtype is not None and np.dtype(dtype) == np.float32
        raise DivergedError(
            f"{where}: the filter diverged: {fault}; the numbers of this run would be "
            f"meaningless, so nothing was written. Fix: {FIX_HINT}"
            + (", or run with filter.dtype=float64" if f32 else "")
        )


# --------------------------------------------------------------------------- the inputs' face value

#: Ground truth covering less of the run than this (first to last truth time over the run's
#: duration), or with a hole longer than this fraction of the run, is reported as partial.
TRUTH_SPAN_MIN = 0.9
TRUTH_GAP_MAX = 0.1
#: The truth is inconsistent with the run on its face when the ATE RMSE exceeds the RMS spread of
#: the true positions about their mean (the estimate is further from the truth than the trajectory
#: is wide: a filter that tracked nothing, or the truth of another run), or the NEES mean exceeds
#: this many times its chi-square upper bound. Measured on the committed runs: ATE / spread at most
#: 0.35 (UTIAS Robot5 learned), NEES mean / bound at most 4.7; robot 2's truth under robot 1's run:
#: ATE 4.1 m against a spread of 2.5 m, NEES 7,139 (760 x the bound).
TRUTH_NEES_FACTOR = 100.0


def _report_counts(report: dict) -> dict:
    """The loader's report for summary.json: its counts and short values (not long arrays)."""
    out = {}
    for k, v in (report or {}).items():
        if isinstance(v, (bool, int, float, str, np.integer, np.floating, np.bool_)):
            out[str(k)] = v.item() if isinstance(v, np.generic) else v
        elif isinstance(v, (list, tuple, dict)) and len(v) <= 16:
            out[str(k)] = v
    return out


def input_checks(seq, summary: dict) -> dict:
    """summary.json keys that say how far the inputs can be trusted, with ``warnings`` (a list of
    sentences, empty when all is well; ``dslam run`` / ``eval`` print them).

    - ``data_report``: the loader's counts (every observation it dropped, by reason);
    - ``observations``: observations in the stream; none at all is a warning (dead reckoning only,
      e.g. an empty ``RobotN_Measurement.dat``);
    - ``truth_steps_fraction`` (steps with a true pose), ``truth_span_fraction`` (first to last
      truth time over the run), ``truth_max_gap_s``, ``truth_spread_m`` (RMS distance of the true
      positions from their mean); a warning when the truth is partial (:data:`TRUTH_SPAN_MIN`,
      :data:`TRUTH_GAP_MAX`) or inconsistent with the run on its face (:data:`TRUTH_NEES_FACTOR`).
    """
    out: dict = {"data_report": _report_counts(getattr(seq, "report", {})), "warnings": []}
    warn = out["warnings"]
    zm = np.asarray(seq.steps.z_mask, bool)
    out["observations"] = int(zm.sum())
    if not zm.any():
        rows = (seq.report or {}).get("measurement_rows")
        files = [f for f in (seq.meta or {}).get("files", []) if "Measurement" in str(f)]
        what = f" (file {files[0]}: {rows} rows)" if files and rows is not None else ""
        warn.append(
            f"dataset '{seq.name}' has no observations{what}: the run is dead reckoning only, the map "
            "is empty and no map metric is computed"
        )
    truth = seq.truth
    mask = None if truth is None else np.asarray(truth.pose_mask, bool)
    if mask is not None and mask.any():
        t = np.asarray(seq.steps.t, np.float64)
        dur = float(t[-1] - t[0]) if t.size > 1 else 0.0
        tt = t[mask]
        gaps = np.diff(np.concatenate([[t[0]], tt, [t[-1]]]))
        span = float(tt[-1] - tt[0]) / dur if dur > 0 else 1.0
        p = np.asarray(truth.pose, np.float64)[mask, :2]
        spread = float(np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean()))
        out.update(
            truth_steps_fraction=float(mask.mean()),
            truth_span_fraction=span,
            truth_max_gap_s=float(gaps.max()),
            truth_spread_m=spread,
        )
        if span < TRUTH_SPAN_MIN or (dur > 0 and gaps.max() > TRUTH_GAP_MAX * dur):
            warn.append(
                f"the ground truth of '{seq.name}' covers only t={tt[0]:.2f}..{tt[-1]:.2f} s of the run's "
                f"{t[0]:.2f}..{t[-1]:.2f} s (largest gap {gaps.max():.2f} s): ATE and NEES are over "
                f"{int(mask.sum())} of {mask.size} steps only"
            )
        ate = summary.get("ate_rmse_m")
        nees, hi = summary.get("nees_mean"), summary.get("nees_hi")
        bad = []
        if ate is not None and spread > 0 and ate > spread:
            bad.append(f"the ATE RMSE ({ate:.3g} m) exceeds the spread of the true trajectory ({spread:.3g} m)")
        if nees is not None and hi and nees > TRUTH_NEES_FACTOR * hi:
            bad.append(f"the NEES mean ({nees:.4g}) is over {TRUTH_NEES_FACTOR:g} x its upper bound ({hi:.3g})")
        if bad:
            warn.append(
                f"the ground truth looks inconsistent with this run of '{seq.name}': {'; '.join(bad)}. "
                "Check that the truth file belongs to this robot and run (or the filter lost track)"
            )
    return out
