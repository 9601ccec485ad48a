"""The sweep's figures: one scatter per (ranked metric, swept key) in ``plots/``."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Sequence

import numpy as np

from dslam.experiments.sweep.spec import SweepSpec
from dslam.experiments.sweep.table import _cell_value, _float
from dslam.io import save_figure
from dslam.pipeline.plots import pyplot


def write_plots(out_dir, spec: SweepSpec, rows: Sequence[dict], best: dict) -> list:
    """One scatter per (ranked metric, swept key): ``plots/<metric>__<key>.png``."""
    plt = pyplot()
    out_dir = Path(out_dir) / "plots"
    written = []
    params = {p.key: p for p in spec.params}
    ok = [r for r in rows if r.get("status", "ok") == "ok"]
    for m in spec.metrics:
        for key in spec.keys:
            pts = [(r.get(key, ""), _float(r.get(m.name))) for r in ok]
            pts = [(x, y) for x, y in pts if y is not None]
            if not pts:
                continue
            xs_num = [_float(x) if ";" not in x else None for x, _ in pts]
            numeric = all(x is not None for x in xs_num)
            fig, ax = plt.subplots(figsize=(5.0, 3.6))
            ys = [y for _, y in pts]
            if numeric:
                xs = xs_num
                ax.scatter(xs, ys, s=14, alpha=0.6, label="points")
                ux = sorted(set(xs))
                if len(ux) < len(xs):  # repeated values (other keys vary): the mean per value
                    means = [float(np.mean([y for x, y in zip(xs, ys) if x == u])) for u in ux]
                    ax.plot(ux, means, "-", color="0.35", lw=1.2, label="mean")
                p = params.get(key)
                if p is not None and p.log and min(xs) > 0:
                    from matplotlib.ticker import FuncFormatter

                    ax.set_xscale("log")
                    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.4g}"))
                    ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
                    if len(ux) <= 8:
                        ax.set_xticks(ux)  # the swept values themselves
            else:
                cats = sorted({x for x, _ in pts}, key=lambda c: (str(type(_cell_value(c))), c))
                pos = {c: i for i, c in enumerate(cats)}
                xs = [pos[x] for x, _ in pts]
                ax.scatter(xs, ys, s=14, alpha=0.6, label="points")
                ax.set_xticks(range(len(cats)), cats, rotation=30 if len(cats) > 4 else 0)
            b = best["metrics"].get(m.name, {})
            if b.get("point") is not None:
                r = next(r for r in ok if int(r["point"]) == b["point"])
                bx = _float(r.get(key, "")) if numeric else pos[r.get(key, "")]
                if bx is not None:
                    ax.scatter(
                        [bx], [b["value"]], marker="*", s=140, color="red", zorder=3, label=f"best (point {b['point']})"
                    )
            ax.legend(fontsize=8)
            ax.set_xlabel(key)
            ax.set_ylabel(m.name)
            ax.set_title(f"{spec.name}: {m.name} vs {key}", fontsize=9)
            ax.grid(alpha=0.3)
            fname = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{m.name}__{key}").strip("_") + ".png"
            save_figure(fig, out_dir / fname)
            plt.close(fig)
            written.append(out_dir / fname)
    return written
