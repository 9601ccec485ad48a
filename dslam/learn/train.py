"""Train the filter's parameters through the filter (``dslam train``).

What is trained: the noise parameters (``net.learn_noise``) and every array of the
:class:`~dslam.learn.correction.Correction` (``net.motion / lag / measurement /
hetero``); the association gates and all static structure are not. The trainable
part is split off with ``eqx.partition`` and a boolean filter spec
(:func:`trainable_spec`).

One optimiser step = one minibatch of windows (:mod:`dslam.learn.windows`) run
through ``run_filter(..., chunk=...)`` under ``jax.vmap``, ``eqx.filter_value_and_grad``
of the weighted loss (:mod:`dslam.learn.losses`), ``clip_by_global_norm`` + Adam
times the learning rate of the configured schedule (evaluated on the host per step
and passed in as a scalar, so the compiled step does not depend on the schedule),
all in ONE ``eqx.filter_jit`` function (:func:`train_step`). With ``train.carry_state`` the filter state (and the
correction's aux) flows from each window into the next one of the same sequence
under ``stop_gradient`` (truncated back-propagation through time); otherwise every
window restarts at the reference pose with an empty map.

Validation (every epoch): a full forward run of every ``train.val_data`` sequence
and, with ``train.val_fraction``, of every training sequence with the loss masked to
its last ``val_fraction`` of steps (the state there comes from filtering the part
before it, as at test time). Early stopping monitors the validation loss (the
training loss if there is no validation data).

Files in the run folder: ``train_log.csv`` and ``loss_curve.png`` (rewritten
atomically every epoch), ``last.eqx`` (resume), ``checkpoint.eqx`` (best),
``config.yaml``, ``train_summary.json``.

Randomness: ``jax.random.PRNGKey(train.seed)`` is split into the MLP-initialisation
key and the loop key; the loop key is split once per epoch for the shuffling and
stored in ``last.eqx``, so ``--resume`` continues with exactly the same numbers.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import re
import time
from pathlib import Path
from typing import Any, Callable, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from dslam.config import replace_path, config_to_dict, dump_config, flat_keys
from dslam.data.stream import Sequence, Steps
from dslam.filter.build import build_model, dtype_of
from dslam.filter.scan import run_filter
from dslam.filter.state import init_state
from dslam.learn import checkpoint as ckpt
from dslam.learn.correction import input_scales, key_values, learned_values, make_correction
from dslam.learn.losses import Truth, active_terms, combine, loss_terms, sum_terms
from dslam.learn.windows import (WindowSet, auto_chunk, batch_size_of, epoch_plan, gather, group_windows,
                                 make_windows, truth_arrays)


class TrainingError(RuntimeError):
    """Training stopped (non-finite loss / gradient / state, bad resume)."""


# ------------------------------------------------------------------------ data


def load_spec(cfg, spec: str) -> Sequence:
    """A dataset by spec; ``sim`` or ``sim:SEED`` (another simulator seed) for the simulator."""
    from dslam.experiments.run import load_data
    return load_data(cfg, spec)


def train_specs(cfg) -> tuple:
    return tuple(cfg.train.train_data) or (cfg.data.spec,)


def split_points(T: int, train_fraction: float, val_fraction: float,
                 test_fraction: float = 0.0) -> tuple[int, int, int]:
    """(train stop, validation start, validation stop): train on [0, stop), validate on
    [val_start, val_stop); the last ``test_fraction`` [val_stop, T) is never touched."""
    val_stop = T - int(round(T * test_fraction))
    n_val = int(round(T * val_fraction))
    val_start = val_stop - n_val
    stop = min(int(math.floor(T * train_fraction)), val_start)
    if stop < 1:
        raise ValueError(f"train.train_fraction={train_fraction} / val_fraction={val_fraction} leave no "
                         f"training steps of {T}")
    return stop, val_start, val_stop


def to_jax_truth(tr: Truth, dtype) -> Truth:
    f = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    return Truth(f(tr.pose), jnp.asarray(tr.pose_mask, bool), jnp.asarray(tr.heading_mask, bool),
                 f(tr.landmarks), jnp.asarray(tr.landmark_ids, jnp.int32), jnp.asarray(tr.landmark_mask, bool),
                 jnp.asarray(tr.obs_mask, bool))


def to_jax_steps(steps, dtype):
    """Flat :class:`Steps` or ``GroupedSteps`` (any leading batch axes) -> JAX arrays."""
    if isinstance(steps, Steps):
        from dslam.experiments.run import to_jax_steps as tj
        return tj(steps, dtype, use_stream_cov=True)
    from dslam.filter.groups import to_device
    return to_device(steps, dtype)


def stream_for_filter(steps: Steps, group: bool):
    """A sequence's flat steps, regrouped for the filter if ``group`` (NumPy)."""
    if not group:
        return steps
    from dslam.filter.groups import group_steps
    return group_steps(steps)


def reference_poses(cfg, seq: Sequence, model) -> np.ndarray:
    """(T, 3) poses at which a re-initialised window starts: the ground truth where it
    is known (position where ``pose_mask``, heading where ``heading_mask``), else the
    untrained filter's estimate (one forward run, e.g. for GPS truth without heading)."""
    T = seq.steps.num_steps
    tr = seq.truth
    if tr is not None and tr.pose_mask.all() and tr.heading_mask.all():
        return np.asarray(tr.pose, np.float64)
    from dslam.experiments.run import execute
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
    steps: Any
    truth: Truth
    pose0: jnp.ndarray


@dataclasses.dataclass(frozen=True)
class ValWindows:
    """A validation sequence cut into re-initialised windows (``train.val_windows``):
    ``batches`` holds (steps, truth, pose0, reinit) device batches of those windows."""

    name: str
    batches: tuple


# ------------------------------------------------------------------------ model / optimiser


#: ``train.freeze`` groups -> the Correction fields they hold (``noise`` is the model's noise).
FREEZE_GROUPS = {"motion": ("u_gain", "u_offset", "u_net", "log_tau"),
                 "measurement": ("z_gain", "z_offset", "z_net", "z_rb"),
                 "hetero": ("q_net", "r_net")}


def trainable_spec(model, learn_noise: bool, freeze=()):
    """Boolean filter spec: the noise arrays (if ``learn_noise`` and not frozen) and the
    correction's arrays, less the ``freeze`` groups (see :data:`FREEZE_GROUPS`)."""
    spec = jax.tree_util.tree_map(lambda _: False, model)
    if learn_noise and "noise" not in freeze:
        spec = eqx.tree_at(lambda m: m.noise, spec, jax.tree_util.tree_map(eqx.is_inexact_array, model.noise))
    c = model.correction
    if c is not None:
        cs = jax.tree_util.tree_map(eqx.is_inexact_array, c)
        for g in freeze:
            for name in FREEZE_GROUPS.get(g, ()):
                if getattr(c, name) is not None:
                    cs = eqx.tree_at(lambda x: getattr(x, name), cs,
                                     jax.tree_util.tree_map(lambda _: False, getattr(c, name)))
        spec = eqx.tree_at(lambda m: m.correction, spec, cs)
    return spec


def lr_schedule(tc, total_steps: int) -> Callable:
    """Learning rate (a float) per optimiser step: linear warmup over ``warmup_steps``, then
    constant, cosine (to ``lr * lr_decay``) or exponential (``lr * lr_decay ** frac``)
    over the remaining steps of the whole run."""
    lr, warm, d = float(tc.lr), int(tc.warmup_steps), float(tc.lr_decay)
    span = max(int(total_steps) - warm, 1)
    kind = tc.lr_schedule

    def schedule(count) -> float:
        c = float(count)
        w = min(1.0, (c + 1.0) / warm) if warm > 0 else 1.0
        frac = min(max((c - warm) / span, 0.0), 1.0)
        if kind == "constant":
            f = 1.0
        elif kind == "cosine":
            f = d + (1.0 - d) * 0.5 * (1.0 + math.cos(math.pi * frac))
        elif kind == "exponential":
            f = d ** frac
        else:
            raise ValueError(f"train.lr_schedule: unknown schedule {kind!r}")
        return lr * w * f

    return schedule


def make_optimizer(clip_norm: float) -> optax.GradientTransformation:
    """clip_by_global_norm + Adam's scaling; the learning rate (:func:`lr_schedule`,
    evaluated on the host per step) multiplies the result in :func:`train_step`, so
    the compiled step does not depend on the schedule or the number of epochs."""
    return optax.chain(optax.clip_by_global_norm(float(clip_norm)), optax.scale_by_adam())


def optimiser_skeleton(header: dict, model_like):
    """An optimiser state skeleton for a checkpoint (structure only): the optimiser's state, or
    ``(its state, the parameter average)`` with ``train.ema_decay`` (see :func:`ema_update`)."""
    cfg = ckpt.config_from_text(header["config_yaml"])
    trainable, _ = eqx.partition(model_like, trainable_spec(model_like, cfg.net.learn_noise, cfg.train.freeze))
    opt = make_optimizer(cfg.train.clip_norm).init(trainable)
    return (opt, trainable) if cfg.train.ema_decay > 0 else opt


@eqx.filter_jit
def ema_update(ema, params, decay):
    """``decay * ema + (1 - decay) * params`` leaf by leaf (the trainable pytrees; ``decay`` a scalar)."""
    return jax.tree_util.tree_map(lambda e, p: decay * e + (1 - decay) * p, ema, params)


# ------------------------------------------------------------------------ the jitted step


@dataclasses.dataclass(frozen=True)
class StepSettings:
    """Static (hashable) settings of the jitted step."""

    loss: Any
    clip_norm: float
    chunk: Optional[int]
    mode: str
    terms: tuple              # loss terms with a non-zero weight


def _where_tree(c, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)


def window_terms(model, steps, truth, pose0, state0, aux0, reinit, chunk, mode, terms):
    """Loss terms of one window: re-initialised at ``pose0`` (empty map) if ``reinit``,
    else continuing from ``(state0, aux0)`` (under stop_gradient)."""
    dtype = model.noise.log_init_std.dtype
    fresh = init_state(pose0, model.noise.init_cov(), model.capacity, dtype, model.fej)
    s0 = _where_tree(reinit, fresh, jax.lax.stop_gradient(state0))
    a0 = _where_tree(reinit, model.init_aux(dtype), jax.lax.stop_gradient(aux0))
    res = run_filter(model, steps, pose0, state0=s0, chunk=chunk, aux0=a0)
    return loss_terms(res, truth, mode, terms), (res.final, res.aux)


def batch_loss(trainable, static, batch, carry, settings: StepSettings):
    model = eqx.combine(trainable, static)
    steps, truth, pose0, reinit = batch
    state0, aux0 = carry
    fn = lambda st, tr, p0, s0, a0, ri: window_terms(model, st, tr, p0, s0, a0, ri,  # noqa: E731
                                                      settings.chunk, settings.mode, settings.terms)
    args = (steps, truth, pose0, state0, aux0, reinit)
    if pose0.shape[0] == 1:  # one lane: no vmap (same numbers, a smaller program to compile)
        sq = lambda t: jax.tree_util.tree_map(lambda a: a[0], t)  # noqa: E731
        terms, finals = fn(*[sq(a) for a in args])
        finals = jax.tree_util.tree_map(lambda a: a[None], finals)
    else:
        terms, finals = jax.vmap(fn)(*args)
        terms = sum_terms(terms)
    total, parts = combine(terms, settings.loss)
    return total, (terms, parts, finals)


def _all_finite(tree):
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if eqx.is_inexact_array(x)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


@eqx.filter_jit
def train_step(trainable, static, opt_state, batch, carry, lr, settings: StepSettings):
    """One optimiser step on one minibatch with learning rate ``lr`` (a scalar array).
    Returns (trainable', opt_state', loss, term sums/counts, term means, final
    (state, aux) per lane, gradient norm, state finite)."""
    (loss, (terms, parts, finals)), grads = eqx.filter_value_and_grad(batch_loss, has_aux=True)(
        trainable, static, batch, carry, settings)
    opt = make_optimizer(settings.clip_norm)
    updates, opt_state = opt.update(grads, opt_state, trainable)
    updates = jax.tree_util.tree_map(lambda u: -lr * u, updates)
    new = eqx.apply_updates(trainable, updates)
    gleaves = [g for g in jax.tree_util.tree_leaves(grads) if eqx.is_inexact_array(g)]
    gnorm = jnp.sqrt(sum(jnp.sum(g ** 2) for g in gleaves))
    ok = _all_finite(finals[0].mean) & _all_finite(finals[0].cov)
    return new, opt_state, loss, terms, parts, jax.lax.stop_gradient(finals), gnorm, ok


@eqx.filter_jit
def eval_terms(model, steps, truth, pose0, mode: str, terms: tuple):
    """Forward run of a whole sequence: (loss terms, all poses finite)."""
    res = run_filter(model, steps, pose0)
    return loss_terms(res, truth, mode, terms), _all_finite(res.out.pose) & _all_finite(res.out.pose_cov)


# ------------------------------------------------------------------------ setup


@dataclasses.dataclass
class Setup:
    cfg: Any
    dtype: Any
    model: Any                # the initial model (skeleton + initial values)
    spec: Any
    windows: WindowSet
    val: list
    settings: StepSettings
    batch_size: int
    steps_per_epoch: int
    scales: Optional[dict]
    window: int
    length: int
    n_iter: int               # scan iterations per window (groups if grouped, else steps)
    train_names: tuple
    key: Any                  # loop key (after the MLP-initialisation split)


def freeze_association(cfg, seq: Sequence, log=print) -> Sequence:
    """``seq`` with the untrained filter's nearest-neighbour associations as known ids.

    Observations the filter updated with or initialised from keep their slot as id;
    ambiguous / dropped ones are masked out. No ground truth is used.
    """
    from dslam.experiments.run import execute
    from dslam.filter.state import NEW, UPDATE
    res, _, _ = execute(cfg, seq)
    dec = np.asarray(res.out.decision)
    slot = np.asarray(res.out.slot)
    keep = seq.steps.z_mask & ((dec == UPDATE) | (dec == NEW))
    z_id = np.where(keep, slot, -1).astype(np.int32)
    log(f"[train] {seq.name}: associations frozen from the untrained filter ({int(keep.sum())} of "
        f"{int(seq.steps.z_mask.sum())} observations kept, {int((dec == NEW).sum())} landmarks)")
    return dataclasses.replace(seq, steps=seq.steps._replace(z_id=z_id, z_mask=keep))


def prepare(cfg, train_seqs=None, val_seqs=None, scales: Optional[dict] = None, log=print) -> Setup:
    """Load data (unless given), build the initial model and the windows."""
    from dslam.experiments.run import enable_x64_if_needed
    enable_x64_if_needed(cfg)
    dtype = dtype_of(cfg)
    tc = cfg.train
    if train_seqs is None:
        train_seqs = [load_spec(cfg, s) for s in train_specs(cfg)]
    if val_seqs is None:
        val_seqs = [load_spec(cfg, s) for s in tc.val_data]
    if cfg.assoc.mode == "jcbb":
        from dslam.config import ConfigError
        raise ConfigError("assoc.mode = jcbb: training splits frames over the filter's groups, which the joint "
                          "search cannot take; train with assoc.mode known or nn and evaluate with "
                          "--set assoc.mode=jcbb (docs/jcbb.md)")
    model_cfg = cfg
    if tc.freeze_association and cfg.assoc.mode == "nn":
        train_seqs = [freeze_association(cfg, s, log) for s in train_seqs]
        val_seqs = [freeze_association(cfg, s, log) for s in val_seqs]
        model_cfg = replace_path(cfg, "assoc.mode", "known")
    U = None
    for s in list(train_seqs) + list(val_seqs):
        if s.control != cfg.motion.model:
            raise ValueError(f"dataset '{s.name}' provides '{s.control}' controls but motion.model is "
                             f"'{cfg.motion.model}'")
        if U is not None and s.steps.u.shape[1] != U:
            raise ValueError("training sequences disagree in the control dimension")
        U = s.steps.u.shape[1]
    key = jax.random.PRNGKey(tc.seed)
    k_init, key = jax.random.split(key)
    splits = [split_points(s.steps.num_steps, tc.train_fraction, tc.val_fraction, tc.test_fraction)
              for s in train_seqs]
    if tc.init_checkpoint is not None:
        # fine-tuning: the learned parts (and the correction's input scales) of a trained model
        if not Path(tc.init_checkpoint).is_file():
            raise FileNotFoundError(f"train.init_checkpoint: {tc.init_checkpoint} does not exist (give the "
                                    f"checkpoint.eqx of a finished run)")
        model, init_header, init_cfg = eval_model(model_cfg, tc.init_checkpoint,
                                                  against="this config (train.init_checkpoint)")
        if init_cfg.net.learn_noise and not cfg.net.learn_noise:
            # the fine-tuned checkpoint would hold the learned noise, but say net.learn_noise false,
            # and dslam eval would then run the config's noise instead
            raise ValueError(f"train.init_checkpoint: {tc.init_checkpoint} learned its noise (net.learn_noise "
                             f"true) but this config has net.learn_noise false; keep it true and put 'noise' "
                             f"in train.freeze to hold the learned noise fixed")
        scales = init_header["scales"]
        log(f"[train] starting from {tc.init_checkpoint} (epoch {init_header['epoch']}, trained on "
            f"{', '.join(init_header.get('train_data') or ['?'])})")
    else:
        if scales is None:
            scales = input_scales([dataclasses.replace(s, steps=s.steps.slice(0, stop))
                                   for s, (stop, _, _) in zip(train_seqs, splits)])
        corr = make_correction(cfg, scales, k_init, dtype)
        model = build_model(model_cfg, correction=corr).astype(dtype)
    if model.correction is None:
        scales = None
    spec = trainable_spec(model, cfg.net.learn_noise, tc.freeze)
    if not any(jax.tree_util.tree_leaves(spec)):
        raise ValueError("nothing to train: net.learn_noise is false or train.freeze holds 'noise', and every "
                         "net part is off or frozen (train.freeze)")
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
    n_iter = int(ws.steps.dt.shape[1])          # scan iterations per window (groups or steps)
    chunk = cfg.filter.chunk or auto_chunk(n_iter)
    if chunk >= n_iter:
        chunk = None                            # one chunk: a plain (per-step checkpointed) scan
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
    n_batches = len(epoch_plan(ws, tc.batch_size, tc.carry_state,
                               np.arange(len(ws.per_seq) if tc.carry_state else ws.null)))
    # the losses score the map as the config associates it: frozen ids are slot numbers of the untrained
    # run, not the truth's landmark ids, so the landmark term must match by position (nn) even then
    settings = StepSettings(loss=cfg.loss, clip_norm=float(tc.clip_norm), chunk=chunk, mode=cfg.assoc.mode,
                            terms=active_terms(cfg.loss))
    return Setup(cfg=cfg, dtype=dtype, model=model, spec=spec, windows=ws, val=val, settings=settings,
                 batch_size=B, steps_per_epoch=n_batches, scales=scales, window=window, length=length, n_iter=n_iter,
                 train_names=tuple(s.name for s in train_seqs), key=key)


def _val_set(seq: Sequence, name: str, start: int, dtype, cfg, group: bool, stop: Optional[int] = None) -> ValSet:
    from dslam.learn.windows import max_landmarks, stream_cov_policy
    keep_u, keep_z = stream_cov_policy([seq], cfg.noise.use_stream_cov)
    st = seq.steps._replace(u_cov=seq.steps.u_cov if keep_u else None, z_cov=seq.steps.z_cov if keep_z else None)
    # a validation segment [start, stop) of a training sequence: the filter runs from the start
    # to ``stop`` and no further (the held-out part after it is never run, so no term, the
    # innovation NLL and the final map included, can read it); its terms count [start, stop) only
    st = st if stop is None else st.slice(0, stop)
    tr = truth_arrays(seq, max_landmarks([seq]), 0, stop, mask_from=start, mask_to=stop)
    return ValSet(name=name, steps=to_jax_steps(stream_for_filter(st, group), dtype), truth=to_jax_truth(tr, dtype),
                  pose0=jnp.asarray(seq.pose0, dtype))


def _val_windows(seq: Sequence, window: int, length: int, cfg, model, dtype, batch_size: int,
                 group: bool) -> ValWindows:
    """``seq`` as re-initialised windows (at :func:`reference_poses`), in batches of ``batch_size``."""
    vw = make_windows([seq], window, length, [seq.steps.num_steps], [reference_poses(cfg, seq, model)],
                      cfg.noise.use_stream_cov)
    if group:
        vw = group_windows(vw)
    batches = []
    for idx, reinit, _ in epoch_plan(vw, batch_size, False, np.arange(vw.null)):   # in order, padded
        steps, truth, pose0 = gather(vw, idx)
        batches.append((to_jax_steps(steps, dtype), to_jax_truth(truth, dtype), jnp.asarray(pose0, dtype),
                        jnp.asarray(reinit, bool)))
    return ValWindows(name=f"{seq.name} (windows of {window})", batches=tuple(batches))


@eqx.filter_jit
def val_window_terms(model, batch, carry, settings: StepSettings):
    """Loss-term sums / counts of one batch of re-initialised validation windows, and
    whether every final state is finite."""
    trainable, static = eqx.partition(model, eqx.is_inexact_array)
    _, (terms, _, finals) = batch_loss(trainable, static, batch, carry, settings)
    return terms, _all_finite(finals[0].mean) & _all_finite(finals[0].cov)


def zero_carry(setup: Setup, model):
    return _zero_carry_b(model, setup.batch_size, setup.dtype)


def _zero_carry_b(model, B: int, dtype):
    s = init_state(jnp.zeros(3, dtype), jnp.zeros((3, 3), dtype), model.capacity, dtype, model.fej)
    a = model.init_aux(dtype)
    bc = lambda x: jnp.broadcast_to(x, (B,) + x.shape)  # noqa: E731
    return jax.tree_util.tree_map(bc, s), jax.tree_util.tree_map(bc, a)


def make_batch(setup: Setup, idx, reinit):
    steps, truth, pose0 = gather(setup.windows, idx)
    return (to_jax_steps(steps, setup.dtype), to_jax_truth(truth, setup.dtype),
            jnp.asarray(pose0, setup.dtype), jnp.asarray(reinit, bool))


def validate(setup: Setup, model) -> tuple:
    """(val loss or None, {term: mean}, finite) over every validation set."""
    if not setup.val:
        return None, {}, True
    total_terms = None
    finite = True

    def add(total, terms):
        return terms if total is None else {k: (total[k][0] + terms[k][0], total[k][1] + terms[k][1])
                                            for k in terms}

    for v in setup.val:
        if isinstance(v, ValWindows):
            carry = _zero_carry_b(model, v.batches[0][2].shape[0], setup.dtype)   # unused: all re-initialised
            for batch in v.batches:
                terms, ok = val_window_terms(model, batch, carry, setup.settings)
                finite &= bool(ok)
                total_terms = add(total_terms, terms)
            continue
        terms, ok = eval_terms(model, v.steps, v.truth, v.pose0, setup.settings.mode, setup.settings.terms)
        finite &= bool(ok)
        total_terms = add(total_terms, terms)
    loss, parts = combine(total_terms, setup.cfg.loss)
    return float(loss), {k: float(x) for k, x in parts.items()}, finite and bool(np.isfinite(float(loss)))


# ------------------------------------------------------------------------ files


def write_log(path, rows: list) -> None:
    if not rows:
        return
    fields = []
    for r in rows:
        for k in r:
            if k not in fields:
                fields.append(k)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})
    ckpt.atomic_write(path, buf.getvalue().encode("utf-8"))


def plot_curve(path, rows: list, title: str = "") -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dslam.io import save_figure
    ep = [r["epoch"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(ep, [r["train_loss"] for r in rows], "o-", label="train")
    vl = [r["val_loss"] for r in rows]
    if any(v is not None for v in vl):
        ax.plot(ep, [np.nan if v is None else v for v in vl], "s-", label="validation")
    tl = np.array([r["train_loss"] for r in rows] + [v for v in vl if v is not None], float)
    if tl.size and np.all(tl[np.isfinite(tl)] > 0):
        ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path)
    plt.close(fig)


def _fmt_values(kv: dict) -> str:
    parts = []
    for k, v in kv.items():
        if k.endswith("_scale_err"):
            parts.append(f"{k} {100 * v:+.2f}%")
        elif k.endswith("_bias"):
            parts.append(f"{k} {v:+.4g}")
        elif k == "lag_tau_s":
            parts.append(f"tau {v:.3f} s")
        elif k.startswith("range_scale_"):
            parts.append(f"range x{v:.3f} at {k[len('range_scale_'):-len('deg')]} deg")
    if not parts:
        parts = [f"{k} {v:.4g}" for k, v in kv.items()]
    return "  ".join(parts)


# ------------------------------------------------------------------------ resume checks

#: Config keys that may differ between a checkpoint and a resumed run.
RESUME_FREE = ("train.epochs", "train.patience", "output.root", "output.plots", "name")
#: Filter and association settings that change the filter a model was trained through (not its structure:
#: ``dslam eval`` may run another, and says so).
FILTER_VARIANT = ("filter.fej", "filter.iterations", "filter.iterate_when", "assoc.defer_new")
#: How the data are read (not the model): ``dslam eval`` runs the config's, and says so when the
#: checkpoint was trained on data read otherwise.
DATA_READING = ("data.laser_time_offset_s", "data.camera_time_offset_s", "data.drop_repeats_s",
                "data.odom_scale", "data.odom_shift_s")
#: Keys that define the learned structure: eval refuses a config that disagrees.
STRUCTURAL = ("net.motion", "net.measurement", "net.hetero", "net.lag", "net.residual", "net.affine",
              "net.clip_inputs", "net.range_bearing", "net.width", "net.depth", "motion.model")


def config_diff(a, b, ignore=()) -> list:
    fa, fb = flat_keys(a), flat_keys(b)
    return [k for k in fa if fa[k] != fb.get(k) and k not in ignore]


def _header(setup: Setup, kind: str, epoch: int, step: int, best: float, best_epoch: int, bad: int,
            history: list, stopped: Optional[str], model) -> dict:
    return {"kind": kind, "epoch": epoch, "step": step, "best_val": best, "best_epoch": best_epoch,
            "bad_epochs": bad, "stopped": stopped, "history": history, "config_yaml": ckpt.config_text(setup.cfg),
            "scales": setup.scales, "dtype": setup.cfg.filter.dtype, "train_data": list(setup.train_names),
            "learned": learned_values(model)}


# ------------------------------------------------------------------------ the loop


def train(cfg, out_dir=None, resume: bool = False, log: Callable = print, stop_after: Optional[int] = None,
          train_seqs=None, val_seqs=None, heartbeat: Optional[Callable[[str], None]] = None) -> dict:
    """Train; returns the train summary (also written to ``train_summary.json``).

    ``stop_after``: stop after this many epochs of this call (as if interrupted; the
    schedule still spans ``train.epochs``). ``train_seqs``/``val_seqs``: preloaded
    sequences instead of loading ``train.train_data``/``train.val_data``. ``heartbeat(what)``
    is called at every optimiser step and around every validation run (see
    :mod:`dslam.learn.watchdog`).
    """
    beat = heartbeat if heartbeat is not None else (lambda what: None)
    out = Path(out_dir) if out_dir is not None else Path(cfg.output.root) / cfg.name
    last_path, best_path = out / ckpt.LAST, out / ckpt.BEST
    header = None
    if resume:
        if not last_path.exists():
            raise FileNotFoundError(f"--resume: no {last_path} to resume from")
        header, _ = ckpt.read_header(last_path)
        ck_cfg = ckpt.config_from_text(header["config_yaml"], str(last_path))
        diff = config_diff(ck_cfg, cfg, ignore=RESUME_FREE)
        if diff:
            raise TrainingError(f"--resume: the config differs from the checkpoint's in {', '.join(diff)}; "
                                f"resume with the same config (or start a new run with another --out)")
    setup = prepare(cfg, train_seqs, val_seqs, scales=None if header is None else header["scales"], log=log)
    tc = cfg.train
    model0 = setup.model
    trainable, static = eqx.partition(model0, setup.spec)
    opt_state = make_optimizer(tc.clip_norm).init(trainable)
    ema = trainable if tc.ema_decay > 0 else None       # the parameter average (validated and kept)
    key = setup.key
    epoch, step, best, best_epoch, bad, history, stopped = 0, 0, math.inf, 0, 0, [], None
    if header is not None:
        opt_like = opt_state if ema is None else (opt_state, ema)
        _, model_r, opt_r, key = ckpt.load(last_path, model0, opt_like, key)
        opt_state, ema = (opt_r, None) if ema is None else opt_r
        trainable, static = eqx.partition(model_r, setup.spec)
        epoch, step, bad = header["epoch"], header["step"], header["bad_epochs"]
        best = math.inf if header["best_val"] is None else header["best_val"]
        best_epoch, history, stopped = header["best_epoch"], header["history"], header["stopped"]
        log(f"[train] resuming {last_path} at epoch {epoch} (step {step}, best {best:.6g} at epoch {best_epoch})")
        if stopped is None and ck_cfg.train.epochs != tc.epochs:
            log(f"[train] note: train.epochs {ck_cfg.train.epochs} -> {tc.epochs}: the learning-rate schedule now "
                f"spans {tc.epochs} epochs, so the remaining steps differ from the run as it was started")
        if stopped == "finished" and epoch < tc.epochs:
            log(f"[train] extending the finished run from {epoch} to {tc.epochs} epochs (the learning-rate "
                f"schedule now spans {tc.epochs} epochs)")
            stopped = None
        if stopped:
            log(f"[train] the run had already finished ({stopped}); nothing to do")
            return _finish(out, setup, eqx.combine(trainable, static), history, best, best_epoch, stopped, log)
    else:
        if last_path.exists():
            log(f"[train] note: starting afresh in {out} (its previous run is overwritten; --resume continues it)")
            # all of it, last.eqx too: a fresh run that fails before its first epoch must not leave the old
            # run's last checkpoint to be named as its own or resumed in its place
            for p in (last_path, best_path, out / "train_log.csv", out / "train_summary.json"):
                if p.exists():
                    p.unlink()
        out.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, out / "config.yaml")
    sched = lr_schedule(tc, setup.steps_per_epoch * tc.epochs)
    ws = setup.windows
    log(f"[train] {len(ws.per_seq)} sequence(s) {', '.join(setup.train_names)}: {ws.null} windows of "
        f"{setup.window} steps ({setup.n_iter} {'groups' if tc.group else 'scan steps'}, chunk "
        f"{setup.settings.chunk}), batch {setup.batch_size}, "
        f"{setup.steps_per_epoch} steps/epoch, carry_state={tc.carry_state}; "
        f"{len(setup.val)} validation set(s); {sum(x.size for x in jax.tree_util.tree_leaves(trainable))} "
        f"trainable parameters")
    n_this_call = 0
    while epoch < tc.epochs and stopped is None:
        if stop_after is not None and n_this_call >= stop_after:
            break
        epoch += 1
        t0 = time.perf_counter()
        key, k_ep = jax.random.split(key)
        n_perm = len(ws.per_seq) if tc.carry_state else ws.null
        perm = np.asarray(jax.random.permutation(k_ep, n_perm))
        plan = epoch_plan(ws, tc.batch_size, tc.carry_state, perm)
        carry = None
        sums = None
        for b, (idx, reinit, reset) in enumerate(plan):
            if reset or carry is None:
                carry = zero_carry(setup, eqx.combine(trainable, static))
            beat(f"epoch {epoch}, batch {b + 1} of {len(plan)}"
                 f"{' (compiling)' if n_this_call == 0 and b == 0 else ''}")
            batch = make_batch(setup, idx, reinit)
            lr = jnp.asarray(float(sched(step)), setup.dtype)
            new_tr, new_opt, loss, terms, parts, finals, gnorm, ok = train_step(
                trainable, static, opt_state, batch, carry, lr, setup.settings)
            lossf, gn = float(loss), float(gnorm)
            what = []
            if not np.isfinite(lossf):
                what.append("the loss")
            if not np.isfinite(gn):
                what.append("the gradient")
            if not bool(ok):
                what.append("the filter state")
            if not what and not bool(_all_finite(new_tr)):
                what.append("the updated parameters")
            if what:
                wins = ", ".join(f"{ws.names[ws.seq[i]]}[window {ws.index[i]}]" for i in idx if ws.seq[i] >= 0)
                good = f"{last_path} (epoch {epoch - 1})" if last_path.exists() else "none written yet"
                raise TrainingError(f"training stopped: NaN/inf in {' and '.join(what)} at epoch {epoch}, batch "
                                    f"{b + 1} of {len(plan)} ({wins}); loss={lossf}, grad norm={gn}; the last good "
                                    f"checkpoint is kept: {good}")
            trainable, opt_state, carry = new_tr, new_opt, finals
            if ema is not None:
                ema = ema_update(ema, trainable, jnp.asarray(tc.ema_decay, setup.dtype))
            step += 1
            sums = terms if sums is None else {k: (sums[k][0] + terms[k][0], sums[k][1] + terms[k][1])
                                               for k in terms}
        train_loss, train_parts = combine(sums, cfg.loss)
        train_loss = float(train_loss)
        model = eqx.combine(trainable if ema is None else ema, static)   # the model validated and kept
        beat(f"validation after epoch {epoch}")
        val_loss, val_parts, vfin = validate(setup, model)
        beat(f"checkpoints after epoch {epoch}")
        if not vfin:
            raise TrainingError(f"training stopped: NaN/inf in the validation run after epoch {epoch}; the last "
                                f"good checkpoint is kept: {last_path if last_path.exists() else 'none'}")
        secs = time.perf_counter() - t0
        monitored = val_loss if val_loss is not None else train_loss
        improved = monitored < best
        if improved:
            best, best_epoch, bad = monitored, epoch, 0
        else:
            bad += 1
        kv = key_values(model)
        row = {"epoch": epoch, "step": step, "train_loss": train_loss, "val_loss": val_loss,
               "lr": float(sched(step - 1)), "seconds": secs}
        row.update({f"train_{k}": float(v) for k, v in train_parts.items()})
        row.update({f"val_{k}": v for k, v in val_parts.items()})
        row.update({k: float(v) for k, v in kv.items()})
        history.append(row)
        if bad >= tc.patience:
            stopped = f"early stop: no improvement for {bad} epochs"
        elif epoch >= tc.epochs:
            stopped = "finished"
        if improved:
            ckpt.save(best_path, _header(setup, "best", epoch, step, best, best_epoch, bad, history, stopped,
                                         model), model, None, key)
        raw = model if ema is None else eqx.combine(trainable, static)
        ckpt.save(last_path, _header(setup, "last", epoch, step, best, best_epoch, bad, history, stopped, raw),
                  raw, opt_state if ema is None else (opt_state, ema), key)
        write_log(out / "train_log.csv", history)
        if cfg.output.plots:
            plot_curve(out / "loss_curve.png", history, title=f"{cfg.name}")
        vtxt = "-" if val_loss is None else f"{val_loss:.4e}"
        log(f"[train] epoch {epoch}/{tc.epochs}  train {train_loss:.4e}  val {vtxt}  lr {row['lr']:.2e}  "
            f"{secs:.1f} s  {_fmt_values(kv)}{'  *' if improved else ''}")
        n_this_call += 1
    if stopped is not None:
        log(f"[train] {stopped}; best {best:.6g} at epoch {best_epoch}")
    model = eqx.combine(trainable, static)
    return _finish(out, setup, model, history, best, best_epoch, stopped, log)


def _finish(out, setup, model, history, best, best_epoch, stopped, log) -> dict:
    from dslam.io import write_json
    best_model = model
    if (out / ckpt.BEST).exists():
        _, best_model, _ = ckpt.load_model(out / ckpt.BEST)
    summary = {"run_name": setup.cfg.name, "train_data": list(setup.train_names), "epochs_done": len(history),
               "best_epoch": best_epoch, "best_loss": best if math.isfinite(best) else None,
               "stopped": stopped, "steps_per_epoch": setup.steps_per_epoch, "window": setup.window,
               "scan_iterations": setup.n_iter, "chunk": setup.settings.chunk, "batch_size": setup.batch_size,
               "seconds_per_epoch": float(np.mean([r["seconds"] for r in history])) if history else None,
               "history": history, "learned_best": learned_values(best_model), "learned_last": learned_values(model),
               "config": config_to_dict(setup.cfg)}
    write_json(out / "train_summary.json", summary)
    return summary


# ------------------------------------------------------------------------ evaluation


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
    from dslam.experiments.run import enable_x64_if_needed
    enable_x64_if_needed(eval_cfg)
    header, trained, ck_cfg = ckpt.load_model(checkpoint_path)
    diff = [k for k in STRUCTURAL if flat_keys(ck_cfg)[k] != flat_keys(eval_cfg)[k]]
    if diff:
        fa, fb = flat_keys(ck_cfg), flat_keys(eval_cfg)
        detail = "; ".join(f"{k}: checkpoint {fa[k]!r} vs config {fb[k]!r}" for k in diff)
        raise ckpt.CheckpointError(f"{checkpoint_path}: the checkpoint's model structure disagrees with "
                                   f"{against}: {detail}")
    dtype = dtype_of(eval_cfg)
    base = build_model(eval_cfg, correction=None).astype(dtype)
    cast = lambda t: jax.tree_util.tree_map(  # noqa: E731
        lambda x: x.astype(dtype) if eqx.is_inexact_array(x) else x, t)
    # learned noise from the checkpoint; if the noise was not trained, the eval config's
    model = eqx.tree_at(lambda m: m.noise, base, cast(trained.noise)) if ck_cfg.net.learn_noise else base
    corr = None if trained.correction is None else cast(trained.correction)
    model = eqx.tree_at(lambda m: m.correction, model, corr, is_leaf=lambda x: x is None)
    return model, header, ck_cfg


def evaluate(cfg, checkpoint_path, spec: Optional[str] = None, out_dir=None, log: Callable = print) -> dict:
    """Run the trained filter on a dataset; writes summary.json (+ "learned"),
    trajectory.npz, config.yaml and map.png like ``dslam run``."""
    from dslam.experiments.run import enable_x64_if_needed, execute, format_summary, summarize, write_outputs
    enable_x64_if_needed(cfg)
    model, header, ck_cfg = eval_model(cfg, checkpoint_path)
    spec = spec or cfg.data.spec
    seq = load_spec(cfg, spec)
    # the filter variant is an evaluation choice, but the parameters were trained through one
    fc, fk = flat_keys(cfg), flat_keys(ck_cfg)
    for k in FILTER_VARIANT:
        if fk[k] != fc[k]:
            log(f"[eval] note: the checkpoint was trained with {k}={fk[k]}; this evaluation runs {k}={fc[k]}")
    for k in DATA_READING:
        if fk[k] != fc[k]:
            log(f"[eval] note: the checkpoint was trained on data read with {k}={fk[k]}; this evaluation reads "
                f"them with {k}={fc[k]}")
    ignored = [k for k in fc if k.startswith("noise.") and fc[k] != fk[k]] if ck_cfg.net.learn_noise else []
    if ignored:
        log(f"[eval] note: the checkpoint learned its noise (net.learn_noise), so this config's "
            f"{', '.join(ignored)} {'is' if len(ignored) == 1 else 'are'} not used (the learned values run: "
            f"summary.json 'learned' -> 'noise')")
    log(f"[eval] {checkpoint_path} (epoch {header['epoch']}) on {seq.name}: {seq.steps.num_steps} steps ...")
    result, runtime_s, compile_s = execute(cfg, seq, model=model)
    summary = summarize(seq, result, runtime_s, compile_s, assoc_mode=cfg.assoc.mode)
    summary["learned"] = learned_values(model)
    summary["checkpoint"] = {"path": str(checkpoint_path), "epoch": header["epoch"], "step": header["step"],
                             "best_val": header["best_val"], "train_data": header.get("train_data"),
                             "trained_filter": {k: fk[k] for k in FILTER_VARIANT}}
    if out_dir is None:
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", spec)
        out_dir = Path(cfg.output.root) / cfg.name / f"eval_{safe}"
    write_outputs(out_dir, cfg, seq, result, summary, plots=cfg.output.plots,
                  title=f"{cfg.name} (trained) on {seq.name}")
    log(format_summary(summary))
    log(f"[eval] wrote {out_dir}/ (summary.json, trajectory.npz, config.yaml{', map.png' if cfg.output.plots else ''})")
    return summary
