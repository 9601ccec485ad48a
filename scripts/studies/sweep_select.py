"""Choose a configuration from a training sweep by its validation loss, averaged over seeds.

    python scripts/studies/sweep_select.py results/studies/carpark_learned_select/carpark_learned_select \
        [--seed-key train.seed] [--metric train_best_loss] [--terms pose=1,nll=0.05]
        [--out results/studies/carpark_learned_select/carpark_learned_select.md]

Reads the sweep's ``points.csv`` (``dslam sweep`` of learning keys: every point is a training
run) and groups the points by every swept key except the seed key. Each group's score is the
mean of ``--metric`` (lower is better) over its seeds; a group with a failed or missing seed
is not eligible. Writes a table of the groups, best first, and the selection: the best group
and, within it, the seed with the lowest metric.

``--terms NAME=W,...``: when the swept keys change the loss weights, the runs' own validation
losses are not comparable. The metric is then recomputed for every run from its
``runs/pNNNNN/train_summary.json``: the sum of W times the validation term ``val_NAME`` at the
epoch the run kept (its ``best_epoch``), i.e. every run scored with the same weights.

Only the ranking metric is read and shown. The sweep's other columns (map, ATE) come from
evaluating each run on its ``data.spec``, which for the car park is the whole log, test part
included: they must not take part in a choice, so this script does not print them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dslam.experiments.studies.select import (  # noqa: F401  (the tests and other scripts read them here)
    ONLY_ARM,
    add_term_metric,
    load_points,
    parse_terms,
    rank,
    report,
)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweep_dir")
    ap.add_argument("--seed-key", default="train.seed")
    ap.add_argument("--metric", default="train_best_loss")
    ap.add_argument(
        "--terms",
        default=None,
        metavar="NAME=W,...",
        help="score every run by sum W * val_NAME at its kept epoch instead of --metric",
    )
    ap.add_argument("--out", default=None, help="markdown report (default: print only)")
    args = ap.parse_args(argv)
    from dslam.io import command_line, write_text

    sweep_dir = Path(args.sweep_dir)
    rows, keys = load_points(sweep_dir)
    metric = args.metric if args.terms is None else add_term_metric(rows, sweep_dir, parse_terms(args.terms))
    ranked = rank(rows, keys, args.seed_key, metric)
    text = report(
        ranked, sweep_dir, metric, args.seed_key, command_line("python scripts/studies/sweep_select.py", argv)
    )
    print(text)
    if args.out:
        write_text(args.out, text)
    return 0 if ranked[0]["eligible"] else 1


if __name__ == "__main__":
    sys.exit(main())
