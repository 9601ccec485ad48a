"""Everything a training run needs before its first step: data, splits, the initial model, the
windows, the validation sets and the device batches (:func:`prepare` -> :class:`Setup`).

Validation (every epoch): a full forward run of every ``train.val_data`` sequence and, with
``train.val_fraction``, of every training sequence with the loss masked to its last
``val_fraction`` of steps (the state there comes from filtering the part before it, as at test
time); with ``train.val_windows`` the validation sequences are cut into re-initialised windows.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Optional, Union

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from dslam.config import Config, ConfigError, replace_path
from dslam.data.stream import Sequence, Steps
from dslam.device import to_device
from dslam.filter.build import build_model, dtype_of
from dslam.filter.groups import GroupedSteps, group_steps
from dslam.filter.model import SlamModel
from dslam.filter.state import NEW, UPDATE, init_state
from dslam.learn.correction import input_scales, make_correction
from dslam.learn.evaluation import eval_model
from dslam.learn.losses import Truth, active_terms
from dslam.learn.optim import trainable_spec
from dslam.learn.step import StepSettings
from dslam.models.base import has_correction
from dslam.learn.windows import (
    WindowSet,
    auto_chunk,
    batch_size_of,
    epoch_plan,
    gather,
    group_windows,
    make_windows,
    max_landmarks,
    stream_cov_policy,
    truth_arrays,
)
from dslam.pipeline.execute import enable_x64_if_needed, execute
from dslam.pipeline.load import load_data


# ------------------------------------------------------------------------ data


def load_spec(cfg, spec: str) -> Sequence:
    """A dataset by spec; ``sim`` or ``sim:SEED`` (another simulator seed) for the simulator."""
    return load_data(cfg, spec)


def train_specs(cfg) -> tuple:
    return tuple(cfg.train.train_data) or (cfg.data.spec,)


def split_points(
    T: int, train_fraction: float, val_fraction: float, test_fraction: float = 0.0
) -> tuple[int, int, int]:
    """(train stop, validation start, validation stop): train on [0, stop), validate on
    [val_start, val_stop); the last ``test_fraction`` [val_stop, T) is never touched."""
    val_stop = T - int(round(T * test_fraction))
    n_val = int(round(T * val_fraction))
    val_start = val_stop - n_val
    stop = min(int(math.floor(T * train_fraction)), val_start)
    if stop < 1:
        raise ValueError(
            f"train.train_fraction={train_fraction} / val_fraction={val_fraction} leave no training steps of {T}"
        )
    return stop, val_start, val_stop


def to_jax_truth(tr: Truth, dtype) -> Truth:
    """A (NumPy) :class:`Truth` -> JAX arrays (floats in ``dtype``; :func:`dslam.device.to_device`)."""
    return to_device(tr, dtype)


def to_jax_steps(steps, dtype):
    """Flat :class:`Steps` or ``GroupedSteps`` (any leading batch axes) -> JAX arrays."""
    return to_device(steps, dtype)


def stream_for_filter(steps: Steps, group: bool):
    """A sequence's flat steps, regrouped for the filter if ``group`` (NumPy)."""
    if not group:
        return steps
    return group_steps(steps)


def reference_poses(cfg, seq: Sequence, model) -> np.ndarray:
    """(T, 3) poses at which a re-initialised window starts: the ground truth where it
    is known (position where ``pose_mask``, heading where ``heading_mask``), else the
    untrained filter's estimate (one forward run, e.g. for GPS truth without heading)."""
    T = seq.steps.num_steps
    tr = seq.truth
    if tr is not None and tr.pose_mask.all() and tr.heading_mask.all():
        return np.asarray(tr.pose, np.float64)
    res, _, _ = execute(cfg, seq, model=model)
    ref = np.asarray(res.out.pose, np.float64).copy()
    if tr is not None:
        ref[tr.pose_mask, :2] = tr.pose[tr.pose_mask, :2]
        hm = tr.pose_mask & tr.heading_mask
        ref[hm, 2] = tr.pose[hm, 2]
    assert ref.shape == (T, 3)
    return ref


class ValSet(eqx.Module):
    """One validation run: a whole sequence, the loss masked to the validation steps."""

    name: str = eqx.field(static=True)
    steps: Union[Steps, GroupedSteps]
    truth: Truth
    pose0: jnp.ndarray


@dataclasses.dataclass(frozen=True)
class ValWindows:
    """A validation sequence cut into re-initialised windows (``train.val_windows``):
    ``batches`` holds (steps, truth, pose0, reinit) device batches of those windows."""

    name: str
    batches: tuple


# ------------------------------------------------------------------------ setup


@dataclasses.dataclass
class Setup:
    cfg: Config
    dtype: jnp.dtype
    model: SlamModel  # the initial model (skeleton + initial values)
    spec: SlamModel  # the same tree of booleans: True = trained (eqx.partition's filter spec)
    windows: WindowSet
    val: list
    settings: StepSettings
    batch_size: int
    steps_per_epoch: int
    scales: Optional[dict]
    window: int
    length: int
    n_iter: int  # scan iterations per window (groups if grouped, else steps)
    train_names: tuple
    key: jax.Array  # loop key (after the MLP-initialisation split)


def freeze_association(cfg, seq: Sequence, log=print) -> Sequence:
    """``seq`` with the untrained filter's nearest-neighbour associations as known ids.

    Observations the filter updated with or initialised from keep their slot as id;
    ambiguous / dropped ones are masked out. No ground truth is used.
    """
    res, _, _ = execute(cfg, seq)
    dec = np.asarray(res.out.decision)
    slot = np.asarray(res.out.slot)
    keep = seq.steps.z_mask & ((dec == UPDATE) | (dec == NEW))
    z_id = np.where(keep, slot, -1).astype(np.int32)
    log(
        f"[train] {seq.name}: associations frozen from the untrained filter ({int(keep.sum())} of "
        f"{int(seq.steps.z_mask.sum())} observations kept, {int((dec == NEW).sum())} landmarks)"
    )
    return dataclasses.replace(seq, steps=seq.steps._replace(z_id=z_id, z_mask=keep))


def prepare(cfg, train_seqs=None, val_seqs=None, scales: Optional[dict] = None, log=print) -> Setup:
    """Load data (unless given), build the initial model and the windows."""
    enable_x64_if_needed(cfg)
    dtype = dtype_of(cfg)
    tc = cfg.train
    if train_seqs is None:
        train_seqs = [load_spec(cfg, s) for s in train_specs(cfg)]
    if val_seqs is None:
        val_seqs = [load_spec(cfg, s) for s in tc.val_data]
    if cfg.assoc.mode == "jcbb":
        raise ConfigError(
            "assoc.mode = jcbb: training splits frames over the filter's groups, which the joint "
            "search cannot take; train with assoc.mode known or nn and evaluate with "
            "--set assoc.mode=jcbb (docs/jcbb.md)"
        )
    model_cfg = cfg
    if tc.freeze_association and cfg.assoc.mode == "nn":
        train_seqs = [freeze_association(cfg, s, log) for s in train_seqs]
        val_seqs = [freeze_association(cfg, s, log) for s in val_seqs]
        model_cfg = replace_path(cfg, "assoc.mode", "known")
    U = None
    for s in list(train_seqs) + list(val_seqs):
        if s.control != cfg.motion.model:
            raise ValueError(
                f"dataset '{s.name}' provides '{s.control}' controls but motion.model is '{cfg.motion.model}'"
            )
        if U is not None and s.steps.u.shape[1] != U:
            raise ValueError("training sequences disagree in the control dimension")
        U = s.steps.u.shape[1]
    key = jax.random.PRNGKey(tc.seed)
    k_init, key = jax.random.split(key)
    splits = [split_points(s.steps.num_steps, tc.train_fraction, tc.val_fraction, tc.test_fraction) for s in train_seqs]
    if tc.init_checkpoint is not None:
        # fine-tuning: the learned parts (and the correction's input scales) of a trained model
        if not Path(tc.init_checkpoint).is_file():
            raise FileNotFoundError(
                f"train.init_checkpoint: {tc.init_checkpoint} does not exist (give the "
                f"checkpoint.eqx of a finished run)"
            )
        model, init_header, init_cfg = eval_model(
            model_cfg, tc.init_checkpoint, against="this config (train.init_checkpoint)"
        )
        if init_cfg.net.learn_noise and not cfg.net.learn_noise:
            # the fine-tuned checkpoint would hold the learned noise, but say net.learn_noise false,
            # and dslam eval would then run the config's noise instead
            raise ValueError(
                f"train.init_checkpoint: {tc.init_checkpoint} learned its noise (net.learn_noise "
                f"true) but this config has net.learn_noise false; keep it true and put 'noise' "
                f"in train.freeze to hold the learned noise fixed"
            )
        scales = init_header["scales"]
        log(
            f"[train] starting from {tc.init_checkpoint} (epoch {init_header['epoch']}, trained on "
            f"{', '.join(init_header.get('train_data') or ['?'])})"
        )
    else:
        if scales is None:
            scales = input_scales(
                [dataclasses.replace(s, steps=s.steps.slice(0, stop)) for s, (stop, _, _) in zip(train_seqs, splits)]
            )
        corr = make_correction(cfg, scales, k_init, dtype)
        model = build_model(model_cfg, correction=corr).astype(dtype)
    if not has_correction(model):
        scales = None
    spec = trainable_spec(model, cfg.net.learn_noise, tc.freeze)
    if not any(jax.tree_util.tree_leaves(spec)):
        raise ValueError(
            "nothing to train: net.learn_noise is false or train.freeze holds 'noise', and every "
            "net part is off or frozen (train.freeze)"
        )
    stops = [stop for stop, _, _ in splits]
    window = min(tc.window, max(stops))
    length = window
    if tc.carry_state:  # only each sequence's first window is re-initialised (at its pose0)
        reference = [np.zeros((s.steps.num_steps, 3)) for s in train_seqs]
    else:
        reference = [reference_poses(cfg, s, model) for s in train_seqs]
    ws = make_windows(train_seqs, window, length, stops, reference, cfg.noise.use_stream_cov)
    if tc.group:
        ws = group_windows(ws)
    n_iter = int(ws.steps.dt.shape[1])  # scan iterations per window (groups or steps)
    chunk = cfg.filter.chunk or auto_chunk(n_iter)
    if chunk >= n_iter:
        chunk = None  # one chunk: a plain (per-step checkpointed) scan
    val = []
    for s in val_seqs:
        if tc.val_windows:
            val.append(_val_windows(s, window, length, cfg, model, dtype, tc.batch_size, tc.group))
        else:
            val.append(_val_set(s, s.name, 0, dtype, cfg, tc.group))
    for s, (_, vstart, vstop) in zip(train_seqs, splits):
        if vstart < vstop:
            val.append(_val_set(s, f"{s.name}[{vstart}:{vstop}]", vstart, dtype, cfg, tc.group, stop=vstop))
    B = batch_size_of(ws, tc.batch_size, tc.carry_state)
    n_batches = len(
        epoch_plan(ws, tc.batch_size, tc.carry_state, np.arange(len(ws.per_seq) if tc.carry_state else ws.null))
    )
    # the losses score the map as the config associates it: frozen ids are slot numbers of the untrained
    # run, not the truth's landmark ids, so the landmark term must match by position (nn) even then
    settings = StepSettings(
        loss=cfg.loss, clip_norm=float(tc.clip_norm), chunk=chunk, mode=cfg.assoc.mode, terms=active_terms(cfg.loss)
    )
    return Setup(
        cfg=cfg,
        dtype=dtype,
        model=model,
        spec=spec,
        windows=ws,
        val=val,
        settings=settings,
        batch_size=B,
        steps_per_epoch=n_batches,
        scales=scales,
        window=window,
        length=length,
        n_iter=n_iter,
        train_names=tuple(s.name for s in train_seqs),
        key=key,
    )


def _val_set(seq: Sequence, name: str, start: int, dtype, cfg, group: bool, stop: Optional[int] = None) -> ValSet:
    keep_u, keep_z = stream_cov_policy([seq], cfg.noise.use_stream_cov)
    st = seq.steps._replace(u_cov=seq.steps.u_cov if keep_u else None, z_cov=seq.steps.z_cov if keep_z else None)
    # a validation segment [start, stop) of a training sequence: the filter runs from the start
    # to ``stop`` and no further (the held-out part after it is never run, so no term, the
    # innovation NLL and the final map included, can read it); its terms count [start, stop) only
    st = st if stop is None else st.slice(0, stop)
    tr = truth_arrays(seq, max_landmarks([seq]), 0, stop, mask_from=start, mask_to=stop)
    return ValSet(
        name=name,
        steps=to_jax_steps(stream_for_filter(st, group), dtype),
        truth=to_jax_truth(tr, dtype),
        pose0=jnp.asarray(seq.pose0, dtype),
    )


def _val_windows(
    seq: Sequence, window: int, length: int, cfg, model, dtype, batch_size: int, group: bool
) -> ValWindows:
    """``seq`` as re-initialised windows (at :func:`reference_poses`), in batches of ``batch_size``."""
    vw = make_windows(
        [seq], window, length, [seq.steps.num_steps], [reference_poses(cfg, seq, model)], cfg.noise.use_stream_cov
    )
    if group:
        vw = group_windows(vw)
    batches = []
    for idx, reinit, _ in epoch_plan(vw, batch_size, False, np.arange(vw.null)):  # in order, padded
        steps, truth, pose0 = gather(vw, idx)
        batches.append(
            (
                to_jax_steps(steps, dtype),
                to_jax_truth(truth, dtype),
                jnp.asarray(pose0, dtype),
                jnp.asarray(reinit, bool),
            )
        )
    return ValWindows(name=f"{seq.name} (windows of {window})", batches=tuple(batches))


def zero_carry(setup: Setup, model):
    return _zero_carry_b(model, setup.batch_size, setup.dtype)


def _zero_carry_b(model, B: int, dtype):
    s = init_state(jnp.zeros(3, dtype), jnp.zeros((3, 3), dtype), model.capacity, dtype, model.fej)
    a = model.init_aux(dtype)
    bc = lambda x: jnp.broadcast_to(x, (B,) + x.shape)  # noqa: E731
    return jax.tree_util.tree_map(bc, s), jax.tree_util.tree_map(bc, a)


def make_batch(setup: Setup, idx, reinit):
    steps, truth, pose0 = gather(setup.windows, idx)
    return (
        to_jax_steps(steps, setup.dtype),
        to_jax_truth(truth, setup.dtype),
        jnp.asarray(pose0, setup.dtype),
        jnp.asarray(reinit, bool),
    )
