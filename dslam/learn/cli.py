"""``dslam train`` and ``dslam eval`` (discovered by :mod:`dslam.cli`).

    dslam train CONFIG [--data SPEC ...] [--resume] [--set KEY=VALUE ...] [--out DIR]
    dslam eval --config CONFIG --checkpoint PATH [--data SPEC] [--out DIR] [--set KEY=VALUE ...]

``train --data`` (repeatable, or comma-separated) replaces ``train.train_data``;
the run folder is ``--out`` or ``<output.root>/<name>/``. ``eval`` without
``--config`` uses the checkpoint's own config; its output folder defaults to
``<output.root>/<name>/eval_<spec>/``.
"""

from __future__ import annotations

import json
import sys


def _train_parser(sub, add_common):
    p = sub.add_parser("train", help="train noise parameters / a neural correction through the filter")
    p.add_argument("config", help="YAML config file (e.g. configs/sim_learn.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (repeatable)")
    p.add_argument("--data", action="append", default=None, metavar="SPEC",
                   help="training dataset spec(s), replacing train.train_data (repeatable or comma-separated; "
                        "sim:SEED for another simulator seed)")
    p.add_argument("--out", default=None, metavar="DIR", help="run folder (default results/<name>/)")
    p.add_argument("--resume", action="store_true", help="continue from DIR/last.eqx exactly where it stopped")
    p.add_argument("--stop-after", type=int, default=None, metavar="N",
                   help="stop after N epochs of this invocation (resume later with --resume)")
    p.set_defaults(func=cmd_train)


def _eval_parser(sub, add_common):
    p = sub.add_parser("eval", help="run a trained filter (checkpoint) on a dataset; writes summary.json etc.")
    add_common(p, config_positional=False)
    p.add_argument("--config", default=None, metavar="CONFIG",
                   help="YAML config for the data / evaluation settings (default: the checkpoint's config)")
    p.add_argument("--checkpoint", required=True, metavar="PATH", help="checkpoint.eqx (or last.eqx)")
    p.set_defaults(func=cmd_eval)


def add_parsers(sub, add_common) -> None:
    _train_parser(sub, add_common)
    _eval_parser(sub, add_common)


def _specs(values):
    out = []
    for v in values or []:
        out.extend(s.strip() for s in v.split(",") if s.strip())
    return out


def cmd_train(args) -> int:
    from dslam.cli import load_cli_config
    from dslam.learn.checkpoint import CheckpointError
    from dslam.learn.train import TrainingError, train
    ov = list(args.overrides)
    specs = _specs(args.data)
    if specs:
        ov.append("train.train_data=" + json.dumps(specs))
    cfg = load_cli_config(args.config, ov)
    try:
        train(cfg, out_dir=args.out, resume=args.resume, stop_after=args.stop_after)
    except (TrainingError, CheckpointError, ValueError) as e:
        if type(e).__name__ in ("ConfigError", "DataError"):
            raise
        print(f"dslam train: error: {e}", file=sys.stderr)
        return 3
    return 0


def cmd_eval(args) -> int:
    from dslam.cli import load_cli_config
    from dslam.learn import checkpoint as ckpt
    from dslam.learn.train import evaluate
    if args.config is None:
        header, _ = ckpt.read_header(args.checkpoint)
        from dslam.config import apply_overrides, config_from_dict, config_to_dict
        base = config_to_dict(ckpt.config_from_text(header["config_yaml"], args.checkpoint))
        ov = list(args.overrides) + ([f"data.spec={args.data}"] if args.data else [])
        cfg = config_from_dict(apply_overrides(base, ov), args.checkpoint)
    else:
        cfg = load_cli_config(args.config, args.overrides, args.data)
    try:
        evaluate(cfg, args.checkpoint, spec=args.data, out_dir=args.out)
    except ckpt.CheckpointError as e:
        print(f"dslam eval: error: {e}", file=sys.stderr)
        return 2
    return 0
