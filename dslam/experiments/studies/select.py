"""Choosing a configuration from a training sweep by its validation loss averaged over seeds
(``scripts/studies/sweep_select.py`` is the command; the car-park studies reuse the parts).

Only the ranking metric is read: a sweep's map and ATE columns come from evaluating each run on
its ``data.spec``, which for the car park is the whole log, test part included, so they must
take no part in a choice.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import yaml


def load_points(sweep_dir: Path) -> tuple[list[dict], list[str]]:
    """(rows of points.csv, the swept keys) of a sweep folder."""
    path = sweep_dir / "points.csv"
    if not path.exists():
        raise SystemExit(f"sweep_select: {path} does not exist (run the sweep first)")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    spec = yaml.safe_load((sweep_dir / "sweep.yaml").read_text())
    return rows, list(spec["params"])


def parse_terms(text: str) -> dict:
    """``"pose=1,nll=0.05"`` -> ``{"pose": 1.0, "nll": 0.05}``."""
    out = {}
    for part in text.split(","):
        name, sep, w = part.partition("=")
        try:
            out[name.strip()] = float(w)
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise SystemExit(f"sweep_select: --terms: '{part}' is not NAME=WEIGHT (e.g. pose=1,nll=0.05)")
    return out


def add_term_metric(rows: list[dict], sweep_dir: Path, terms: dict) -> str:
    """Add to every ok row the metric ``sum_k w_k * val_k`` at its kept epoch (see the module
    docstring); returns the metric's name."""
    name = "val(" + ", ".join(f"{k}={w:g}" for k, w in terms.items()) + ")"
    for r in rows:
        if r.get("status") != "ok":
            continue
        path = sweep_dir / "runs" / f"p{int(r['point']):05d}" / "train_summary.json"
        if not path.exists():
            raise SystemExit(f"sweep_select: --terms needs {path} (the run's train summary)")
        s = json.loads(path.read_text())
        row = s["history"][int(s["best_epoch"]) - 1]
        missing = [k for k in terms if f"val_{k}" not in row]
        if missing:
            raise SystemExit(
                f"sweep_select: {path}: no validation term(s) {', '.join('val_' + k for k in missing)} "
                f"in its history (terms there: {', '.join(k for k in row if k.startswith('val_'))})"
            )
        r[name] = sum(w * float(row[f"val_{k}"]) for k, w in terms.items())
    return name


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
        out.append(
            {
                "values": dict(zip(group_keys, values)),
                "scores": vals,
                "eligible": ok,
                "best_seed": best_seed,
                "mean": float(np.mean(vals)) if ok else float("inf"),
                "std": float(np.std(vals)) if ok else float("nan"),
            }
        )
    return sorted(out, key=lambda g: (not g["eligible"], g["mean"]))


#: The arm's name in a sweep that varies nothing but the seed.
ONLY_ARM = "the only arm (only the seed varies)"


def report(ranked: list[dict], sweep_dir: Path, metric: str, seed_key: str, cmdline: str) -> str:
    keys = list(ranked[0]["values"])
    lines = [
        f"# Selection from the training sweep `{sweep_dir.name}`",
        "",
        f"Command: `{cmdline}`. Score: the mean of `{metric}` (lower is better) over the seeds "
        f"(`{seed_key}`); only this column is read (the sweep's map and ATE columns include test data "
        f"and take no part).",
        "",
        "| " + (" | ".join(keys) or "arm") + f" | {metric} (mean ± std) | per seed |",
        "|" + "---|" * (max(len(keys), 1) + 2),
    ]
    for i, g in enumerate(ranked):
        mark = " **(selected)**" if i == 0 and g["eligible"] else ""
        score = f"{g['mean']:.4f} ± {g['std']:.4f}" if g["eligible"] else "not eligible (a seed failed)"
        lines.append(
            "| "
            + (" | ".join(g["values"][k] for k in keys) or ONLY_ARM)
            + f"{mark} | {score} | "
            + " / ".join(f"{v:.4f}" for v in g["scores"])
            + " |"
        )
    best = ranked[0]
    lines += [
        "",
        "Selected: "
        + (
            (", ".join(f"`{k}={v}`" for k, v in best["values"].items()) or ONLY_ARM)
            + f"; within it, the seed with the lowest `{metric}`: `{seed_key}={best['best_seed']}`"
            if best["eligible"]
            else "none (no eligible group)"
        ),
    ]
    return "\n".join(lines) + "\n"
