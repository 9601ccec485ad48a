"""Choose a configuration from a training sweep by its validation loss, averaged over seeds.

    python scripts/sweep_select.py results/carpark_learned_select \
        [--seed-key train.seed] [--metric train_best_loss] [--out results/carpark_learned_select.md]

Reads the sweep's ``points.csv`` (``dslam sweep`` of learning keys: every point is a training
run) and groups the points by every swept key except the seed key. Each group's score is the
mean of ``--metric`` (lower is better) over its seeds; a group with a failed or missing seed
is not eligible. Writes a table of the groups, best first, and the selection: the best group
and, within it, the seed with the lowest metric.

Only the ranking metric is read and shown. The sweep's other columns (map, ATE) come from
evaluating each run on its ``data.spec``, which for the car park is the whole log, test part
included: they must not take part in a choice, so this script does not print them.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np


def load_points(sweep_dir: Path) -> tuple[list[dict], list[str]]:
    """(rows of points.csv, the swept keys) of a sweep folder."""
    import yaml
    path = sweep_dir / "points.csv"
    if not path.exists():
        raise SystemExit(f"sweep_select: {path} does not exist (run the sweep first)")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    spec = yaml.safe_load((sweep_dir / "sweep.yaml").read_text())
    return rows, list(spec["params"])


def rank(rows: list[dict], keys: list[str], seed_key: str, metric: str) -> list[dict]:
    """Groups (every key but ``seed_key``), best mean ``metric`` first; ineligible groups last."""
    if seed_key not in keys:
        raise SystemExit(f"sweep_select: '{seed_key}' is not a swept key ({', '.join(keys)})")
    group_keys = [k for k in keys if k != seed_key]
    groups: dict = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in group_keys), []).append(r)
    seeds = sorted({r[seed_key] for r in rows})
    out = []
    for values, members in groups.items():
        vals = [float(r[metric]) for r in members if r.get("status") == "ok" and r.get(metric) not in (None, "")]
        ok = len(vals) == len(seeds) and all(np.isfinite(vals))
        best_seed = min(members, key=lambda r: float(r[metric]))[seed_key] if ok else None
        out.append({"values": dict(zip(group_keys, values)), "scores": vals, "eligible": ok, "best_seed": best_seed,
                    "mean": float(np.mean(vals)) if ok else float("inf"),
                    "std": float(np.std(vals)) if ok else float("nan")})
    return sorted(out, key=lambda g: (not g["eligible"], g["mean"]))


def report(ranked: list[dict], sweep_dir: Path, metric: str, seed_key: str, cmdline: str) -> str:
    keys = list(ranked[0]["values"])
    lines = [f"# Selection from the training sweep `{sweep_dir.name}`", "",
             f"Command: `{cmdline}`. Score: the mean of `{metric}` (lower is better) over the seeds "
             f"(`{seed_key}`); only this column is read (the sweep's map and ATE columns include test data "
             f"and take no part).", "",
             "| " + " | ".join(keys) + f" | {metric} (mean ± std) | per seed |",
             "|" + "---|" * (len(keys) + 2)]
    for i, g in enumerate(ranked):
        mark = " **(selected)**" if i == 0 and g["eligible"] else ""
        score = f"{g['mean']:.4f} ± {g['std']:.4f}" if g["eligible"] else "not eligible (a seed failed)"
        lines.append("| " + " | ".join(g["values"][k] for k in keys) + f"{mark} | {score} | "
                     + " / ".join(f"{v:.4f}" for v in g["scores"]) + " |")
    best = ranked[0]
    lines += ["", "Selected: " + (", ".join(f"`{k}={v}`" for k, v in best["values"].items())
                                  + f"; within it, the seed with the lowest `{metric}`: `{seed_key}={best['best_seed']}`"
                                  if best["eligible"] else "none (no eligible group)")]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweep_dir")
    ap.add_argument("--seed-key", default="train.seed")
    ap.add_argument("--metric", default="train_best_loss")
    ap.add_argument("--out", default=None, help="markdown report (default: print only)")
    args = ap.parse_args(argv)
    from dslam.io import write_text
    sweep_dir = Path(args.sweep_dir)
    rows, keys = load_points(sweep_dir)
    ranked = rank(rows, keys, args.seed_key, args.metric)
    text = report(ranked, sweep_dir, args.metric, args.seed_key,
                  "python scripts/sweep_select.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    print(text)
    if args.out:
        write_text(args.out, text)
    return 0 if ranked[0]["eligible"] else 1


if __name__ == "__main__":
    sys.exit(main())
