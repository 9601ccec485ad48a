"""Evaluation of a trained model: the model a checkpoint and a config make, and ``dslam eval``."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Callable, Optional

import equinox as eqx
import jax

from dslam.config import flat_keys
from dslam.filter.build import build_model, dtype_of, effective_defer_new
from dslam.io import check_output_dir
from dslam.learn import checkpoint as ckpt
from dslam.learn.correction import learned_values
from dslam.models.base import NoCorrection
from dslam.pipeline.execute import enable_x64_if_needed, execute
from dslam.pipeline.load import load_data
from dslam.pipeline.outputs import write_outputs
from dslam.pipeline.summary import format_summary, summarize


#: Filter and association settings that change the filter a model was trained through (not its structure:
#: ``dslam eval`` may run another, and says so).
FILTER_VARIANT = ("filter.fej", "filter.iterations", "filter.iterate_when", "assoc.defer_new", "assoc.defer_new_known")


def trained_mode(ck_cfg) -> str:
    """The association mode the checkpoint was trained with (``train.freeze_association`` turns nn into known)."""
    if ck_cfg.train.freeze_association and ck_cfg.assoc.mode == "nn":
        return "known"
    return ck_cfg.assoc.mode


def trained_deferral(ck_cfg):
    """``assoc.defer_new`` as it acted in training (None: off), see :func:`effective_defer_new`."""
    return effective_defer_new(dataclasses.replace(ck_cfg.assoc, mode=trained_mode(ck_cfg)))


def _defer_words(f) -> str:
    return "off" if f is None else f"on (factor {f})"


#: How the data are read (not the model): ``dslam eval`` runs the config's, and says so when the
#: checkpoint was trained on data read otherwise.
DATA_READING = (
    "data.laser_time_offset_s",
    "data.camera_time_offset_s",
    "data.drop_repeats_s",
    "data.odom_scale",
    "data.odom_shift_s",
)


#: Keys that define the learned structure: eval refuses a config that disagrees.
STRUCTURAL = (
    "net.motion",
    "net.measurement",
    "net.hetero",
    "net.lag",
    "net.residual",
    "net.affine",
    "net.clip_inputs",
    "net.range_bearing",
    "net.width",
    "net.depth",
    "motion.model",
)


def eval_model(eval_cfg, checkpoint_path, against: str = "the evaluation config"):
    """(trained SlamModel for ``eval_cfg``, checkpoint header, checkpoint config).

    The learned parts come from the checkpoint (the correction; the noise parameters if
    the checkpoint's ``net.learn_noise``, else the eval config's); gates, capacity,
    geometry and association mode from ``eval_cfg``. Raises
    :class:`~dslam.learn.checkpoint.CheckpointError` if the two configs disagree in
    a structural key (:data:`STRUCTURAL`); the message calls ``eval_cfg`` ``against``.
    Switches on JAX's x64 mode first, so that a float64 config gets float64 parameters
    whoever calls it (without it they were read and built as float32, silently).
    """
    enable_x64_if_needed(eval_cfg)
    header, trained, ck_cfg = ckpt.load_model(checkpoint_path)
    diff = [k for k in STRUCTURAL if flat_keys(ck_cfg)[k] != flat_keys(eval_cfg)[k]]
    if diff:
        fa, fb = flat_keys(ck_cfg), flat_keys(eval_cfg)
        detail = "; ".join(f"{k}: checkpoint {fa[k]!r} vs config {fb[k]!r}" for k in diff)
        raise ckpt.CheckpointError(
            f"{checkpoint_path}: the checkpoint's model structure disagrees with {against}: {detail}"
        )
    dtype = dtype_of(eval_cfg)
    base = build_model(eval_cfg, correction=None).astype(dtype)
    cast = lambda t: jax.tree_util.tree_map(  # noqa: E731
        lambda x: x.astype(dtype) if eqx.is_inexact_array(x) else x, t
    )
    # learned noise from the checkpoint; if the noise was not trained, the eval config's
    model = eqx.tree_at(lambda m: m.noise, base, cast(trained.noise)) if ck_cfg.net.learn_noise else base
    model = eqx.tree_at(
        lambda m: m.correction, model, cast(trained.correction), is_leaf=lambda x: isinstance(x, NoCorrection)
    )  # a leafless node is replaced as a leaf
    return model, header, ck_cfg


def calibrated_config(cfg, header: dict, log: Optional[Callable] = None):
    """``cfg`` with a calibrated checkpoint's data-reading corrections applied: the command shift
    and scale in ``header['calibration']`` (``dslam calibrate``, or a study that wrote one: its
    ``method``) added to ``data.odom_shift_s`` and multiplied into ``data.odom_scale``. A checkpoint
    without a calibration returns ``cfg`` itself. ``log`` gets one note per correction applied."""
    cal = header.get("calibration") or {}
    by = cal.get("method") or "dslam calibrate"
    say = log if log is not None else (lambda _m: None)
    cal_shift = float(cal.get("odom_shift_s") or 0.0)
    if cal_shift != 0.0:  # a command time shift, a data-reading correction
        total = round((cfg.data.odom_shift_s + cal_shift) / 0.02) * 0.02
        cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, odom_shift_s=total))
        say(
            f"[eval] note: the checkpoint was calibrated by {by} on {cal.get('data')}: its recorded "
            f"commands are read {cal_shift:+.2f} s later (data.odom_shift_s = {total:+.2f} s)"
        )
    cal_scale = cal.get("odom_scale")
    if cal_scale is not None and tuple(float(x) for x in cal_scale) != (1.0, 1.0):
        # a command scale, a data-reading correction like the shift
        total_scale = tuple(float(a) * float(b) for a, b in zip(cfg.data.odom_scale, cal_scale))
        cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, odom_scale=total_scale))
        say(
            f"[eval] note: the checkpoint was calibrated by {by} on {cal.get('data')}: its recorded "
            f"odometry is read x{float(cal_scale[0]):.4f} (speed, or translation) / x{float(cal_scale[1]):.4f} "
            f"(turn rate, or rotation) (data.odom_scale = [{total_scale[0]:.4f}, {total_scale[1]:.4f}])"
        )
    return cfg


def evaluate(cfg, checkpoint_path, spec: Optional[str] = None, out_dir=None, log: Callable = print) -> dict:
    """Run the trained filter on a dataset; writes summary.json (+ "learned"),
    trajectory.npz, config.yaml and map.png like ``dslam run``."""
    enable_x64_if_needed(cfg)
    model, header, ck_cfg = eval_model(cfg, checkpoint_path)
    spec = spec or cfg.data.spec
    if out_dir is None:
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", spec)
        out_dir = Path(cfg.output.root) / cfg.name / f"eval_{safe}"
    out_dir = check_output_dir(out_dir)  # before the run, not after it
    asked_cfg = cfg  # as the caller asked: config.yaml is written from it (a rerun with it gets the same run)
    asked = flat_keys(cfg)
    cfg = calibrated_config(cfg, header, log)  # the checkpoint's own calibration, noted there
    seq = load_data(cfg, spec)
    # the filter variant is an evaluation choice, but the parameters were trained through one
    fc, fk = flat_keys(cfg), flat_keys(ck_cfg)
    for k in FILTER_VARIANT:
        if fk[k] != fc[k]:
            log(f"[eval] note: the checkpoint was trained with {k}={fk[k]}; this evaluation runs {k}={fc[k]}")
    # the deferral that acts depends on the association mode too (assoc.defer_new_known)
    trained_defer, eval_defer = trained_deferral(ck_cfg), effective_defer_new(cfg.assoc)
    if trained_defer != eval_defer and all(fk[k] == fc[k] for k in ("assoc.defer_new", "assoc.defer_new_known")):
        log(
            f"[eval] note: the checkpoint was trained with deferral {_defer_words(trained_defer)} "
            f"(assoc.mode {trained_mode(ck_cfg)}); this evaluation runs with it {_defer_words(eval_defer)} "
            f"(assoc.mode {cfg.assoc.mode}, assoc.defer_new_known={cfg.assoc.defer_new_known})"
        )
    for k in DATA_READING:
        if fk[k] != asked[k]:  # a difference the caller asked for (the calibration's is noted above)
            with_cal = f" ({fc[k]} with the checkpoint's calibration)" if fc[k] != asked[k] else ""
            log(
                f"[eval] note: the checkpoint was trained on data read with {k}={fk[k]}; this evaluation reads "
                f"them with {k}={asked[k]}{with_cal}"
            )
    ignored = [k for k in fc if k.startswith("noise.") and fc[k] != fk[k]] if ck_cfg.net.learn_noise else []
    if ignored:
        log(
            f"[eval] note: the checkpoint learned its noise (net.learn_noise), so this config's "
            f"{', '.join(ignored)} {'is' if len(ignored) == 1 else 'are'} not used (the learned values run: "
            f"summary.json 'learned' -> 'noise')"
        )
    log(f"[eval] {checkpoint_path} (epoch {header['epoch']}) on {seq.name}: {seq.steps.num_steps} steps ...")
    result, runtime_s, compile_s = execute(cfg, seq, model=model)
    summary = summarize(seq, result, runtime_s, compile_s, assoc_mode=cfg.assoc.mode)
    summary["learned"] = learned_values(model)
    summary["checkpoint"] = {
        "path": str(checkpoint_path),
        "epoch": header["epoch"],
        "step": header["step"],
        "best_val": header["best_val"],
        "train_data": header.get("train_data"),
        "trained_filter": {k: fk[k] for k in FILTER_VARIANT},
        # the assoc.defer_new that acted in training (None: no deferral), and the one that runs here
        "deferral": {"trained": trained_defer, "evaluated": eval_defer},
        # the data-reading corrections read from the header (calibrated_config); None: none
        "calibration": header.get("calibration"),
    }
    write_outputs(
        out_dir, asked_cfg, seq, result, summary, plots=cfg.output.plots, title=f"{cfg.name} (trained) on {seq.name}"
    )
    log(format_summary(summary))
    log(f"[eval] wrote {out_dir}/ (summary.json, trajectory.npz, config.yaml{', map.png' if cfg.output.plots else ''})")
    return summary
