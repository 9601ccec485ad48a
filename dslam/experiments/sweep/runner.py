"""Running a sweep: groups of points evaluated in vmap-batched chunks (in this process or on worker
processes), training points one by one, ``points.csv`` / ``best.json`` / plots written as it goes."""

from __future__ import annotations

import csv
import importlib
import io
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from dslam.config import ConfigError, config_hash, dump_config
from dslam.experiments.batch import BatchEvaluator, device_stream, is_numeric_key, round_up, structure_of
from dslam.experiments.sweep.points import _path_of, expand, group_points
from dslam.experiments.sweep.progress import Progress
from dslam.experiments.sweep.report import write_plots
from dslam.experiments.sweep.spec import DEFAULT_POINTS_PER_CHUNK, SEED_KEY, Point, SweepError, SweepSpec, format_value
from dslam.experiments.sweep.table import best_points, columns_for, read_points_csv, summary_row, write_points_csv
from dslam.experiments.workers import WorkerError, WorkerPool
from dslam.filter.build import build_model, dtype_of
from dslam.io import write_json, write_text
from dslam.learn import checkpoint as ckpt
from dslam.pipeline.execute import enable_x64_if_needed
from dslam.pipeline.health import DivergedError, covariance_fault
from dslam.pipeline.load import load_data
from dslam.pipeline.summary import summarize


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the results folder, every row, the best points, counts."""

    out_dir: Path
    rows: list
    best: dict
    points: int
    evaluated: int
    skipped: int
    groups: int
    compiles: int
    chunks: int
    seconds: float
    stopped_early: bool = False
    info: dict = field(default_factory=dict)


def default_out_dir(spec: SweepSpec) -> Path:
    return Path(spec.base_cfg.output.root) / spec.name


def _train_entry():
    """The training entry point: ``train_from_config(cfg, out_dir=..., log=...) -> summary dict``.

    Falls back to ``dslam.learn.train.train`` followed by ``evaluate`` of the best
    checkpoint on the first ``train.val_data`` sequence (held out; ``data.spec`` if there
    is none) if ``train_from_config`` is not there. Raises SweepError if neither is.
    """
    try:
        tr = importlib.import_module("dslam.learn.train")
    except ImportError as exc:
        raise SweepError(
            f"this sweep varies learning keys (train.*, net.*, loss.*), so every point is a training "
            f"run, but dslam.learn.train cannot be imported: {exc}"
        ) from exc
    if hasattr(tr, "train_from_config"):
        return tr.train_from_config
    if hasattr(tr, "train") and hasattr(tr, "evaluate"):

        def train_then_evaluate(cfg, out_dir, log=print):
            tsum = tr.train(cfg, out_dir=out_dir, log=log)
            spec = cfg.train.val_data[0] if cfg.train.val_data else cfg.data.spec
            summary = dict(
                tr.evaluate(cfg, Path(out_dir) / ckpt.BEST, spec=spec, out_dir=Path(out_dir) / "eval", log=log)
            )
            summary["eval_data"] = spec
            for k in ("best_loss", "best_epoch", "epochs_done", "stopped", "seconds_per_epoch"):
                if k in tsum:
                    summary[f"train_{k}"] = tsum[k]
            return summary

        return train_then_evaluate
    raise SweepError(
        "this sweep varies learning keys (train.*, net.*, loss.*), so every point is a training run, "
        "but dslam.learn.train has no train_from_config(cfg, out_dir, log) entry point"
    )


def _quiet(*_a, **_k):
    pass


def run_sweep(
    spec: SweepSpec,
    out_dir=None,
    points_per_chunk: Optional[int] = None,
    max_points: Optional[int] = None,
    progress: bool = True,
    log: Callable = None,
    on_chunk: Optional[Callable] = None,
    devices=None,
    plots: Optional[bool] = None,
    workers: Optional[int] = None,
) -> SweepResult:
    """Run (or resume) a sweep.

    Args:
        spec: from :func:`load_sweep`.
        out_dir: results folder (default ``<output.root>/<name>/``).
        points_per_chunk: points per batched call (default: the file's, else 64).
        max_points: evaluate at most this many new points, then stop (resumable).
        progress: print the progress bar on stderr.
        log: line logger (default: stderr through the progress bar).
        on_chunk: called as ``on_chunk(done_points_list)`` after each chunk is written
            (tests use it to interrupt a sweep).
        devices: devices of the batch mesh (default all).
        plots: write the plots (default ``output.plots`` of the base config).
        workers: evaluate the chunks on this many worker processes, one per CPU
            (:mod:`dslam.experiments.workers`; None or 1: in this process). Results
            are identical; points.csv is still written here after every chunk.

    Returns a :class:`SweepResult`. All points are validated before anything runs.
    """
    t_start = time.perf_counter()
    points = expand(spec)
    out = Path(out_dir) if out_dir is not None else default_out_dir(spec)
    ppc = int(points_per_chunk or spec.points_per_chunk or DEFAULT_POINTS_PER_CHUNK)
    if ppc < 1:
        raise ConfigError(f"points_per_chunk must be >= 1, got {ppc}")
    if spec.training:
        train_fn = _train_entry()  # fail before running anything
    is_main = jax.process_index() == 0

    # resume: rows already in points.csv with the same (group, values) and config
    csv_path = out / "points.csv"
    _, old_rows = read_points_csv(csv_path)
    by_key = {(r.get("group", ""), tuple(r.get(k, "") for k in spec.keys)): r for r in old_rows}
    rows: dict = {}
    pending = []
    stale = 0
    for p in points:
        r = by_key.get((p.group, p.cells))
        if r is not None and r.get("config_hash") == config_hash(p.cfg):
            rows[p.index] = dict(r, point=str(p.index))
        else:
            stale += r is not None
            pending.append(p)
    skipped = len(rows)
    matched = {id(by_key.get((p.group, p.cells))) for p in points if p.index in rows}
    unmatched = [r for r in old_rows if id(r) not in matched]
    if unmatched and is_main:  # rows of another version of this sweep: keep them aside, never mix them in
        stamp = time.strftime("%Y%m%d-%H%M%S")
        stale_path = out / f"points.stale-{stamp}.csv"
        k = 1
        while stale_path.exists():  # two runs within one second
            stale_path, k = out / f"points.stale-{stamp}-{k}.csv", k + 1
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(unmatched[0].keys()), lineterminator="\n", extrasaction="ignore")
        w.writeheader()
        w.writerows(unmatched)
        write_text(stale_path, buf.getvalue())
        write_points_csv(csv_path, spec, list(rows.values()))  # out of points.csv now, run or no run left
    if max_points is not None:
        pending = pending[: max(0, int(max_points))]
    n_workers = int(workers or 1)
    if n_workers < 1:
        raise SweepError(f"workers must be >= 1, got {workers}")
    if n_workers > 1 and spec.training:
        raise SweepError(
            "--workers runs batched filter evaluations; a training sweep runs its points one "
            "after another in this process (drop --workers)"
        )
    if n_workers > 1 and (jax.process_count() > 1 or devices is not None):
        raise SweepError(
            "--workers cannot be combined with jax.distributed or explicit devices: "
            "use one or the other (docs/sweeps.md)"
        )
    if jax.process_count() > 1:
        if spec.training:
            raise SweepError(
                "training sweeps run in one process (every point is its own training run); "
                "start them without jax.distributed"
            )
        pending = _agree_on_pending(points, pending)
    stopped_early = len(pending) < len(points) - skipped

    bar = Progress(len(points), skipped, enabled=progress and is_main)
    log = log or bar.note
    if is_main:
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / "sweep.yaml", spec.text)
        dump_config(spec.base_cfg, out / "base_config.yaml")
    groups = group_points(pending)
    log(
        f"[sweep] {spec.name}: {len(points)} points in {len(group_points(points))} group(s); "
        f"{skipped} already in {csv_path}"
        + (f" ({stale} stale: config changed, re-run)" if stale else "")
        + (
            f"; {len(unmatched)} rows of another version of the sweep moved to {stale_path.name}"
            if unmatched and is_main
            else ""
        )
        + f"; {len(pending)} to run, up to {ppc} per chunk -> {out}/"
    )
    bar.update(skipped)

    stats = {"compiles": 0, "chunks": 0, "evaluated": 0}
    cache = _EVALUATORS

    def flush(new_rows):
        for r in new_rows:
            rows[int(r["point"])] = r
        stats["evaluated"] += len(new_rows)
        if is_main:
            write_points_csv(csv_path, spec, list(rows.values()))
        bar.update(len(rows))
        if on_chunk is not None:
            on_chunk(new_rows)

    pool = None
    try:
        for label, gpoints in groups.items():
            if spec.training:
                for p in gpoints:
                    run_dir = out / "runs" / f"p{p.index:05d}"
                    log(
                        f"[sweep] point {p.index} "
                        f"({', '.join(f'{k}={format_value(v)}' for k, v in p.values.items())}): training -> {run_dir}/"
                    )
                    try:
                        summary, status = train_fn(p.cfg, out_dir=run_dir, log=_quiet), "ok"
                    except DivergedError as exc:  # its evaluation diverged: a status, not the sweep's end
                        summary, status = {}, f"diverged: {exc}"
                    stats["chunks"] += 1
                    flush([summary_row(p, summary, status)])
                continue
            if n_workers > 1:
                if pool is None:
                    pool = WorkerPool(n_workers)
                _run_group_on_workers(spec, label, gpoints, ppc, pool, stats, flush, log)
            else:
                _run_group(spec, label, gpoints, ppc, devices, cache, stats, flush, log)
    except BaseException as e:
        if pool is not None:
            pool.terminate()
        if isinstance(e, WorkerError):
            raise SweepError(str(e)) from e
        raise
    if pool is not None:
        pool.close()

    rows_list = sorted(rows.values(), key=lambda r: int(r["point"]))
    cols = columns_for(spec, rows_list)
    rows_list = [{c: r.get(c, "") for c in cols} for r in rows_list]  # as in points.csv
    best = best_points(spec, rows_list)
    best["complete"] = len(rows_list) == len(points)
    info = {
        "name": spec.name,
        "source": spec.source,
        "method": spec.method,
        "points": len(points),
        "groups": len(group_points(points)),
        "keys": spec.keys,
        "numeric_keys": [p.key for p in spec.params if p.numeric],
        "structural_keys": [k for k in spec.keys if k == SEED_KEY or not is_numeric_key(_path_of(spec, k))],
        "training": spec.training,
        "metrics": [m.name for m in spec.metrics],
        "base_config_hash": config_hash(spec.base_cfg),
        "points_per_chunk": ppc,
        "devices": len(jax.devices()) if devices is None else len(list(devices)),
        "processes": jax.process_count(),
        "workers": n_workers,
        "complete": best["complete"],
    }
    if is_main:
        write_json(out / "best.json", best)
        write_json(out / "sweep.json", info)
        if (spec.base_cfg.output.plots if plots is None else plots) and rows_list:
            write_plots(out, spec, rows_list, best)
    seconds = time.perf_counter() - t_start
    if stopped_early:
        log(f"[sweep] stopped after {stats['evaluated']} new points (--max-points); re-run to continue")
    return SweepResult(
        out_dir=out,
        rows=rows_list,
        best=best,
        points=len(points),
        evaluated=stats["evaluated"],
        skipped=skipped,
        groups=len(groups),
        compiles=stats["compiles"],
        chunks=stats["chunks"],
        seconds=seconds,
        stopped_early=stopped_early,
        info=info,
    )


def _agree_on_pending(points: Sequence[Point], pending: Sequence[Point]) -> list:
    """Multi-process: every process takes process 0's list of points still to run (its
    view of points.csv), so that all of them enter the same batched calls."""
    from jax.experimental import multihost_utils

    mask = np.zeros(len(points), dtype=np.int32)
    mask[[p.index for p in pending]] = 1
    mask = np.asarray(multihost_utils.broadcast_one_to_all(mask))
    return [p for p in points if mask[p.index]]


#: Compiled batch evaluators of this process, reused across groups and sweeps with the
#: same structure, stream shapes, batch size and devices (oldest dropped first).
_EVALUATORS: dict = {}
_MAX_EVALUATORS = 8


def group_evaluator(cfg0, n_points: int, ppc: int, devices, cache: dict, data_cache: Optional[dict] = None):
    """(BatchEvaluator, Sequence, fresh) for a structural group whose first point's config is ``cfg0``.

    Loads the data and its device stream (from ``data_cache`` when given, keyed by
    ``cfg0``'s hash) and reuses a compiled evaluator from ``cache`` when the structure, stream shapes,
    batch size and devices agree.
    """
    enable_x64_if_needed(cfg0)
    dtype = dtype_of(cfg0)
    dkey = config_hash(cfg0)
    data = data_cache.get(dkey) if data_cache is not None else None
    if data is None:
        seq = load_data(cfg0)
        stream = device_stream(
            seq.steps, dtype, cfg0.noise.use_stream_cov, whole_frames=cfg0.assoc.mode == "jcbb"
        )  # a group's points share assoc.mode (a structural key)
        data = seq, stream, jnp.asarray(seq.pose0, dtype)
        if data_cache is not None:
            data_cache.clear()  # one group's data at a time
            data_cache[dkey] = data
    seq, steps, pose0 = data
    model0 = build_model(cfg0).astype(dtype)
    n_dev = len(jax.devices()) if devices is None else len(list(devices))
    bs = round_up(min(ppc, n_points), n_dev)
    shapes = (
        jax.tree_util.tree_structure(steps),
        tuple((tuple(a.shape), str(a.dtype)) for a in jax.tree_util.tree_leaves(steps)),
    )
    dev_ids = tuple(d.id for d in (jax.devices() if devices is None else devices))
    key = (structure_of(model0), shapes, bs, dev_ids)
    ev = cache.get(key)
    if ev is None:
        ev = BatchEvaluator(model0, steps, pose0, bs, devices=devices)
        while len(cache) >= _MAX_EVALUATORS:
            cache.pop(next(iter(cache)))
        cache[key] = ev
        return ev, seq, True
    ev.steps, ev.pose0 = steps, pose0  # same shapes: the compiled executable is reused
    return ev, seq, False


def evaluate_chunk(ev, seq, chunk: Sequence[Point]) -> tuple[list, float, bool]:
    """Evaluate ``chunk`` (at most ``ev.batch_size`` points of one group) in one batched call.

    Returns (points.csv rows, wall seconds without compilation, whether it compiled).
    """
    dtype = dtype_of(chunk[0].cfg)
    compiled_before = ev.compile_s is not None
    t0 = time.perf_counter()
    res = ev([build_model(p.cfg).astype(dtype) for p in chunk])
    wall = time.perf_counter() - t0
    if not compiled_before:
        wall -= ev.compile_s
    per_point = wall / len(chunk)
    rows = []
    for i, p in enumerate(chunk):
        bad = res.finite(i)
        if bad is not None:
            status = f"nonfinite at step {bad} (t={float(seq.steps.t[bad]):.3f} s)"
            rows.append(summary_row(p, {"dataset": seq.name, "steps": seq.steps.num_steps}, status))
            continue
        result = res.result(i)
        fault = covariance_fault(result, seq.steps.t, dtype)
        if fault is not None:  # finite but meaningless numbers: no metric of this point is ranked
            rows.append(summary_row(p, {"dataset": seq.name, "steps": seq.steps.num_steps}, f"diverged: {fault}"))
            continue
        rows.append(summary_row(p, summarize(seq, result, per_point, ev.compile_s)))
    return rows, wall, not compiled_before


def _run_group(
    spec: SweepSpec,
    label: str,
    gpoints: list,
    ppc: int,
    devices,
    cache: dict,
    stats: dict,
    flush: Callable,
    log: Callable,
) -> None:
    """One structural group: load the data once, compile once, evaluate in batched chunks."""
    ev, seq, fresh = group_evaluator(gpoints[0].cfg, len(gpoints), ppc, devices, cache)
    log(
        f"[sweep] group {label or '(all numeric)'}: {seq.name}, {seq.steps.num_steps} steps, "
        f"{len(gpoints)} points, batch {ev.batch_size} over {ev.num_devices} device(s)"
        + ("" if fresh else " (compiled executable reused)")
    )
    for start in range(0, len(gpoints), ev.batch_size):
        new_rows, _, compiled = evaluate_chunk(ev, seq, gpoints[start : start + ev.batch_size])
        stats["compiles"] += compiled
        stats["chunks"] += 1
        flush(new_rows)


def _run_group_on_workers(
    spec: SweepSpec, label: str, gpoints: list, ppc: int, pool, stats: dict, flush: Callable, log: Callable
) -> None:
    """One structural group, its chunks handed to the worker processes as they become free."""
    bs = min(ppc, len(gpoints))
    chunks = [gpoints[s : s + bs] for s in range(0, len(gpoints), bs)]
    log(
        f"[sweep] group {label or '(all numeric)'}: {len(gpoints)} points, {len(chunks)} chunk(s) of up to {bs} "
        f"on {pool.size} worker process(es) (CPUs {', '.join(map(str, pool.cpus))})"
    )
    cfg0 = gpoints[0].cfg  # the same for every chunk: each worker loads the data once
    for rows, _, compiled in pool.map(evaluate_chunk_task, [(cfg0, len(gpoints), ppc, c) for c in chunks]):
        stats["compiles"] += compiled
        stats["chunks"] += 1
        flush(rows)


#: Per-process caches of a worker (evaluators, the current group's data).
_WORKER_DATA: dict = {}


def evaluate_chunk_task(cfg0, n_points: int, ppc: int, chunk: Sequence[Point]) -> tuple[list, float, bool]:
    """A worker process's task: :func:`evaluate_chunk` with this process's cached evaluator and data."""
    ev, seq, _ = group_evaluator(cfg0, n_points, ppc, None, _EVALUATORS, _WORKER_DATA)
    return evaluate_chunk(ev, seq, chunk)
