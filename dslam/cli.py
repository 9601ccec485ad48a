"""The ``dslam`` command line: ``dslam run|train|eval|sweep ...``.

Every command takes ``--set key=value`` overrides (validated like the YAML) and,
where it runs a filter, ``--data SPEC``.
"""

from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence

from dslam.config import ConfigError, load_config
from dslam.data.stream import DataError
from dslam.errors import OutputError
from dslam.experiments.cpus import pin_cpus
from dslam.experiments.run import run_config
from dslam.io import check_output_dir


def add_common(p: argparse.ArgumentParser, config_positional: bool = True) -> None:
    if config_positional:
        p.add_argument("config", help="YAML config file (e.g. configs/sim.yaml)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set noise.range_std_m=0.2 (repeatable)",
    )
    p.add_argument(
        "--data",
        default=None,
        metavar="SPEC",
        help="dataset spec overriding data.spec: sim, carpark, victoria_park/full, "
        "victoria_park/noassoc, victoria_park/aa3, utias/MRCLAM_DatasetK/RobotN",
    )
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default results/<name>/)")


def load_cli_config(path: Optional[str], overrides: Sequence[str], data: Optional[str] = None):
    ov = list(overrides)
    if data is not None:
        ov.append(f"data.spec={data}")
    return load_config(path, ov)


def cmd_run(args) -> int:
    cfg = load_cli_config(args.config, args.overrides, args.data)
    run_config(cfg, out_dir=args.out)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dslam", description="Differentiable EKF-SLAM in JAX")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run the filter on a dataset and write results/<name>/")
    add_common(p)
    p.set_defaults(func=cmd_run)
    for mod in ("dslam.learn.cli", "dslam.experiments.sweep_cli"):
        try:
            module = __import__(mod, fromlist=["add_parsers"])
        except ModuleNotFoundError as e:
            if e.name != mod:
                raise
            continue
        module.add_parsers(sub, add_common)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if argv is None:  # the console script (not a call from Python): one XLA thread unless
        # DSLAM_CPUS says otherwise (dslam.experiments.cpus)
        try:
            pin_cpus("1", slot=getattr(args, "process_id", None))
        except ValueError as e:
            print(f"dslam: error: {e}", file=sys.stderr)
            return 2
    try:
        if getattr(args, "out", None) is not None:  # every command: a file or an unwritable folder, before any work
            check_output_dir(args.out)
        return int(args.func(args) or 0)
    except (ConfigError, DataError, FileNotFoundError, OutputError) as e:
        print(f"dslam {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a file the command was given that the system refuses: named, no traceback
        print(f"dslam {args.command}: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
