"""``dslam sweep SWEEP.yaml [--set KEY=VALUE ...] [--data SPEC] [--out DIR] [--points-per-chunk N]``.

See :mod:`dslam.experiments.sweep` for the sweep file format and ``docs/sweeps.md``
(also: several hosts with ``jax.distributed``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dslam.experiments.batch import xla_cpu_tuning
from dslam.experiments.cpus import allowed_cpus
from dslam.io import check_output_dir
from dslam.experiments.sweep import (
    SweepError,
    default_out_dir,
    expand,
    group_points,
    load_sweep,
    read_points_csv,
    run_sweep,
)


def cmd_sweep(args) -> int:
    spec = load_sweep(args.sweep, args.overrides, args.data)
    if args.dry_run:
        points = expand(spec)
        groups = group_points(points)
        print(
            f"[sweep] {spec.name}: {len(points)} valid points in {len(groups)} group(s)"
            + (" (training runs)" if spec.training else "")
        )
        for label, ps in groups.items():
            print(f"  {label or '(all numeric: one batched group)'}: {len(ps)} points")
        return 0
    if args.out is None:  # (--out itself is checked by dslam.cli.main for every command)
        check_output_dir(default_out_dir(spec), "output folder (output.root/name)")
    xla_cpu_tuning()  # before JAX starts its backend
    if args.coordinator or args.distributed:
        import jax

        try:  # CPU-only clusters: cross-process collectives (the results gather) over gloo
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
        except (AttributeError, ValueError):
            pass
        if args.coordinator:
            if args.num_processes is None or args.process_id is None:
                print("dslam sweep: error: --coordinator needs --num-processes and --process-id", file=sys.stderr)
                return 2
            jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
        else:
            jax.distributed.initialize()  # cluster auto-detection (SLURM, Open MPI, TPU pods, ...)
    try:
        res = run_sweep(
            spec,
            out_dir=args.out,
            points_per_chunk=args.points_per_chunk,
            max_points=args.max_points,
            progress=not args.no_progress,
            workers=_workers(args.workers),
        )
    except SweepError as e:
        print(f"dslam sweep: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        out = Path(args.out) if args.out else default_out_dir(spec)
        done = len(read_points_csv(out / "points.csv")[1])
        print(
            f"\ndslam sweep: interrupted; {done} point(s) are in {out / 'points.csv'} "
            "(re-run the same command to continue)",
            file=sys.stderr,
        )
        return 130
    import jax

    if jax.process_index() != 0:
        return 0
    for name, b in res.best["metrics"].items():
        if b.get("point") is None:
            print(f"  best {name}: -")
        else:
            vals = ", ".join(f"{k}={v}" for k, v in b["values"].items())
            print(f"  best {name} = {b['value']:.4g} at point {b['point']} ({vals})")
    print(
        f"[sweep] wrote {res.out_dir}/ (points.csv, best.json, plots/, base_config.yaml, sweep.yaml, sweep.json)"
        + ("; incomplete: re-run to continue" if res.stopped_early else "")
    )
    return 0


def _workers(value):
    """``--workers N|all`` -> a count (``all``: one per CPU this process was allowed)."""
    if value is None:
        return None
    if str(value).strip().lower() == "all":
        return max(1, len(allowed_cpus()))
    return int(value)


def _workers_arg(text: str):
    if text.strip().lower() == "all":
        return "all"
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive number of worker processes or 'all', got {text!r}")
    return n


def add_parsers(subparsers, add_common) -> None:
    p = subparsers.add_parser("sweep", help="run a parameter sweep (batched over numeric filter parameters)")
    p.add_argument("sweep", help="sweep YAML file (e.g. configs/sweeps/sim_noise.yaml)")
    add_common(p, config_positional=False)
    p.add_argument(
        "--points-per-chunk",
        type=int,
        default=None,
        metavar="N",
        help="points per vmap-batched call (default: the file's points_per_chunk, else 64)",
    )
    p.add_argument(
        "--max-points",
        type=int,
        default=None,
        metavar="K",
        help="evaluate at most K new points, then stop (re-run to continue)",
    )
    p.add_argument("--dry-run", action="store_true", help="validate and expand the points, run nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or log lines on stderr")
    p.add_argument(
        "--workers",
        type=_workers_arg,
        default=None,
        metavar="N|all",
        help="evaluate the chunks on N worker processes, one per CPU ('all': one per CPU); "
        "default: in this process on one CPU",
    )
    g = p.add_argument_group("several processes / hosts (jax.distributed; see docs/sweeps.md)")
    g.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="jax.distributed coordinator address (process 0's host)",
    )
    g.add_argument("--num-processes", type=int, default=None, metavar="P")
    g.add_argument("--process-id", type=int, default=None, metavar="I")
    g.add_argument(
        "--distributed",
        action="store_true",
        help="jax.distributed.initialize() with cluster auto-detection (SLURM, MPI, ...)",
    )
    p.set_defaults(func=cmd_sweep)
