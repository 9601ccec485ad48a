"""Sweep benchmark: an N-point car-park noise sweep three ways, in one run.

    python scripts/bench/sweep_bench.py [--points 256] [--data carpark|sim] [--chunks 16,32,64,128]
                                  [--devices K] [--workers K|all] [--numpy-runs 3]
                                  [--out results/bench/sweep_bench.json]

The N points are the grid of ``configs/sweeps/carpark_noise.yaml`` (speed std, steering
std, range std, bearing std; 4 x 4 x 4 x 4 = 256, cycled if N > 256). Data: the car park
(``--data carpark``, the default when ``$DSLAM_DATA/carpark/`` holds the files), else the
simulator's car-park-length sequence (``configs/sim.yaml``, 120 s); the script prints which.

(a) ``batched``: the sweep engine's :class:`dslam.experiments.batch.BatchEvaluator`
    (``vmap(run_filter)``, one jit call per chunk, sharded over the JAX devices),
    for every chunk size in ``--chunks``; ``batched_s`` is the best chunk size's
    total over the N points (outputs copied to the host included, compile excluded
    and reported separately);
(b) ``sequential_jit``: N calls of the AOT-compiled single run (``compile_filter``),
    each with ``block_until_ready`` (same stream layout);
(a') ``batched_workers``: the same chunks on ``--workers`` worker processes, one per CPU
    (:class:`dslam.experiments.workers.WorkerPool`, as ``dslam sweep --workers``); every
    worker compiles before the timed pass, and a free worker takes the next chunk;
(c) ``numpy``: the float64 plain-loop reference (``numpy_ekf_slam``); only
    ``--numpy-runs`` runs are timed and the total is extrapolated to N
    (``numpy_runs_timed`` in the JSON).

Like ``dslam sweep``, the script turns off XLA:CPU's experimental YNN fusions
(:func:`dslam.experiments.batch.xla_cpu_tuning`; ``--no-xla-tuning`` keeps XLA's
defaults); the flag applies to all three measurements of the process.
``--devices K`` (CPU) splits the host into K XLA devices
(``--xla_force_host_platform_device_count``) so the batch is sharded over K threads;
(b) always runs on one device. Writes ``results/bench/sweep_bench.json``.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def carpark_available() -> bool:
    from dslam.data.paths import data_root

    root = data_root()
    return all((root / "carpark" / f).is_file() for f in ("data_set.mat", "beac_juan3.mat"))


def worker_chunk(cfg0, n_points: int, cfgs, batch_size: int, tag: int = 0):
    """(In a worker process) one batched call of ``cfgs``' filters, as in (a); returns (seconds, pose of
    row 0, this worker's peak RSS in MB, ``tag``).

    The evaluator comes from the sweep engine's per-process caches (data, stream and compiled
    executable are built on the first call for ``cfg0`` and kept), as in ``dslam sweep --workers``."""
    import numpy as np

    from dslam.experiments import sweep as sw
    from dslam.filter.build import build_model, dtype_of

    ev, _, _ = sw.group_evaluator(cfg0, n_points, batch_size, None, sw._EVALUATORS, sw._WORKER_DATA)
    models = [build_model(c).astype(dtype_of(c)) for c in cfgs]
    t0 = time.perf_counter()
    out = ev(models)
    seconds = time.perf_counter() - t0
    return seconds, np.asarray(out.out["pose"][0]), _peak_rss_mb(), tag


def _peak_rss_mb() -> float:
    """This process's peak resident memory [MB]: VmHWM (ru_maxrss survives exec, so a spawned
    worker would report its parent's)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=256)
    ap.add_argument("--data", default=None, help="carpark or sim (default: carpark if available)")
    ap.add_argument("--chunks", default="16,32,64,128", help="chunk sizes (points per batched call) to try")
    ap.add_argument("--devices", type=int, default=None, help="CPU: split the host into this many XLA devices")
    ap.add_argument("--numpy-runs", type=int, default=3, help="NumPy reference runs timed (extrapolated to N)")
    ap.add_argument(
        "--no-xla-tuning",
        action="store_true",
        help="keep XLA's default CPU fusions (dslam sweep turns the YNN fusions off)",
    )
    ap.add_argument(
        "--workers",
        default="all",
        metavar="K|all",
        help="also time (a) on K worker processes, one per CPU, as `dslam sweep --workers K` "
        "(default all: one per CPU; 1 = skip)",
    )
    ap.add_argument("--out", default="results/bench/sweep_bench.json")
    sys.path.insert(0, str(ROOT))
    from dslam.experiments.cpus import add_cpus_argument, pin_from_arg

    add_cpus_argument(ap)
    args = ap.parse_args(argv)
    cpus = pin_from_arg(args.cpus)  # as dslam sweep does; before JAX starts
    if args.devices:
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={args.devices}".strip()
    from dslam.experiments.batch import xla_cpu_tuning

    tuning = None if args.no_xla_tuning else xla_cpu_tuning()  # as dslam sweep does; before JAX starts

    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)

    from dslam.config import load_config
    from dslam.experiments import sweep as sw
    from dslam.experiments.batch import BatchEvaluator, device_stream
    from dslam.experiments.run import compile_filter, load_data
    from dslam.filter.build import build_model, dtype_of
    from dslam.io import command_line, write_json
    from dslam.reference.models_np import meas_np_from_config, motion_np_from_config
    from dslam.reference.numpy_ekf import NumpyNoise, numpy_ekf_slam

    spec_name = args.data or ("carpark" if carpark_available() else "sim")
    grid = sw.load_sweep(ROOT / "configs" / "sweeps" / "carpark_noise.yaml")
    if spec_name == "carpark":
        base = load_config(None, ["data.spec=carpark"])
        why = "the ACFR car park log ($DSLAM_DATA/carpark/)"
    elif spec_name == "sim":
        base = load_config(ROOT / "configs" / "sim.yaml")
        why = "the simulator's car-park-length sequence (configs/sim.yaml)" + (
            "" if args.data else "; the car park is not under $DSLAM_DATA"
        )
    else:
        raise SystemExit(f"--data must be carpark or sim, got {spec_name!r}")
    values = sw.sample(grid)
    values = [values[i % len(values)] for i in range(args.points)]
    cfgs = [sw.apply_values(base, grid.params, v) for v in values]
    seq = load_data(base)
    dtype = dtype_of(base)
    stream = device_stream(seq.steps, dtype, base.noise.use_stream_cov)
    pose0 = jnp.asarray(seq.pose0, dtype)
    models = [build_model(c).astype(dtype) for c in cfgs]
    N = len(models)
    n_dev = jax.device_count()
    print(
        f"[sweep_bench] data: {why}: {seq.name}, T={seq.steps.num_steps} steps, M={seq.steps.max_obs}, "
        f"capacity {base.filter.capacity}, {base.filter.dtype}; {N} points; {n_dev} device(s) "
        f"({jax.devices()[0].platform})",
        flush=True,
    )

    # (a) batched
    chunks = sorted({int(c) for c in args.chunks.split(",") if c.strip()})
    batched = {}
    check = None
    for c in chunks:
        ev = BatchEvaluator(models[0], stream, pose0, min(c, N))
        compile_s = ev.compile(models[: ev.batch_size])
        t0 = time.perf_counter()
        first = None
        for start in range(0, N, ev.batch_size):
            out = ev(models[start : start + ev.batch_size])
            first = out if first is None else first
        total = time.perf_counter() - t0
        batched[ev.batch_size] = {
            "seconds": total,
            "compile_s": compile_s,
            "per_point_ms": 1e3 * total / N,
            "calls": -(-N // ev.batch_size),
        }
        check = check or (ev.batch_size, first)
        print(
            f"[sweep_bench] (a) batched chunk {ev.batch_size:4d}: {total:7.2f} s ({1e3 * total / N:.1f} ms/point), "
            f"compile {compile_s:.1f} s",
            flush=True,
        )
    best_chunk = min(batched, key=lambda k: batched[k]["seconds"])
    batched_s = batched[best_chunk]["seconds"]

    # (a') batched on worker processes, one per CPU (the CPUs this process had before pinning)
    from dslam.experiments.cpus import allowed_cpus

    n_workers = len(allowed_cpus()) if str(args.workers).lower() == "all" else int(args.workers)
    workers = {}
    worker_cpus = None
    if n_workers > 1:
        from dslam.experiments.workers import WorkerPool

        with WorkerPool(n_workers) as pool:
            worker_cpus = pool.cpus
            for c in chunks:
                bs = min(c, N)
                tasks = [(cfgs[0], N, cfgs[s : s + bs], bs, s) for s in range(0, N, bs)]
                list(pool.map(worker_chunk, tasks[:1] * pool.size))  # every worker compiles first
                t0 = time.perf_counter()
                res = list(pool.map(worker_chunk, tasks))
                total = time.perf_counter() - t0
                workers[bs] = {
                    "seconds": total,
                    "per_point_ms": 1e3 * total / N,
                    "calls": len(tasks),
                    "busy_s": sum(r[0] for r in res),
                    "worker_peak_rss_mb": max(r[2] for r in res),
                }
                if bs == check[0]:  # the first point's trajectory, against (a)
                    first_w = next(r[1] for r in res if r[3] == 0)
                    workers[bs]["first_pose_max_diff_vs_a"] = float(np.max(np.abs(first_w - check[1].out["pose"][0])))
                print(
                    f"[sweep_bench] (a') batched chunk {bs:4d} on {pool.size} workers (CPUs {pool.cpus}): "
                    f"{total:7.2f} s ({1e3 * total / N:.1f} ms/point)",
                    flush=True,
                )
    best_wchunk = min(workers, key=lambda k: workers[k]["seconds"]) if workers else None
    workers_s = workers[best_wchunk]["seconds"] if workers else None

    # (b) sequential jitted single runs
    fn, seq_compile_s = compile_filter(models[0], stream, pose0)
    jax.block_until_ready(fn(models[0], stream, pose0))
    t0 = time.perf_counter()
    first_seq = None
    for m in models:
        r = jax.block_until_ready(fn(m, stream, pose0))
        first_seq = r if first_seq is None else first_seq
    sequential_s = time.perf_counter() - t0
    print(
        f"[sweep_bench] (b) sequential jit: {sequential_s:7.2f} s ({1e3 * sequential_s / N:.1f} ms/point), "
        f"compile {seq_compile_s:.1f} s",
        flush=True,
    )
    same = float(np.max(np.abs(np.asarray(first_seq.out.pose) - check[1].out["pose"][0])))

    # (c) NumPy reference, a few runs, extrapolated
    mnp, znp = motion_np_from_config(base.motion), meas_np_from_config(base.sensor)
    k = max(1, min(args.numpy_runs, N))
    t0 = time.perf_counter()
    for c, m in zip(cfgs[:k], models[:k]):
        numpy_ekf_slam(
            seq.steps,
            seq.pose0,
            NumpyNoise.from_params(m.noise),
            mnp,
            znp,
            c.filter.capacity,
            assoc_mode=c.assoc.mode,
            gate=c.assoc.gate,
            new_gate=c.assoc.new_gate,
            outlier_gate=c.assoc.outlier_gate,
        )
    numpy_timed = time.perf_counter() - t0
    numpy_s = numpy_timed / k * N
    print(
        f"[sweep_bench] (c) numpy: {numpy_timed:.2f} s for {k} runs -> {numpy_s:.1f} s for {N} (extrapolated)",
        flush=True,
    )

    out = {
        "points": N,
        "batched_s": batched_s,
        "sequential_jit_s": sequential_s,
        "numpy_s": numpy_s,
        "peak_rss_mb": _peak_rss_mb(),
        "speedup_vs_sequential": sequential_s / batched_s,
        "speedup_vs_numpy": numpy_s / batched_s,
        "workers": n_workers if workers else 1,
        "worker_cpus": worker_cpus,
        "batched_workers_s": workers_s,
        "workers_chunk_size": best_wchunk,
        "workers_chunks_tried": {str(k): v for k, v in workers.items()},
        "worker_peak_rss_mb": workers[best_wchunk]["worker_peak_rss_mb"] if workers else None,
        "speedup_vs_sequential_workers": sequential_s / workers_s if workers else None,
        "speedup_vs_numpy_workers": numpy_s / workers_s if workers else None,
        "chunk_size": best_chunk,
        "chunks_tried": {str(k): v for k, v in batched.items()},
        "batched_compile_s": batched[best_chunk]["compile_s"],
        "sequential_compile_s": seq_compile_s,
        "numpy_runs_timed": k,
        "numpy_timed_s": numpy_timed,
        "numpy_extrapolated": k < N,
        "devices": n_dev,
        "platform": jax.devices()[0].platform,
        "device_kind": jax.devices()[0].device_kind,
        "dataset": seq.name,
        "dataset_source": why,
        "steps": seq.steps.num_steps,
        "max_obs": seq.steps.max_obs,
        "capacity": base.filter.capacity,
        "dtype": base.filter.dtype,
        "batched_vs_sequential_max_pose_diff": same,
        "targets": {"speedup_vs_sequential": ">= 4", "speedup_vs_numpy": ">= 100"},
        "timing": (
            "wall clock; batched includes the outputs' copy to the host; compile times excluded; "
            "(a) batched and (b) sequential run in this process on the pinned CPU(s); (a') on one worker "
            "process per CPU"
        ),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "xla_cpu_tuning": tuning,
        "pinned_cpus": cpus,
        "machine": {
            "cpus": os.cpu_count(),
            "loadavg_1min": os.getloadavg()[0],
            "python": platform.python_version(),
            "jax": jax.__version__,
            "platform": platform.platform(),
        },
        "command": command_line("python " + sys.argv[0], argv),
    }
    write_json(args.out, out)
    print(
        f"[sweep_bench] batched {batched_s:.2f} s (chunk {best_chunk}) vs sequential {sequential_s:.2f} s: "
        f"{out['speedup_vs_sequential']:.2f}x (target >= 4); vs NumPy {numpy_s:.1f} s: "
        f"{out['speedup_vs_numpy']:.0f}x (target >= 100); peak RSS {out['peak_rss_mb']:.0f} MB"
    )
    if workers:
        print(
            f"[sweep_bench] on {n_workers} worker processes (one per CPU): batched {workers_s:.2f} s "
            f"(chunk {best_wchunk}) vs sequential {sequential_s:.2f} s (one CPU): "
            f"{out['speedup_vs_sequential_workers']:.2f}x; vs NumPy {out['speedup_vs_numpy_workers']:.0f}x; "
            f"peak RSS {out['worker_peak_rss_mb']:.0f} MB per worker"
        )
    print(f"[sweep_bench] wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
