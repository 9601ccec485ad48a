#!/usr/bin/env python
"""The thesis's ANN "correction", reproduced and evaluated honestly.

    python scripts/thesis_ann.py [--slam-csv PATH] [--out results] [--thesis-dir ../shared/thesis]

Writes ``<out>/thesis_ann.md`` (tables: the published protocol, its in-sample inversion,
leave-one-beacon-out with SLAM estimates as input beside rigid/affine alignment, and
simulator-to-car-park transfer when a simulator hook is available) and the figures
``<out>/thesis_ann/error_histogram.png`` (thesis Fig. 5.9 analogue) and
``<out>/thesis_ann/training_performance.png`` (Fig. 5.10 analogue).

By default the SLAM map is the thesis's own Table 5.2; ``--slam-csv`` (columns
``beacon_row,x,y``, beacon_row as in the thesis table) adds our SLAM estimates.
"""

from __future__ import annotations

import argparse
import csv
import inspect
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dslam.io import save_figure, write_text  # noqa: E402
from dslam.learn import thesis_ann as ta  # noqa: E402

TABLE = "table_5_2_and_5_3.csv"
# Published Table 5.10 averages of ½(t − y)² (x, y).
PUBLISHED_HALF_SQ = {"SLAM": (0.0941, 0.0152), "ANN": (0.0770, 0.0124)}


def log(msg: str) -> None:
    print(f"[thesis_ann] {msg}", flush=True)


# ----------------------------------------------------------------------------- inputs
def load_thesis_table(thesis_dir: Path) -> dict:
    path = thesis_dir / TABLE
    if not path.is_file():
        raise SystemExit(
            f"error: thesis table not found: {path.resolve()} "
            f"(pass --thesis-dir pointing at the folder holding {TABLE})"
        )
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    col = lambda a, b: np.array([[float(r[a]), float(r[b])] for r in rows])
    return {
        "beacon_row": np.array([int(r["beacon_row"]) for r in rows]),
        "true": col("original_x", "original_y"),
        "slam": col("thesis_slam_x", "thesis_slam_y"),
        "ann": col("thesis_ann_x", "thesis_ann_y"),
        "path": path,
    }


def load_our_slam(path: Path, beacon_row: np.ndarray) -> np.ndarray:
    if not path.is_file():
        raise SystemExit(f"error: --slam-csv not found: {path}")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    need = {"beacon_row", "x", "y"}
    if not rows or not need <= set(rows[0]):
        raise SystemExit(f"error: {path} needs columns beacon_row,x,y")
    by_row = {int(r["beacon_row"]): (float(r["x"]), float(r["y"])) for r in rows}
    missing = [int(b) for b in beacon_row if int(b) not in by_row]
    if missing:
        raise SystemExit(f"error: {path} lacks beacon_row(s) {missing}")
    est = np.array([by_row[int(b)] for b in beacon_row])
    if not np.all(np.isfinite(est)):
        raise SystemExit(f"error: {path} has non-finite estimates")
    return est


def get_sim_pairs(n_maps: int):
    """(pairs, None) from ``dslam.experiments.maps.simulated_maps``, or (None, reason)."""
    try:
        from dslam.experiments.maps import simulated_maps
    except Exception as e:  # noqa: BLE001 - any import failure means "not available"
        return None, f"`dslam.experiments.maps.simulated_maps` is unavailable ({type(e).__name__}: {e})"
    try:
        params = inspect.signature(simulated_maps).parameters
        kw = {}
        if "n_seeds" in params:
            kw["n_seeds"] = n_maps
        elif "seeds" in params:
            kw["seeds"] = list(range(n_maps))
        if "key" in params:
            kw["key"] = jax.random.PRNGKey(12345)
        pairs = [
            (np.asarray(s, float).reshape(-1, 2), np.asarray(t, float).reshape(-1, 2)) for s, t in simulated_maps(**kw)
        ]
    except Exception as e:  # noqa: BLE001
        return None, f"`simulated_maps` failed ({type(e).__name__}: {e})"
    if not pairs or any(len(s) != len(t) or len(s) == 0 or not np.all(np.isfinite(s)) for s, t in pairs):
        return None, "`simulated_maps` returned no usable (slam, true) pairs"
    return pairs, None


# ----------------------------------------------------------------------------- formatting
def pm(v: tuple, n: int, digits: int = 3) -> str:
    m, s = v
    return f"{m:.{digits}f}" if n <= 1 else f"{m:.{digits}f} ± {s:.{digits}f}"


def rows_table(rows: list[dict], source: str | None = None) -> str:
    head = (
        "| SLAM map | protocol | input | target | evaluated on | RMSE (m) | mean (m) | "
        "max (m) | fits |\n|---|---|---|---|---|---|---|---|---|\n"
    )
    out = []
    for r in rows:
        n = r["n_seeds"]
        name = r["protocol"] + (" *(in-sample)*" if r["in_sample"] else "")
        out.append(
            f"| {source or r.get('source', '')} | {name} | {r['input']} | {r['target']} | "
            f"{r['evaluated_on']} | {pm(r['rmse'], n)} | {pm(r['mean'], n)} | "
            f"{pm(r['max'], n)} | {n} |"
        )
    return head + "\n".join(out) + "\n"


def stop_summary(info: dict) -> str:
    reasons = [ta.STOP_REASONS[int(r)] for r in info["stop_reason"]]
    parts = [f"{reasons.count(k)}× {k}" for k in ("goal", "min_grad", "epochs") if k in reasons]
    final = np.array([p[int(k)] for p, k in zip(info["perf"], info["n_epochs"])])
    mse = np.array([p[int(k)] for p, k in zip(info["mse"], info["n_epochs"])])
    return (
        f"stopped by {', '.join(parts)}; epochs {int(info['n_epochs'].min())}–"
        f"{int(info['n_epochs'].max())}; final msereg {final.min():.4g}–{final.max():.4g}, "
        f"final training mse {mse.min():.3g}–{mse.max():.3g} m²"
    )


def _verdict(ann: dict, raw: dict, se2: dict) -> str:
    if ann["rmse"][0] > raw["rmse"]:
        return "worse than no correction"
    if ann["rmse"][0] > se2["rmse"][0]:
        return "better than no correction but worse than a rigid alignment"
    return "better than a rigid alignment"


def _sweep_text(sweep, default_ratio, raw, se2, aff) -> str:
    if not sweep:
        return ""
    r_best, best = min(sweep, key=lambda t: t[1]["rmse"][0])
    n = best["n_seeds"]
    v = best["rmse"][0]
    beaten = [nm for nm, b in (("rigid SE(2)", se2), ("affine", aff)) if v < b["rmse"][0]]
    head = "Regularisation matters." if beaten else "Regularisation matters, but does not rescue it."
    s = (
        f"- **{head}** Across γ ∈ "
        f"{{{', '.join(f'{r:g}' for r, _ in sweep)}}} (besides the default {default_ratio:g}) the best "
        f"held-out RMSE is {pm(best['rmse'], n)} m at γ = {r_best:g}, chosen in hindsight on the "
        f"held-out beacons; "
    )
    rel = "better" if v < raw["rmse"] else "worse"
    s += f"that is {rel} than raw SLAM ({raw['rmse']:.3f} m) and "
    if beaten:
        s += (
            f"beats the {' and '.join(beaten)} baseline(s) (SE(2) {se2['rmse'][0]:.3f} m, affine "
            f"{aff['rmse'][0]:.3f} m), but only with γ picked on the test beacons.\n"
        )
    else:
        s += (
            f"still worse than the 3-parameter rigid alignment ({se2['rmse'][0]:.3f} m) and the "
            f"affine fit ({aff['rmse'][0]:.3f} m).\n"
        )
    return s


# ----------------------------------------------------------------------------- figures
def fig_error_hist(res_a: dict, res_b: dict, true, slam, path: Path) -> None:
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    t_minus_y = (slam[None] - res_a["outputs"]).reshape(-1, 2) * 1000.0
    ax[0].hist([t_minus_y[:, 0], t_minus_y[:, 1]], bins=20, label=["x", "y"])
    ax[0].set(
        title="thesis protocol: training error t − y\n(targets = SLAM; MATLAB ploterrhist)",
        xlabel="error (mm)",
        ylabel="count (beacons × fits)",
    )
    ax[0].legend()
    e_out = (true[None] - res_a["outputs"]).reshape(-1, 2)
    e_se2 = true - res_b["se2_heldout"]
    bins = np.linspace(min(e_out.min(), e_se2.min()), max(e_out.max(), e_se2.max()), 25)
    for j, (c, nm) in enumerate((("C0", "x"), ("C1", "y"))):
        ax[1].hist(e_out[:, j], bins=bins, color=c, alpha=0.45, label=f"thesis ANN {nm} (beacons × fits)")
        ax[1].hist(e_se2[:, j], bins=bins, color=c, histtype="step", lw=2, label=f"LOO SE(2) {nm} (beacons)")
    ax[1].set(
        title="error vs surveyed beacons, true − output\n(thesis output vs LOO rigid alignment)",
        xlabel="error (m)",
        ylabel="count",
    )
    ax[1].legend(fontsize=8)
    e_loo = (true[None] - res_b["heldout"]).reshape(-1, 2)
    ax[2].hist([e_loo[:, 0], e_loo[:, 1]], bins=30, label=["x", "y"])
    ax[2].set(
        title="LOO ANN (input SLAM): held-out error\ntrue − output", xlabel="error (m)", ylabel="count (beacons × fits)"
    )
    ax[2].legend()
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def fig_training(res_a: dict, goal: float, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, info, c in (
        ("thesis (true→SLAM)", res_a["info"], "C0"),
        ("inverted (SLAM→true)", res_a["inverted_info"], "C1"),
    ):
        for s in range(info["perf"].shape[0]):
            n = int(info["n_epochs"][s]) + 1
            ep = np.arange(n)
            ax.semilogy(ep, info["perf"][s, :n], color=c, lw=1, label=f"{name}: msereg" if s == 0 else None)
            ax.semilogy(
                ep, info["mse"][s, :n], color=c, lw=0.8, ls="--", label=f"{name}: mse part (m²)" if s == 0 else None
            )
    ax.axhline(goal, color="k", ls=":", label=f"goal {goal:g}")
    ax.set(
        xlabel="epoch",
        ylabel="training performance",
        title="Training performance (thesis Fig. 5.10 analogue), all fits",
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


# ----------------------------------------------------------------------------- main
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--thesis-dir", type=Path, default=Path("../shared/thesis"))
    p.add_argument("--slam-csv", type=Path, default=None, help="our SLAM estimates: beacon_row,x,y")
    p.add_argument("--out", type=Path, default=Path("results"))
    p.add_argument("--seeds", type=int, default=5, help="fits (random inits) per protocol")
    p.add_argument("--epochs", type=int, default=50_000)
    p.add_argument("--goal", type=float, default=1e-3)
    p.add_argument("--reg-ratio", type=float, default=0.9, help="msereg ratio γ")
    p.add_argument(
        "--sweep-ratios", default="1.0,0.5,0.1,0.01", help="extra γ values for a LOO sensitivity table ('' to skip)"
    )
    p.add_argument("--sweep-seeds", type=int, default=3)
    p.add_argument("--sim-maps", type=int, default=10, help="simulated maps for section (c)")
    p.add_argument("--key", type=int, default=0)
    a = p.parse_args(argv)
    if a.seeds < 2:
        raise SystemExit("error: --seeds must be ≥ 2 (mean ± std over fits)")
    t0 = time.time()
    fit_kw = dict(epochs=a.epochs, goal=a.goal, reg_ratio=a.reg_ratio)
    tab = load_thesis_table(a.thesis_dir)
    true, slam_thesis = tab["true"], tab["slam"]
    log(f"thesis table {tab['path']} ({len(true)} beacons)")
    sources = [("thesis Table 5.2", slam_thesis)]
    if a.slam_csv is not None:
        sources.append((f"ours ({a.slam_csv.name})", load_our_slam(a.slam_csv, tab["beacon_row"])))
        log(f"our SLAM estimates from {a.slam_csv}")
    keys = jax.random.split(jax.random.PRNGKey(a.key), 8)

    res = {}
    for si, (src, slam) in enumerate(sources):
        log(f"[{src}] (a) thesis protocol, {a.seeds} fits ...")
        ra = ta.thesis_protocol(true, slam, jax.random.fold_in(keys[0], si), n_seeds=a.seeds, **fit_kw)
        log(
            f"[{src}]     RMSE vs truth {ra['rows'][1]['rmse'][0]:.4f} m "
            f"(raw SLAM {ra['raw']['rmse']:.4f}); inverted in-sample {ra['rows'][2]['rmse'][0]:.4f} m "
            f"({time.time() - t0:.0f} s)"
        )
        log(f"[{src}] (b) leave-one-beacon-out, {len(true)} folds × {a.seeds} fits ...")
        rb = ta.loo_protocol(slam, true, jax.random.fold_in(keys[1], si), n_seeds=a.seeds, **fit_kw)
        log(
            f"[{src}]     held-out RMSE: ANN {rb['rows'][1]['rmse'][0]:.3f} m, SE(2) "
            f"{rb['rows'][2]['rmse'][0]:.3f} m, affine {rb['rows'][3]['rmse'][0]:.3f} m "
            f"({time.time() - t0:.0f} s)"
        )
        res[src] = (ra, rb)

    sweep = []
    ratios = [float(r) for r in a.sweep_ratios.split(",") if r.strip()]
    for r in ratios:
        log(f"LOO sensitivity: γ = {r:g}, {a.sweep_seeds} fits per fold ...")
        rs = ta.loo_protocol(
            slam_thesis,
            true,
            jax.random.fold_in(keys[2], int(r * 1e6)),
            n_seeds=a.sweep_seeds,
            **{**fit_kw, "reg_ratio": r},
        )
        sweep.append((r, rs["rows"][1]))
        log(f"    held-out RMSE {rs['rows'][1]['rmse'][0]:.3f} m ({time.time() - t0:.0f} s)")

    log("(c) sim-to-real ...")
    pairs, why = get_sim_pairs(a.sim_maps)
    rc = None
    if pairs is not None:
        rc = ta.sim_to_real_protocol(pairs, slam_thesis, true, keys[3], n_seeds=a.seeds, **fit_kw)
        log(f"    car-park RMSE {rc['rows'][1]['rmse'][0]:.3f} m")
    else:
        log(f"    not run: {why}")

    # ------------------------------------------------------------------ figures
    figdir = a.out / "thesis_ann"
    ra0, rb0 = res[sources[0][0]]
    fig_error_hist(ra0, rb0, true, slam_thesis, figdir / "error_histogram.png")
    fig_training(ra0, a.goal, figdir / "training_performance.png")
    log(f"figures in {figdir}")

    # ------------------------------------------------------------------ report
    L = []
    L.append("# The thesis's ANN baseline, reproduced and evaluated honestly\n")
    L.append(
        f"Generated by `python scripts/thesis_ann.py` ({time.strftime('%Y-%m-%d %H:%M')}); "
        f"thesis table: `{tab['path']}`; library `dslam/learn/thesis_ann.py`.\n"
    )
    L.append("## Setup\n")
    L.append(
        f"- Network: MATLAB `feedforwardnet(30, 'trainrp')` re-implemented in JAX/equinox, float64: "
        f"`mapminmax` to [-1, 1] on inputs and targets (fitted on the training points only), "
        f"30 hidden `tansig` units (MATLAB's default hyperbolic-tangent sigmoid), linear output, "
        f"Nguyen–Widrow initialisation.\n"
        f"- Training: `trainrp` Rprop (δ0 0.07, ×1.2 / ×0.5, δmax 50), up to {a.epochs:,} epochs, "
        f"goal {a.goal:g}, min_grad 1e-5, performance `msereg` = γ·mse + (1−γ)·msw with "
        f"γ = {a.reg_ratio:g} (mse in metres², msw = mean square weight). Our own Rprop "
        f"(`optax.rprop` 0.2.9 applies each update one step late: optax PR #1725).\n"
        f"- Not reproduced: MATLAB `train`'s default random 70/15/15 split with validation stopping "
        f"(all training points are fitted, as the thesis's near-identical output suggests).\n"
        f"- Every ANN number is the mean ± std (sample std) over independent random initialisations "
        f'("fits"); alignment baselines are deterministic (1 fit). Errors are 2-D Euclidean '
        f"distances to the surveyed beacons (`estbeac`).\n"
    )

    L.append("## The thesis's ½(t − y)² averages (Table 5.10)\n")
    L.append("| map | x | y | published (x, y) |\n|---|---|---|---|")
    hs = ta.thesis_half_sq_errors(true, slam_thesis)["avg"]
    L.append(
        f"| SLAM, thesis Table 5.2 | {hs[0]:.4f} | {hs[1]:.4f} | "
        f"{PUBLISHED_HALF_SQ['SLAM'][0]:.4f}, {PUBLISHED_HALF_SQ['SLAM'][1]:.4f} |"
    )
    hs = ta.thesis_half_sq_errors(true, tab["ann"])["avg"]
    L.append(
        f"| ANN, thesis Table 5.3 | {hs[0]:.4f} | {hs[1]:.4f} | "
        f"{PUBLISHED_HALF_SQ['ANN'][0]:.4f}, {PUBLISHED_HALF_SQ['ANN'][1]:.4f} |"
    )
    hv = np.array([ta.thesis_half_sq_errors(true, o)["avg"] for o in ra0["outputs"]])
    L.append(
        f"| ANN, this reproduction (thesis protocol) | {hv[:, 0].mean():.4f} ± {hv[:, 0].std(ddof=1):.4f} "
        f"| {hv[:, 1].mean():.4f} ± {hv[:, 1].std(ddof=1):.4f} | – |\n"
    )
    L.append(
        "The published SLAM y-average (0.0152) and ANN x-average (0.0770) do not follow from the "
        "published tables; recomputed, the ANN averages equal the SLAM ones.\n"
    )

    L.append("## (a) The published protocol: inputs = true beacons, targets = SLAM, scored on the same beacons\n")
    for src, (ra, _) in res.items():
        L.append(rows_table(ra["rows"], src))
        dev = ra["dev_from_slam"]
        pub_dev = ta.error_metrics(tab["ann"], slam_thesis)["rmse"]
        L.append(
            f"*{src}*: the network output lies {dev.mean() * 100:.1f} ± {dev.std(ddof=1) * 100:.1f} cm "
            f"(RMS) from the SLAM map it was trained to reproduce (thesis Table 5.3 vs 5.2: "
            f"{pub_dev * 100:.1f} cm). Thesis protocol: {stop_summary(ra['info'])}. "
            f"Inverted: {stop_summary(ra['inverted_info'])}.\n"
        )
    L.append("Per beacon (thesis Table 5.2 SLAM; our ANN = mean over fits of the thesis-protocol output):\n")
    L.append(
        "| beacon | true x | true y | SLAM x | SLAM y | published ANN x | published ANN y | "
        "our ANN x | our ANN y |\n|---|---|---|---|---|---|---|---|---|"
    )
    mo = ra0["outputs"].mean(0)
    for i, b in enumerate(tab["beacon_row"]):
        L.append(
            f"| {b} | {true[i, 0]:.4f} | {true[i, 1]:.4f} | {slam_thesis[i, 0]:.4f} | "
            f"{slam_thesis[i, 1]:.4f} | {tab['ann'][i, 0]:.4f} | {tab['ann'][i, 1]:.4f} | "
            f"{mo[i, 0]:.4f} | {mo[i, 1]:.4f} |"
        )
    L.append("")

    L.append(
        "## (b) Leave-one-beacon-out: input = SLAM estimate, target = true position, scored on the held-out beacon\n"
    )
    for src, (_, rb) in res.items():
        L.append(rows_table(rb["rows"], src))
        L.append(f"*{src}* LOO ANN: {stop_summary(rb['info'])}.\n")
    L.append("Held-out error per beacon (m; ANN = mean ± std over fits), thesis Table 5.2 SLAM:\n")
    L.append("| beacon | raw SLAM | LOO ANN | LOO SE(2) | LOO affine |\n|---|---|---|---|---|")
    e_ann = np.linalg.norm(rb0["heldout"] - true[None], axis=-1)
    e_se2 = np.linalg.norm(rb0["se2_heldout"] - true, axis=-1)
    e_aff = np.linalg.norm(rb0["affine_heldout"] - true, axis=-1)
    e_raw = rb0["raw"]["err"]
    for i, b in enumerate(tab["beacon_row"]):
        L.append(
            f"| {b} | {e_raw[i]:.3f} | {e_ann[:, i].mean():.3f} ± {e_ann[:, i].std(ddof=1):.3f} | "
            f"{e_se2[i]:.3f} | {e_aff[i]:.3f} |"
        )
    L.append("")
    if sweep:
        L.append("### Sensitivity of the LOO ANN to the msereg ratio γ (thesis Table 5.2 SLAM)\n")
        L.append(
            "The γ values were not selected by any inner validation: reading the best row as "
            '"the" ANN result would be choosing γ on the held-out beacons (optimistic).\n'
        )
        L.append("| γ | held-out RMSE (m) | mean (m) | max (m) | fits per fold |\n|---|---|---|---|---|")
        allr = sorted(sweep + [(a.reg_ratio, rb0["rows"][1])], key=lambda t: -t[0])
        for r, row in allr:
            n = row["n_seeds"]
            L.append(
                f"| {r:g}{' (default)' if r == a.reg_ratio else ''} | {pm(row['rmse'], n)} | "
                f"{pm(row['mean'], n)} | {pm(row['max'], n)} | {n} |"
            )
        L.append("")

    L.append("## (c) Simulator to car park: train on simulated (SLAM → truth) maps, test on the 15 real beacons\n")
    if rc is None:
        L.append(f"not run: {why}\n")
    else:
        L.append(rows_table(rc["rows"], "thesis Table 5.2"))
        L.append(f"Trained on {rc['n_train']} simulated beacon estimates; {stop_summary(rc['info'])}.\n")

    # ------------------------------------------------------------------ interpretation
    ra_t, rb_t = res[sources[0][0]]
    thesis_row, inv_row = ra_t["rows"][1], ra_t["rows"][2]
    loo_ann, loo_se2, loo_aff = rb_t["rows"][1], rb_t["rows"][2], rb_t["rows"][3]
    L.append("## Interpretation\n")
    L.append(
        f"- **The published protocol returns the SLAM map.** Trained to map the true beacons onto "
        f"their SLAM estimates and evaluated on the same beacons, the network reproduces its targets: "
        f"its RMSE against the truth is {thesis_row['rmse'][0]:.3f} m against {ra_t['raw']['rmse']:.3f} m "
        f"for the uncorrected SLAM map (thesis: 0.462 m for both). It corrects nothing, and it needs the "
        f"true map as input, which a robot does not have.\n"
        f"- **The inverted fit is in-sample.** Fitting SLAM → truth on the 15 beacons and scoring on the "
        f"same 15 gives {inv_row['rmse'][0]:.3f} m: 30 hidden units (152 parameters) interpolate 15 points; "
        f"this says nothing about unseen beacons.\n"
        f"- **Held out, the network is {_verdict(loo_ann, ra_t['raw'], loo_se2)}.** Leaving each beacon out, the ANN "
        f"predicts it with RMSE {loo_ann['rmse'][0]:.2f} ± {loo_ann['rmse'][1]:.2f} m (worst "
        f"{loo_ann['max'][0]:.1f} m), against {ra_t['raw']['rmse']:.3f} m uncorrected; a rigid SE(2) "
        f"alignment fitted on the other 14 beacons gives {loo_se2['rmse'][0]:.3f} m and an affine fit "
        f"{loo_aff['rmse'][0]:.3f} m. Most of the SLAM error is a global offset/rotation (in-sample SE(2) "
        f"residual {rb_t['rows'][4]['rmse'][0]:.3f} m), which three parameters capture and 152 do not "
        f"generalise from 14 points.\n"
        + _sweep_text(sweep, a.reg_ratio, ra_t["raw"], loo_se2, loo_aff)
        + (
            "- **Simulator to car park:** not run (see (c)).\n"
            if rc is None
            else f"- **Simulator to car park:** {rc['rows'][1]['rmse'][0]:.3f} ± {rc['rows'][1]['rmse'][1]:.3f} m "
            f"on the real beacons, against {rc['raw']['rmse']:.3f} m uncorrected.\n"
        )
    )

    L.append("## Figures\n")
    L.append(
        "- `thesis_ann/error_histogram.png`: (left) Fig. 5.9 analogue, the thesis-protocol training "
        "errors t − y (mm), i.e. how closely the network reproduces the SLAM targets; (middle) errors "
        "against the surveyed beacons of the thesis output beside the LOO SE(2) alignment; (right) "
        "held-out LOO ANN errors.\n"
        "- `thesis_ann/training_performance.png`: Fig. 5.10 analogue, msereg and its mse part per epoch "
        "(log scale) for every fit of (a), with the goal.\n"
    )
    L.append(f"Runtime {time.time() - t0:.0f} s.\n")
    report = a.out / "thesis_ann.md"
    write_text(report, "\n".join(L))
    log(f"wrote {report} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
