"""The car-park config's selection procedure, repeated on fresh seeds: what it gives, not one draw.

    python scripts/carpark_replicate.py [--group 3] [--terms pose=1,nll=0.05,innovation_nll=0.1] [--out results/carpark_replicate.md]

``configs/carpark_learned.yaml`` is the result of a procedure: train seeds 0, 1, 2 and keep the
run with the lowest validation loss (GPS, 55-70 % of the log; scored with the weights
``--terms``, as ``scripts/sweep_select.py --terms`` does; the default is the config's own loss,
which chose its seed). This script takes every run of the
config in each variant of :data:`VARIANTS` (the points of its training sweeps whose resolved
config equals the config's with the variant's overrides, up to the seed and ``output.plots``).
It orders them by seed, splits them into consecutive groups of
``--group`` seeds, and applies the procedure to each group. It reports the test numbers of the
run each group keeps (map RMSE against the surveyed beacons, ATE on the held-out last 30 %) and,
for comparison, of all runs. Nothing is chosen here; the test columns are read only to report.

Needs the sweeps' run folders (``runs/pNNNNN/train_summary.json``, git-ignored): in a fresh
clone run the sweeps first (``dslam sweep configs/sweeps/carpark_latency_select.yaml``,
``carpark_latency_replicate.yaml``, ``carpark_split_replicate.yaml``; about 15 s a run).
Writes ``--out``, ``<out>.json`` and ``<out>.png`` (validation score against the test numbers).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

TEST_COLUMNS = ("landmark_rmse_m", "landmarks_matched", "landmarks_spurious", "ate_last30_rmse_m", "ate_rmse_m",
                "nees_mean")


def _sweep_select():
    """scripts/sweep_select.py as a module (scripts are not a package), loaded once."""
    from dslam.io import load_module
    return load_module(Path(__file__).with_name("sweep_select.py"))


def config_runs(sweep_dirs, config_path: Path, terms: dict, seed_key: str = "train.seed", overrides=()) -> list:
    """Every ok run of the sweeps whose resolved config is ``config_path``'s (with ``overrides``)
    up to the seed:
    dicts with ``seed``, ``sweep``, ``point``, ``val`` (the ``terms`` score) and the test columns,
    one per seed (a seed found twice must agree, else SystemExit)."""
    from dslam.config import load_config
    sel = _sweep_select()
    base = load_config(config_path, list(overrides))
    runs = {}
    for d in map(Path, sweep_dirs):
        rows, keys = sel.load_points(d)
        metric = sel.add_term_metric(rows, d, terms)
        for r in rows:
            if r.get("status") != "ok":
                continue
            over = [f"{k}={r[k]}" for k in keys if k != seed_key]
            # the overrides go on the sweep's recorded base too: they say how its runs were made
            # (a base_config.yaml written before a key existed reads as that key's default)
            cfg = load_config(d / "base_config.yaml", list(overrides) + over + [
                f"{seed_key}={base.train.seed}", f"output.plots={str(base.output.plots).lower()}"])
            if cfg != base:
                continue
            seed = int(float(r[seed_key]))
            rec = {"seed": seed, "sweep": d.name, "point": int(r["point"]), "val": float(r[metric])}
            rec.update({c: float(r[c]) for c in TEST_COLUMNS})
            if seed in runs and abs(runs[seed]["val"] - rec["val"]) > 1e-9 * max(1.0, abs(rec["val"])):
                raise SystemExit(f"carpark_replicate: seed {seed} has two different runs "
                                 f"({runs[seed]['sweep']} and {d.name})")
            runs.setdefault(seed, rec)
    return [runs[s] for s in sorted(runs)]


def replicate(runs: list, group: int) -> list:
    """Consecutive groups of ``group`` runs (by seed; a short last group is dropped), each with
    the run of lowest ``val``: ``[{"seeds": [...], "kept": run}, ...]``."""
    out = []
    for i in range(0, len(runs) - group + 1, group):
        g = runs[i:i + group]
        out.append({"seeds": [r["seed"] for r in g], "kept": min(g, key=lambda r: r["val"])})
    return out


#: (label, sweep folders, overrides that make the config the runs were made with)
#: (label, sweep folders, overrides of the config) of each variant reported. The runs of the
#: config before the laser latency (data.laser_time_offset_s = 0: carpark_innov_select,
#: carpark_seed_replicate, carpark_clip_replicate) are in the committed report's history, not here:
#: their run folders are not committed.
VARIANTS = (
    ("the config (laser stamps -25 ms)", ("results/carpark_latency_select", "results/carpark_latency_replicate",
                                          "results/carpark_split_replicate"), ()),
)


def _fmt(r: dict) -> str:
    return (f"{r['landmark_rmse_m']:.3f} | {int(r['landmarks_matched'])} | {int(r['landmarks_spurious'])} | "
            f"{r['ate_last30_rmse_m']:.3f} | {r['ate_rmse_m']:.3f} | {r['nees_mean']:.2f}")


def _agg(rs: list, c: str) -> str:
    return f"{np.mean([r[c] for r in rs]):.3f} ± {np.std([r[c] for r in rs]):.3f}"


def variant_section(label: str, sweeps, runs: list, groups: list) -> list:
    """Markdown lines of one variant: the kept run of each group, then every run."""
    kept = [g["kept"] for g in groups]
    lines = [f"## {label}", "", "Runs from " + ", ".join(f"`{s}`" for s in sweeps) + ".", "",
             "| seeds | kept seed | validation | map RMSE [m] | matched | spurious | ATE last 30 % [m] "
             "| ATE whole [m] | pose NEES |", "|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {', '.join(map(str, g['seeds']))} | {g['kept']['seed']} | {g['kept']['val']:.4f} | "
              f"{_fmt(g['kept'])} |" for g in groups]
    lines += ["", f"Kept runs, mean ± std over the {len(kept)} groups: map {_agg(kept, 'landmark_rmse_m')} m, "
              f"last 30 % {_agg(kept, 'ate_last30_rmse_m')} m. Every run ({len(runs)} seeds): validation "
              f"{np.mean([r['val'] for r in runs]):.4f} ± {np.std([r['val'] for r in runs]):.4f}, map "
              f"{_agg(runs, 'landmark_rmse_m')} m, last 30 % {_agg(runs, 'ate_last30_rmse_m')} m.", "",
              "| seed | validation | map RMSE [m] | matched | spurious | ATE last 30 % [m] | ATE whole [m] "
              "| pose NEES |", "|---|---|---|---|---|---|---|---|"]
    return lines + [f"| {r['seed']} | {r['val']:.4f} | {_fmt(r)} |" for r in runs] + [""]


def plot(variants: list, path: Path) -> None:
    """Validation score against the two test numbers, one point per seed (the kept run of each
    group ringed): how well the validation loss ranks runs on the held-out data."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dslam.io import save_figure
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for (col, lab), ax in zip((("landmark_rmse_m", "map RMSE vs the beacons [m]"),
                               ("ate_last30_rmse_m", "ATE on the held-out last 30 % [m]")), axes):
        for i, v in enumerate(variants):
            c = f"C{i}"
            ax.scatter([r["val"] for r in v["runs"]], [r[col] for r in v["runs"]], color=c, s=25,
                       label=v["label"])
            for r in v["runs"]:
                ax.annotate(str(r["seed"]), (r["val"], r[col]), fontsize=7, color=c,
                            xytext=(3, 3), textcoords="offset points")
            kept = [g["kept"] for g in v["groups"]]
            ax.scatter([r["val"] for r in kept], [r[col] for r in kept], s=120, facecolors="none",
                       edgecolors=c, linewidths=1.5)
        ax.axhline({"landmark_rmse_m": 0.12, "ate_last30_rmse_m": 0.15}[col], color="k", ls="--", lw=0.8,
                   label="target")
        ax.set(xlabel="validation score (lower is better; GPS, 55-70 % of the log)", ylabel=lab, yscale="log")
        ax.grid(alpha=0.3, which="both")
    axes[1].legend(fontsize=7, loc="center right")
    fig.suptitle("car park: validation against the test, one point per seed (ringed: kept by the procedure)",
                 fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/carpark_learned.yaml")
    ap.add_argument("--group", type=int, default=3)
    ap.add_argument("--terms", default="pose=1,nll=0.05,innovation_nll=0.1")
    ap.add_argument("--out", default="results/carpark_replicate.md")
    args = ap.parse_args(argv)
    from dslam.io import command_line, write_report
    terms = _sweep_select().parse_terms(args.terms)
    cmd = command_line("python scripts/carpark_replicate.py", argv)
    lines = [f"# Car park: the config's selection procedure, repeated on groups of {args.group} seeds", "",
             f"Command: `{cmd}`. Runs of `{args.config}` that differ only in `train.seed`. The procedure: in each "
             f"group of {args.group} consecutive seeds keep the run with the lowest validation score "
             f"`val({args.terms})` (GPS, 55-70 % of the log). Test columns: map RMSE against the surveyed "
             "beacons (all 15 matched is the target's condition), ATE against GPS on the held-out last 30 % "
             "and over the whole log, pose NEES. They are reported, never used to choose.", ""]
    data = {"command": cmd, "terms": terms, "group": args.group, "variants": []}
    for label, sweeps, overrides in VARIANTS:
        runs = config_runs(sweeps, Path(args.config), terms, overrides=list(overrides))
        if len(runs) < args.group:
            raise SystemExit(f"carpark_replicate: {label}: {len(runs)} run(s) of {args.config} "
                             f"{' '.join(overrides)} in {', '.join(sweeps)}; need at least --group {args.group}")
        groups = replicate(runs, args.group)
        lines += variant_section(label, sweeps, runs, groups)
        data["variants"].append({"label": label, "sweeps": list(sweeps), "overrides": list(overrides),
                                 "groups": groups, "runs": runs})
    png = Path(args.out).with_suffix(".png")
    lines[3:3] = ["", f"![validation against the test]({png.name})"]
    plot(data["variants"], png)
    write_report(args.out, lines, data)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
