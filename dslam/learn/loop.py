"""The training loop of ``dslam train``: epochs of optimiser steps, validation, early stopping,
checkpoints and the run's files.

Files in the run folder: ``train_log.csv`` and ``loss_curve.png`` (rewritten atomically every
epoch), ``last.eqx`` (resume), ``checkpoint.eqx`` (best), ``config.yaml``, ``train_summary.json``.
Early stopping monitors the validation loss (the training loss if there is no validation data).

Randomness: ``jax.random.PRNGKey(train.seed)`` is split into the MLP-initialisation key and the
loop key; the loop key is split once per epoch for the shuffling and stored in ``last.eqx``, so
``--resume`` continues with exactly the same numbers.
"""

from __future__ import annotations

import csv
import io
import math
import os
import shutil
import time
from pathlib import Path
from typing import Callable, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from dslam.config import config_to_dict, dump_config, flat_keys
from dslam.io import check_output_dir, save_figure, write_json
from dslam.learn import checkpoint as ckpt
from dslam.learn.correction import key_values, learned_values
from dslam.learn.losses import combine
from dslam.learn.optim import ema_update, lr_schedule, make_optimizer
from dslam.learn.setup import Setup, ValWindows, _zero_carry_b, make_batch, prepare, zero_carry
from dslam.learn.step import _all_finite, eval_terms, train_step, val_window_terms
from dslam.learn.windows import epoch_plan
from dslam.pipeline.health import state_not_pd
from dslam.pipeline.plots import pyplot


class TrainingError(RuntimeError):
    """Training stopped (non-finite loss / gradient / state, bad resume)."""


# ------------------------------------------------------------------------ validation


def validate(setup: Setup, model) -> tuple:
    """(val loss or None, {term: mean}, finite) over every validation set."""
    if not setup.val:
        return None, {}, True
    total_terms = None
    finite = True

    def add(total, terms):
        return terms if total is None else {k: (total[k][0] + terms[k][0], total[k][1] + terms[k][1]) for k in terms}

    for v in setup.val:
        if isinstance(v, ValWindows):
            carry = _zero_carry_b(model, v.batches[0][2].shape[0], setup.dtype)  # unused: all re-initialised
            for batch in v.batches:
                terms, ok = val_window_terms(model, batch, carry, setup.settings)
                finite &= bool(ok)
                total_terms = add(total_terms, terms)
            continue
        terms, ok = eval_terms(
            model,
            v.steps,
            v.truth,
            v.pose0,
            setup.settings.mode,
            setup.settings.terms,
            setup.settings.loss.innovation_outlier_nll,
        )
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
    plt = pyplot()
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
            parts.append(f"range x{v:.3f} at {k[len('range_scale_') : -len('deg')]} deg")
    if not parts:
        parts = [f"{k} {v:.4g}" for k, v in kv.items()]
    return "  ".join(parts)


# ------------------------------------------------------------------------ resume checks


#: Config keys that may differ between a checkpoint and a resumed run.
RESUME_FREE = ("train.epochs", "train.patience", "output.root", "output.plots", "name")


def config_diff(a, b, ignore=()) -> list:
    fa, fb = flat_keys(a), flat_keys(b)
    return [k for k in fa if fa[k] != fb.get(k) and k not in ignore]


def _header(
    setup: Setup,
    kind: str,
    epoch: int,
    step: int,
    best: float,
    best_epoch: int,
    bad: int,
    history: list,
    stopped: Optional[str],
    model,
) -> dict:
    return {
        "kind": kind,
        "epoch": epoch,
        "step": step,
        "best_val": best,
        "best_epoch": best_epoch,
        "bad_epochs": bad,
        "stopped": stopped,
        "history": history,
        "config_yaml": ckpt.config_text(setup.cfg),
        "scales": setup.scales,
        "dtype": setup.cfg.filter.dtype,
        "train_data": list(setup.train_names),
        "learned": learned_values(model),
    }


# ------------------------------------------------------------------------ the loop


def train(
    cfg,
    out_dir=None,
    resume: bool = False,
    log: Callable = print,
    stop_after: Optional[int] = None,
    train_seqs=None,
    val_seqs=None,
    heartbeat: Optional[Callable[[str], None]] = None,
) -> dict:
    """Train; returns the train summary (also written to ``train_summary.json``).

    ``stop_after``: stop after this many epochs of this call (as if interrupted; the
    schedule still spans ``train.epochs``). ``train_seqs``/``val_seqs``: preloaded
    sequences instead of loading ``train.train_data``/``train.val_data``. ``heartbeat(what)``
    is called at every optimiser step and around every validation run (see
    :mod:`dslam.learn.watchdog`).
    """
    beat = heartbeat if heartbeat is not None else (lambda what: None)
    out = check_output_dir(Path(out_dir) if out_dir is not None else Path(cfg.output.root) / cfg.name)
    aside = None  # the previous run, kept until this one has a checkpoint
    last_path, best_path = out / ckpt.LAST, out / ckpt.BEST
    header = None
    if resume:
        if not last_path.exists():
            raise FileNotFoundError(f"--resume: no {last_path} to resume from")
        header, _ = ckpt.read_header(last_path)
        ck_cfg = ckpt.config_from_text(header["config_yaml"], str(last_path))
        diff = config_diff(ck_cfg, cfg, ignore=RESUME_FREE)
        if diff:
            raise TrainingError(
                f"--resume: the config differs from the checkpoint's in {', '.join(diff)}; "
                f"resume with the same config (or start a new run with another --out)"
            )
    setup = prepare(cfg, train_seqs, val_seqs, scales=None if header is None else header["scales"], log=log)
    tc = cfg.train
    model0 = setup.model
    trainable, static = eqx.partition(model0, setup.spec)
    opt_state = make_optimizer(tc.clip_norm).init(trainable)
    ema = trainable if tc.ema_decay > 0 else None  # the parameter average (validated and kept)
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
            log(
                f"[train] note: train.epochs {ck_cfg.train.epochs} -> {tc.epochs}: the learning-rate schedule now "
                f"spans {tc.epochs} epochs, so the remaining steps differ from the run as it was started"
            )
        if stopped == "finished" and epoch < tc.epochs:
            log(
                f"[train] extending the finished run from {epoch} to {tc.epochs} epochs (the learning-rate "
                f"schedule now spans {tc.epochs} epochs)"
            )
            stopped = None
        if stopped:
            log(f"[train] the run had already finished ({stopped}); nothing to do")
            return _finish(out, setup, eqx.combine(trainable, static), history, best, best_epoch, stopped, log)
    else:
        if last_path.exists() or best_path.exists():
            # all of it, last.eqx too: a fresh run that fails before its first epoch must not leave the old
            # run's last checkpoint to be named as its own or resumed in its place; but it is not deleted
            # either until this run has written its first checkpoint (a crash before then loses nothing)
            aside = out / f"previous_run-{time.strftime('%Y%m%d-%H%M%S')}"
            k = 1
            while aside.exists():
                aside, k = out / f"previous_run-{time.strftime('%Y%m%d-%H%M%S')}-{k}", k + 1
            aside.mkdir(parents=True)
            for p in (
                last_path,
                best_path,
                out / "train_log.csv",
                out / "train_summary.json",
                out / "loss_curve.png",
                out / "config.yaml",
            ):
                if p.exists():
                    os.replace(p, aside / p.name)
            log(
                f"[train] note: starting afresh in {out}; its previous run is kept in {aside}/ until this run "
                f"writes its first checkpoint, then deleted (--resume continues a run instead)"
            )
        out.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, out / "config.yaml")
    sched = lr_schedule(tc, setup.steps_per_epoch * tc.epochs)
    ws = setup.windows
    log(
        f"[train] {len(ws.per_seq)} sequence(s) {', '.join(setup.train_names)}: {ws.null} windows of "
        f"{setup.window} steps ({setup.n_iter} {'groups' if tc.group else 'scan steps'}, chunk "
        f"{setup.settings.chunk}), batch {setup.batch_size}, "
        f"{setup.steps_per_epoch} steps/epoch, carry_state={tc.carry_state}; "
        f"{len(setup.val)} validation set(s); {sum(x.size for x in jax.tree_util.tree_leaves(trainable))} "
        f"trainable parameters"
    )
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
            beat(f"epoch {epoch}, batch {b + 1} of {len(plan)}{' (compiling)' if n_this_call == 0 and b == 0 else ''}")
            batch = make_batch(setup, idx, reinit)
            lr = jnp.asarray(float(sched(step)), setup.dtype)
            new_tr, new_opt, loss, terms, parts, finals, gnorm, ok = train_step(
                trainable, static, opt_state, batch, carry, lr, setup.settings
            )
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
            lanes = list(idx)
            if not what:  # finite but not positive definite: the window diverged
                div = state_not_pd(finals[0])
                if div.any():
                    what.append("the filter state (diverged: a covariance that is not positive definite)")
                    lanes = [i for i, d in zip(idx, div) if d]
            if what:
                wins = ", ".join(f"{ws.names[ws.seq[i]]}[window {ws.index[i]}]" for i in lanes if ws.seq[i] >= 0)
                good = f"{last_path} (epoch {epoch - 1})" if last_path.exists() else "none written yet"
                if aside is not None:
                    good += f" (the previous run of this folder is kept in {aside}/)"
                raise TrainingError(
                    f"training stopped: {'' if 'diverged' in what[-1] else 'NaN/inf in '}{' and '.join(what)} at epoch {epoch}, batch "
                    f"{b + 1} of {len(plan)} ({wins}); loss={lossf}, grad norm={gn}; the last good "
                    f"checkpoint is kept: {good}"
                )
            trainable, opt_state, carry = new_tr, new_opt, finals
            if ema is not None:
                ema = ema_update(ema, trainable, jnp.asarray(tc.ema_decay, setup.dtype))
            step += 1
            sums = terms if sums is None else {k: (sums[k][0] + terms[k][0], sums[k][1] + terms[k][1]) for k in terms}
        train_loss, train_parts = combine(sums, cfg.loss)
        train_loss = float(train_loss)
        model = eqx.combine(trainable if ema is None else ema, static)  # the model validated and kept
        beat(f"validation after epoch {epoch}{' (compiling)' if n_this_call == 0 else ''}")
        val_loss, val_parts, vfin = validate(setup, model)
        beat(f"checkpoints after epoch {epoch}")
        if not vfin:
            raise TrainingError(
                f"training stopped: NaN/inf or a covariance that is not positive definite in the "
                f"validation run after epoch {epoch}; the last good checkpoint is kept: "
                f"{last_path if last_path.exists() else 'none'}"
                + (f" (the previous run of this folder is kept in {aside}/)" if aside else "")
            )
        secs = time.perf_counter() - t0
        monitored = val_loss if val_loss is not None else train_loss
        improved = monitored < best
        if improved:
            best, best_epoch, bad = monitored, epoch, 0
        else:
            bad += 1
        kv = key_values(model)
        row = {
            "epoch": epoch,
            "step": step,
            "train_loss": train_loss,
            "val_loss": val_loss,
            "lr": float(sched(step - 1)),
            "seconds": secs,
        }
        row.update({f"train_{k}": float(v) for k, v in train_parts.items()})
        row.update({f"val_{k}": v for k, v in val_parts.items()})
        row.update({k: float(v) for k, v in kv.items()})
        history.append(row)
        if bad >= tc.patience:
            stopped = f"early stop: no improvement for {bad} epochs"
        elif epoch >= tc.epochs:
            stopped = "finished"
        if improved:
            ckpt.save(
                best_path,
                _header(setup, "best", epoch, step, best, best_epoch, bad, history, stopped, model),
                model,
                None,
                key,
            )
        raw = model if ema is None else eqx.combine(trainable, static)
        ckpt.save(
            last_path,
            _header(setup, "last", epoch, step, best, best_epoch, bad, history, stopped, raw),
            raw,
            opt_state if ema is None else (opt_state, ema),
            key,
        )
        if aside is not None:  # this run has its own checkpoints now: the previous run goes
            shutil.rmtree(aside, ignore_errors=True)
            aside = None
        write_log(out / "train_log.csv", history)
        if cfg.output.plots:
            plot_curve(out / "loss_curve.png", history, title=f"{cfg.name}")
        vtxt = "-" if val_loss is None else f"{val_loss:.4e}"
        log(
            f"[train] epoch {epoch}/{tc.epochs}  train {train_loss:.4e}  val {vtxt}  lr {row['lr']:.2e}  "
            f"{secs:.1f} s  {_fmt_values(kv)}{'  *' if improved else ''}"
        )
        n_this_call += 1
    if stopped is not None:
        log(f"[train] {stopped}; best {best:.6g} at epoch {best_epoch}")
    model = eqx.combine(trainable, static)
    return _finish(out, setup, model, history, best, best_epoch, stopped, log)


def _finish(out, setup, model, history, best, best_epoch, stopped, log) -> dict:
    best_model = model
    if (out / ckpt.BEST).exists():
        _, best_model, _ = ckpt.load_model(out / ckpt.BEST)
    summary = {
        "run_name": setup.cfg.name,
        "train_data": list(setup.train_names),
        "epochs_done": len(history),
        "best_epoch": best_epoch,
        "best_loss": best if math.isfinite(best) else None,
        "stopped": stopped,
        "steps_per_epoch": setup.steps_per_epoch,
        "window": setup.window,
        "scan_iterations": setup.n_iter,
        "chunk": setup.settings.chunk,
        "batch_size": setup.batch_size,
        "seconds_per_epoch": float(np.mean([r["seconds"] for r in history])) if history else None,
        "history": history,
        "learned_best": learned_values(best_model),
        "learned_last": learned_values(model),
        "config": config_to_dict(setup.cfg),
    }
    write_json(out / "train_summary.json", summary)
    return summary
