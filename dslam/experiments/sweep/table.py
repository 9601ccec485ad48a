"""The results table: ``points.csv`` (read, written atomically), one row per point, and the best
points by each ranked metric (``best.json``)."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from dslam.config import config_hash
from dslam.experiments.sweep.spec import LEAD_COLUMNS, SEED_KEY, Point, SweepSpec, _is_number, format_value
from dslam.io import write_text
from dslam.metrics import aligned_match_ok


def read_points_csv(path) -> tuple[list, list]:
    """(columns, rows as dicts of strings); ([], []) if the file does not exist."""
    path = Path(path)
    if not path.exists():
        return [], []
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames or []), [dict(r) for r in reader]


def columns_for(spec: SweepSpec, rows: Sequence[dict]) -> list:
    """Column order: point, group, status, config_hash, swept keys, ranked metrics, the rest sorted."""
    keys = spec.keys
    ranked = [m.name for m in spec.metrics]
    fixed = set(LEAD_COLUMNS) | set(keys) | set(ranked)
    rest = sorted({k for r in rows for k in r if k not in fixed})
    present = {k for r in rows for k in r}
    return list(LEAD_COLUMNS) + keys + [m for m in ranked if m in present or not rows] + rest


def write_points_csv(path, spec: SweepSpec, rows: Sequence[dict]) -> None:
    """Atomically (re)write points.csv, rows sorted by point index."""
    rows = sorted(rows, key=lambda r: int(r["point"]))
    cols = columns_for(spec, rows)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n", extrasaction="raise")
    w.writeheader()
    for r in rows:
        w.writerow({c: r.get(c, "") for c in cols})
    write_text(path, buf.getvalue())


def summary_row(point: Point, summary: Optional[dict], status: str = "ok") -> dict:
    """points.csv row (all strings) of an evaluated point."""
    row = {"point": str(point.index), "group": point.group, "status": status, "config_hash": config_hash(point.cfg)}
    for k, v in point.values.items():
        row[k] = format_value(v)
    for k, v in (summary or {}).items():
        if isinstance(v, (dict, list)) and not (isinstance(v, list) and all(_is_number(x) for x in v)):
            continue  # nested training output (history, learned values): not a table cell
        row[k] = format_value(v)
    return row


def _float(cell) -> Optional[float]:
    """A metric cell as a number (true/false as 1/0); None if empty or not a number."""
    if cell is None or cell == "":
        return None
    if cell in ("true", "false"):
        return float(cell == "true")
    try:
        x = float(cell)
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def _defined(metric: str, row: dict) -> bool:
    """False where ``row``'s value of ``metric`` comes from a degenerate landmark match (an aligned
    landmark metric of too few matched landmarks, :func:`dslam.metrics.aligned_match_ok`), also in a
    points.csv written before that rule: such a value is undefined and never ranked."""
    if "landmark_aligned" not in metric:
        return True
    prefix = metric[: metric.index("landmark_aligned")]  # "" or "reference_"
    cells = [_float(row.get(prefix + k)) for k in ("landmarks_matched", "landmarks_true", "landmarks_estimated")]
    if any(c is None for c in cells):
        return True  # counts not recorded: the metric decided
    return aligned_match_ok(*(int(c) for c in cells))


def best_points(spec: SweepSpec, rows: Sequence[dict]) -> dict:
    """best.json content: per ranked metric the best point (rows with no value skipped);
    with several seeds also the best parameter combination by the mean over seeds."""
    out: dict = {"sweep": spec.name, "points": len(rows), "metrics": {}}
    keys = spec.keys
    for m in spec.metrics:
        ok_rows = [r for r in rows if r.get("status", "ok") == "ok"]
        scored = [(v, r) for r in ok_rows if (v := _float(r.get(m.name))) is not None and _defined(m.name, r)]
        entry: dict = {"direction": "max" if m.maximize else "min", "evaluated": len(scored)}
        if len(scored) < len(ok_rows):
            entry["undefined"] = len(ok_rows) - len(scored)  # ok points without a value of this metric
        not_ok = len(rows) - len(ok_rows)
        if not_ok:
            entry["not_ok"] = not_ok  # nonfinite / diverged points, never ranked
        if scored:
            sign = -1.0 if m.maximize else 1.0
            v, r = min(scored, key=lambda t: (sign * t[0], int(t[1]["point"])))  # ties: lowest point index
            entry.update(
                value=v,
                point=int(r["point"]),
                group=r["group"],
                config_hash=r.get("config_hash"),
                values={k: _cell_value(r.get(k, "")) for k in keys},
            )
        else:
            entry.update(value=None, point=None, note="no point produced this metric")
        if spec.seeds is not None and len(spec.seeds) > 1:
            combos: dict = {}  # combination -> {seed: value} (a combination drawn twice: one value a seed)
            for v, r in scored:
                combos.setdefault(tuple(r.get(k, "") for k in keys if k != SEED_KEY), {})[r.get(SEED_KEY, "")] = v
            want = {format_value(sd) for sd in spec.seeds}
            full = {c: float(np.mean(list(vs.values()))) for c, vs in combos.items() if set(vs) == want}
            if full:
                pick = (max if m.maximize else min)(full, key=full.get)
                entry["mean_over_seeds"] = {
                    "value": full[pick],
                    "seeds": list(spec.seeds),
                    "values": {k: _cell_value(c) for k, c in zip([k for k in keys if k != SEED_KEY], pick)},
                }
        out["metrics"][m.name] = entry
    return out


def _cell_value(cell: str):
    """Inverse of format_value for reports (numbers, lists, strings)."""
    if cell == "":
        return None
    if ";" in cell:
        return [_cell_value(c) for c in cell.split(";")]
    try:
        return int(cell)
    except ValueError:
        pass
    try:
        return float(cell)
    except ValueError:
        return {"true": True, "false": False}.get(cell, cell)
