"""``dslam train`` and ``dslam eval`` (discovered by :mod:`dslam.cli`).

    dslam train CONFIG [--data SPEC ...] [--resume] [--set KEY=VALUE ...] [--out DIR]
                [--stall-timeout S] [--restarts N]
    dslam eval --config CONFIG --checkpoint PATH [--data SPEC] [--out DIR] [--set KEY=VALUE ...]

``train --data`` (repeatable, or comma-separated) replaces ``train.train_data``;
the run folder is ``--out`` or ``<output.root>/<name>/``. ``eval`` without
``--config`` uses the checkpoint's own config; its output folder defaults to
``<output.root>/<name>/eval_<spec>/``.

``train`` stops with exit status 75 when no optimiser step or validation run has
finished for ``--stall-timeout`` seconds (default 900; 0 = never; a compile may take
:data:`~dslam.learn.watchdog.COMPILE_SLACK` times that), naming what it was
doing; with ``--restarts N`` it runs the training in a child process and restarts a
stalled child with ``--resume`` up to N times (:mod:`dslam.learn.watchdog`).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from dslam.cli import load_cli_config
from dslam.config import apply_overrides, config_from_dict, config_to_dict
from dslam.errors import ConfigError, DataError, OutputError
from dslam.learn import checkpoint as ckpt
from dslam.learn.calibrate import REFINE_STEPS, calibrate
from dslam.learn.checkpoint import LAST, CheckpointError
from dslam.learn.evaluation import evaluate
from dslam.learn.loop import TrainingError, train
from dslam.learn.watchdog import COMPILE_SLACK, Heartbeat, Watchdog, exit_on_stall, supervise


def _train_parser(sub, add_common):
    p = sub.add_parser("train", help="train noise parameters / a neural correction through the filter")
    p.add_argument("config", help="YAML config file (e.g. configs/sim_learn.yaml)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value (repeatable)",
    )
    p.add_argument(
        "--data",
        action="append",
        default=None,
        metavar="SPEC",
        help="training dataset spec(s), replacing train.train_data (repeatable or comma-separated; "
        "sim:SEED for another simulator seed)",
    )
    p.add_argument("--out", default=None, metavar="DIR", help="run folder (default results/<name>/)")
    p.add_argument("--resume", action="store_true", help="continue from DIR/last.eqx exactly where it stopped")
    p.add_argument(
        "--stop-after",
        type=int,
        default=None,
        metavar="N",
        help="stop after N epochs of this invocation (resume later with --resume)",
    )
    p.add_argument(
        "--stall-timeout",
        type=float,
        default=900.0,
        metavar="S",
        help="stop (exit status 75) when no training step or validation run has finished for S "
        "seconds, a guard against hangs such as the XLA CPU deadlock in the README's Known "
        "problems (0 = never; default 900; a compile, the first step or validation run of a process, "
        f"may take {COMPILE_SLACK:g} times S)",
    )
    p.add_argument(
        "--restarts",
        type=int,
        default=0,
        metavar="N",
        help="run the training in a child process and restart it with --resume when it stalls, at "
        "most N times (the resumed run gives the same numbers as an uninterrupted one)",
    )
    p.add_argument("--heartbeat", default=None, help=argparse.SUPPRESS)  # set by --restarts for its child
    p.set_defaults(func=cmd_train)


def _eval_parser(sub, add_common):
    p = sub.add_parser("eval", help="run a trained filter (checkpoint) on a dataset; writes summary.json etc.")
    add_common(p, config_positional=False)
    p.add_argument(
        "--config",
        default=None,
        metavar="CONFIG",
        help="YAML config for the data / evaluation settings (default: the checkpoint's config)",
    )
    p.add_argument("--checkpoint", required=True, metavar="PATH", help="checkpoint.eqx (or last.eqx)")
    p.set_defaults(func=cmd_eval)


def _calibrate_parser(sub, add_common):
    p = sub.add_parser(
        "calibrate",
        help="adapt a trained UTIAS model to a new log without ground truth "
        "(gains, command time shift, lag); writes DIR/checkpoint.eqx",
    )
    add_common(p, config_positional=False)
    p.add_argument("--config", required=True, metavar="CONFIG", help="YAML config (e.g. configs/utias_learned.yaml)")
    p.add_argument("--checkpoint", required=True, metavar="PATH", help="the trained checkpoint.eqx to start from")
    p.add_argument(
        "--refine-steps",
        type=int,
        default=None,
        metavar="N",
        help=f"gradient refinement steps after the grid search (default {REFINE_STEPS}; 0 = none)",
    )
    p.set_defaults(func=cmd_calibrate)


def add_parsers(sub, add_common) -> None:
    _train_parser(sub, add_common)
    _eval_parser(sub, add_common)
    _calibrate_parser(sub, add_common)


def cmd_calibrate(args) -> int:
    if args.refine_steps is not None and args.refine_steps < 0:
        print("dslam calibrate: error: --refine-steps must be >= 0", file=sys.stderr)
        return 2
    cfg = load_cli_config(args.config, args.overrides, args.data)
    try:
        calibrate(
            cfg,
            args.checkpoint,
            spec=args.data,
            out_dir=args.out,
            refine_steps=REFINE_STEPS if args.refine_steps is None else args.refine_steps,
            log=lambda m: print(m, flush=True),
        )
    except ckpt.CheckpointError as e:
        print(f"dslam calibrate: error: {e}", file=sys.stderr)
        return 2
    return 0


def _specs(values):
    out = []
    for v in values or []:
        out.extend(s.strip() for s in v.split(",") if s.strip())
    return out


def cmd_train(args) -> int:
    ov = list(args.overrides)
    specs = _specs(args.data)
    if specs:
        ov.append("train.train_data=" + json.dumps(specs))
    cfg = load_cli_config(args.config, ov)
    if args.stall_timeout < 0 or args.restarts < 0:
        print("dslam train: error: --stall-timeout and --restarts must be >= 0", file=sys.stderr)
        return 2
    if args.restarts > 0:
        return _supervised(args, cfg)
    out = _run_dir(args, cfg)
    hb = Heartbeat(args.heartbeat)
    hint = f"Continue with: dslam train {args.config} --resume --out {out} (and the same --set / --data)."
    try:
        if args.stall_timeout > 0:
            with Watchdog(hb, args.stall_timeout, exit_on_stall, hint):
                train(cfg, out_dir=args.out, resume=args.resume, stop_after=args.stop_after, heartbeat=hb.beat)
        else:
            train(cfg, out_dir=args.out, resume=args.resume, stop_after=args.stop_after, heartbeat=hb.beat)
    except (TrainingError, CheckpointError, ValueError) as e:
        if isinstance(e, (ConfigError, DataError, OutputError)):  # exit 2 in dslam.cli.main
            raise
        print(f"dslam train: error: {e}", file=sys.stderr)
        return 2 if isinstance(e, CheckpointError) else 3  # a bad checkpoint is bad input
    return 0


def _run_dir(args, cfg) -> Path:
    """The run folder ``train`` writes to (as :func:`dslam.learn.train.train` resolves it)."""
    return Path(args.out) if args.out is not None else Path(cfg.output.root) / cfg.name


def _child_argv(args, resume: bool, heartbeat: str) -> list:
    """The ``dslam train`` command line of one supervised attempt (no --restarts)."""
    argv = [sys.executable, "-m", "dslam.cli", "train", args.config]
    for o in args.overrides:
        argv += ["--set", o]
    for d in args.data or []:
        argv += ["--data", d]
    if args.out is not None:
        argv += ["--out", args.out]
    if args.stop_after is not None:
        argv += ["--stop-after", str(args.stop_after)]
    argv += ["--stall-timeout", str(args.stall_timeout), "--heartbeat", heartbeat]
    return argv + (["--resume"] if resume else [])


def _supervised(args, cfg) -> int:
    if args.stall_timeout <= 0:
        print("dslam train: error: --restarts needs a --stall-timeout > 0", file=sys.stderr)
        return 2
    last = _run_dir(args, cfg) / LAST
    with tempfile.TemporaryDirectory(prefix="dslam_heartbeat_") as tmp:
        return supervise(
            lambda resume, hb: _child_argv(args, resume, hb),
            args.restarts,
            args.stall_timeout,
            last.exists,
            str(Path(tmp) / "beat"),
            log=lambda m: print(m, file=sys.stderr, flush=True),
            resume=args.resume,
        )


def cmd_eval(args) -> int:
    try:  # the checkpoint's header is read first without --config
        if args.config is None:
            header, _ = ckpt.read_header(args.checkpoint)
            base = config_to_dict(ckpt.config_from_text(header["config_yaml"], args.checkpoint))
            ov = list(args.overrides) + ([f"data.spec={args.data}"] if args.data else [])
            cfg = config_from_dict(apply_overrides(base, ov), args.checkpoint)
        else:
            cfg = load_cli_config(args.config, args.overrides, args.data)
        evaluate(cfg, args.checkpoint, spec=args.data, out_dir=args.out)
    except ckpt.CheckpointError as e:
        print(f"dslam eval: error: {e}", file=sys.stderr)
        return 2
    return 0
