"""One filter run end to end: config -> data -> jit-compiled scan -> metrics -> files.

Shared by ``dslam run``, ``dslam eval``, sweeps and the figure scripts.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from dslam import metrics
from dslam.config import config_hash, dump_config
from dslam.data.stream import DataError, Sequence, Steps, validate_steps
from dslam.filter.build import build_model, dtype_of
from dslam.filter.groups import group_steps
from dslam.filter.groups import to_device as groups_to_device
from dslam.filter.scan import run_filter
from dslam.filter.state import DECISION_NAMES, FilterResult, UPDATE
from dslam.io import write_json, write_npz, write_tum


def enable_x64_if_needed(cfg) -> None:
    """float64 runs need JAX's x64 mode (harmless for float32 runs)."""
    jax.config.update("jax_enable_x64", True)


def load_data(cfg, spec: Optional[str] = None, seed: Optional[int] = None) -> Sequence:
    """The dataset named by ``spec`` (default ``cfg.data.spec``), checked against the config.

    ``data.max_time_s`` cuts every dataset, the simulator's included. A real dataset's
    observations outside ``[sensor.range_min_m, sensor.range_max_m]`` are dropped (the
    simulator's sensor span is ``sim.range_min_m`` / ``sim.range_max_m``; the number dropped
    here is ``seq.meta["range_gate_dropped"]``, always 0 for the car park, whose beacon
    extraction already keeps only that span). ``filter.max_obs`` sets the observation slots
    per step (:func:`~dslam.data.stream.set_max_obs`)."""
    import dataclasses

    from dslam.data.registry import check_dataset_only, load_sequence, truncate_sequence
    from dslam.data.stream import gate_ranges, set_max_obs
    spec = spec or cfg.data.spec
    m = re.fullmatch(r"sim(?::(\d+))?", spec)
    if m:                                   # "sim" or "sim:SEED" (another simulator seed)
        check_dataset_only(spec, cfg.data)  # (load_sequence checks the other datasets)
        from dslam.data.sim import simulate
        seq = simulate(cfg, seed=seed if m.group(1) is None else int(m.group(1)))
        seq.name = spec
        if cfg.data.max_time_s is not None:
            seq = truncate_sequence(seq, cfg.data.max_time_s)
    else:
        seq = load_sequence(spec, cfg.data, sensor_cfg=cfg.sensor)
        steps, n = gate_ranges(seq.steps, cfg.sensor.range_min_m, cfg.sensor.range_max_m)
        seq = dataclasses.replace(seq, steps=steps, meta=dict(seq.meta, range_gate_dropped=n))
    if cfg.filter.max_obs is not None:
        seq = dataclasses.replace(seq, steps=set_max_obs(seq.steps, cfg.filter.max_obs, where=f"dataset '{spec}'"))
    if seq.control != cfg.motion.model:
        raise DataError(f"dataset '{spec}' provides '{seq.control}' controls but motion.model is "
                        f"'{cfg.motion.model}': set --set motion.model={seq.control} (or use a config for this dataset)")
    validate_steps(seq.steps, where=f"dataset '{spec}'")
    return seq


def prepare_stream(steps: Steps, dtype, use_stream_cov: bool = True, grouped: bool = True,
                   whole_frames: bool = False):
    """NumPy steps -> what ``run_filter`` scans: grouped (fast, identical results) or flat, on device.
    ``whole_frames``: groups hold a whole frame (never split over groups), as ``assoc.mode: jcbb`` needs."""
    if not use_stream_cov:
        steps = steps._replace(u_cov=None, z_cov=None)
    if not grouped:
        return to_jax_steps(steps, dtype)
    group_obs = max(1, int(steps.z_mask.shape[1])) if whole_frames else None
    return groups_to_device(group_steps(steps, group_obs=group_obs), dtype)


def to_jax_steps(steps: Steps, dtype, use_stream_cov: bool = True) -> Steps:
    """NumPy steps -> JAX arrays (floats in ``dtype``); drops stream covariances if not used."""
    f = lambda a: None if a is None else jnp.asarray(a, dtype)  # noqa: E731
    return Steps(t=f(steps.t), dt=f(steps.dt), u=f(steps.u), z=f(steps.z),
                 z_mask=jnp.asarray(steps.z_mask, bool), z_id=jnp.asarray(steps.z_id, jnp.int32),
                 u_cov=f(steps.u_cov) if use_stream_cov else None,
                 z_cov=f(steps.z_cov) if use_stream_cov else None)


def compile_filter(model, steps: Steps, pose0, **kwargs):
    """Ahead-of-time compile ``run_filter`` for these shapes.

    Returns (fn(model, steps, pose0) -> FilterResult, compile_seconds).
    """
    params, static = eqx.partition(model, eqx.is_array)
    jitted = jax.jit(lambda p, s, p0: run_filter(eqx.combine(p, static), s, p0, **kwargs))
    t0 = time.perf_counter()
    compiled = jitted.lower(params, steps, pose0).compile()
    compile_s = time.perf_counter() - t0

    def fn(m, s, p0):
        return compiled(eqx.filter(m, eqx.is_array), s, p0)

    return fn, compile_s


def check_finite(result: FilterResult, steps: Steps, where: str) -> None:
    """Raise naming the first step whose pose or covariance is not finite."""
    pose = np.asarray(result.out.pose)
    cov = np.asarray(result.out.pose_cov).reshape(pose.shape[0], -1)
    bad = ~(np.isfinite(pose).all(1) & np.isfinite(cov).all(1))
    if bad.any():
        k = int(np.argmax(bad))
        from dslam.experiments.health import FIX_HINT, DivergedError
        raise DivergedError(f"{where}: the filter produced NaN/inf at step {k} (t={float(steps.t[k]):.3f} s). "
                            f"Fix: {FIX_HINT}")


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


def summarize(seq: Sequence, result: FilterResult, runtime_s: float, compile_s: Optional[float] = None,
              match_radius: float = 1.0, assoc_mode: Optional[str] = None) -> dict:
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
    else:
        s["trajectory_metrics"] = ("absent: the dataset has no robot ground truth (ATE and NEES are null, "
                                   "not computed)")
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
    s["runtime_s"] = float(runtime_s)
    s["compile_s"] = None if compile_s is None else float(compile_s)
    s["steps_per_s"] = float(pose.shape[0] / runtime_s) if runtime_s > 0 else None
    return s


def execute(cfg, seq: Sequence, model=None, state0=None):
    """Compile and run the filter of ``cfg`` (or ``model``) on ``seq``.

    Returns (result, runtime_s, compile_s) with NumPy-convertible JAX outputs.
    """
    enable_x64_if_needed(cfg)
    validate_steps(seq.steps, where=f"dataset '{seq.name}'")
    dtype = dtype_of(cfg)
    if model is None:
        model = build_model(cfg)
    model = model.astype(dtype)
    steps = prepare_stream(seq.steps, dtype, cfg.noise.use_stream_cov, grouped=not cfg.filter.full_cov,
                           whole_frames=cfg.assoc.mode == "jcbb")
    pose0 = jnp.asarray(seq.pose0, dtype)
    fn, compile_s = compile_filter(model, steps, pose0, full_cov=cfg.filter.full_cov)
    t0 = time.perf_counter()
    result = jax.block_until_ready(fn(model, steps, pose0))
    runtime_s = time.perf_counter() - t0
    check_finite(result, seq.steps, f"dataset '{seq.name}' ({cfg.filter.dtype})")
    from dslam.experiments.health import check_covariance      # finite is not enough: positive definite
    check_covariance(result, seq.steps.t, f"dataset '{seq.name}' ({cfg.filter.dtype})", dtype)
    return result, runtime_s, compile_s


def write_outputs(out_dir, cfg, seq: Sequence, result: FilterResult, summary: dict, plots: bool = True,
                  title: str = "") -> None:
    """Write summary.json, trajectory.npz, trajectory.tum (and groundtruth.tum where there is
    truth), config.yaml and map.png into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lms, lm_cov, ids = final_map(result)
    pose_cov = np.asarray(result.out.pose_cov, np.float64)
    arrays = dict(t=seq.steps.t, pose=np.asarray(result.out.pose, np.float64),
                  pose_cov_diag=np.diagonal(pose_cov, axis1=1, axis2=2), pose_cov=pose_cov,
                  landmarks=lms, landmark_ids=ids, landmark_cov=lm_cov,
                  decision=np.asarray(result.out.decision), nis=np.asarray(result.out.nis),
                  innov=np.asarray(result.out.innov), z_mask=seq.steps.z_mask)
    if result.out.iterated is not None:
        arrays["iterated"] = np.asarray(result.out.iterated)
    if seq.truth is not None:
        arrays.update(true_pose=seq.truth.pose, true_pose_mask=seq.truth.pose_mask,
                      true_heading_mask=seq.truth.heading_mask, true_landmarks=seq.truth.landmarks,
                      true_landmark_ids=seq.truth.landmark_ids)
    write_npz(out_dir / "trajectory.npz", **arrays)
    write_tum(out_dir / "trajectory.tum", seq.steps.t, arrays["pose"])      # for evo and other tools
    if seq.truth is not None and np.asarray(seq.truth.pose_mask).any():   # the steps ATE is computed over
        write_tum(out_dir / "groundtruth.tum", seq.steps.t, seq.truth.pose, mask=seq.truth.pose_mask)
    summary = dict(summary, config_hash=config_hash(cfg), run_name=cfg.name)
    write_json(out_dir / "summary.json", summary)
    dump_config(cfg, out_dir / "config.yaml")
    if seq.name == "carpark":
        from dslam.experiments.thesis_tables import match_to_original, table_5_2_markdown
        from dslam.io import write_text
        est, _ = match_to_original(lms)
        write_text(out_dir / "landmarks_thesis_order.csv", "beacon_row,x,y\n" + "".join(
            f"{i + 1},{x:.6f},{y:.6f}\n" for i, (x, y) in enumerate(est)))
        ate_txt = f"ATE against GPS: {summary['ate_rmse_m']:.3f} m RMSE (max {summary['ate_max_m']:.3f} m; " \
                  f"{summary['ate_aligned_rmse_m']:.3f} m after SE(2) alignment)." if summary.get("ate_rmse_m") else ""
        write_text(out_dir / "table_5_2.md", table_5_2_markdown(
            lms, label=cfg.name, note=f"Run `{cfg.name}` (config hash {config_hash(cfg)}), {summary['steps']} steps. "
                                      + ate_txt))
    if plots:
        from dslam.experiments.plots import plot_map
        t = seq.truth
        lm_true = None if t is None else t.landmarks
        rmse = summary.get("landmark_rmse_m")
        ate_ = summary.get("ate_rmse_m")
        rp, rm = summary.get("reference_pose_rmse_m"), summary.get("reference_map_rmse_m")
        sub = " ".join(x for x in [
            f"landmark RMSE {rmse:.3f} m" if rmse is not None else "",
            f"ATE {ate_:.3f} m" if ate_ is not None else "",
            f"vs reference: pose RMSE {rp:.2f} m" if rp is not None else "",
            f"map RMSE {rm:.2f} m" if rm is not None else ""] if x)
        ref = seq.reference
        plot_map(out_dir / "map.png", arrays["pose"], lms, lm_cov,
                 true_pose=None if t is None else t.pose, true_mask=None if t is None else t.pose_mask,
                 lm_true=lm_true, reference_lm=seq.reference_landmarks,
                 reference_pose=None if ref is None else ref.pose,
                 reference_mask=None if ref is None else ref.pose_mask,
                 title=(title or f"{cfg.name} on {seq.name}") + (f"  ({sub})" if sub else ""))


SUMMARY_ROWS = [("steps", "steps", "{:d}"), ("ate_rmse_m", "ATE RMSE [m]", "{:.3f}"),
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
    if summary.get("trajectory_metrics"):
        lines.append(f"  note: trajectory metrics {summary['trajectory_metrics']}")
    return "\n".join(lines)


def run_config(cfg, out_dir=None, spec: Optional[str] = None, model=None, log=print) -> dict:
    """Everything ``dslam run`` does; returns the summary dict."""
    seq = load_data(cfg, spec)
    log(f"[dslam] {seq.name}: {seq.steps.num_steps} steps, up to {seq.steps.max_obs} observations per step, "
        f"{int(seq.steps.z_mask.sum())} observations; compiling ({cfg.filter.dtype}) ...")
    result, runtime_s, compile_s = execute(cfg, seq, model=model)
    summary = summarize(seq, result, runtime_s, compile_s, assoc_mode=cfg.assoc.mode)
    out_dir = Path(out_dir) if out_dir is not None else Path(cfg.output.root) / cfg.name
    write_outputs(out_dir, cfg, seq, result, summary, plots=cfg.output.plots)
    log(format_summary(summary))
    log(f"[dslam] wrote {out_dir}/ (summary.json, trajectory.npz, trajectory.tum, config.yaml{', map.png' if cfg.output.plots else ''})")
    return summary
