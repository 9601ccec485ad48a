"""Regenerate the thesis's car-park tables and figures, ours beside them.

    DSLAM_DATA=../shared/datasets python scripts/reproduce_thesis.py [--out results/thesis]
        [--learned-config configs/carpark_learned.yaml --checkpoint results/carpark_learned/checkpoint.eqx]
        [--epochs 50000] [--fits 5]

Writes into ``results/thesis/``:
- ``table_5_1.md`` (original landmarks), ``table_5_2.md`` (thesis SLAM vs our EKF-SLAM
  vs our learned filter), ``table_5_3.md`` (thesis ANN vs our reproduction of its
  protocol on our map), ``table_5_10.md`` (the thesis's ½(t−y)² errors, recomputed);
- ``fig_5_5_slam_map.png`` (SLAM map), ``fig_5_8_true_vs_robot.png`` (true vs robot
  maps with the GPS path), ``fig_5_9_ann_error_hist.png`` (ANN error histogram),
  ``fig_5_10_training_performance.png`` (ANN training curve) — each also with the
  suffix ``_learned`` for the learned filter when its checkpoint exists.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def log(msg):
    print(f"[reproduce_thesis] {msg}", flush=True)


def run_filter_on_carpark(config, checkpoint=None):
    """(seq, result, summary) for the baseline config or a trained checkpoint."""
    from dslam.config import load_config
    from dslam.experiments.run import execute, load_data, summarize

    cfg = load_config(config)
    model = None
    if checkpoint is not None:
        from dslam.learn.train import eval_model

        model, _, _ = eval_model(cfg, checkpoint)
    seq = load_data(cfg, "carpark")
    res, rt, ct = execute(cfg, seq, model=model)
    return cfg, seq, res, summarize(seq, res, rt, ct)


def fig_map(path, seq, res, title, with_gps):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dslam.experiments.plots import ellipse_points
    from dslam.experiments.run import final_map
    from dslam.experiments.thesis_tables import ORIGINAL
    from dslam.io import save_figure

    lms, covs, _ = final_map(res)
    pose = np.asarray(res.out.pose)
    fig, ax = plt.subplots(figsize=(6.5, 7.5))
    if with_gps:
        m = seq.truth.pose_mask
        ax.plot(seq.truth.pose[m, 0], seq.truth.pose[m, 1], "-", color="0.6", lw=1.5, label="GPS path (true)")
        ax.plot(ORIGINAL[:, 0], ORIGINAL[:, 1], "k*", ms=10, label="original landmarks (true map)")
    ax.plot(pose[:, 0], pose[:, 1], "-", color="tab:blue", lw=1, label="robot path (estimated)")
    ax.plot(lms[:, 0], lms[:, 1], "o", mfc="none", color="tab:red", ms=7, label="robot map (estimated)")
    for mu, c in zip(lms, covs):
        e = ellipse_points(mu, c)
        ax.plot(e[:, 0], e[:, 1], "-", color="tab:red", lw=0.6)
    ax.set(aspect="equal", xlabel="x [m] (east)", ylabel="y [m] (north)", title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    save_figure(fig, path)
    plt.close(fig)


def ann_on_map(est, fits, epochs, key):
    """The thesis's ANN protocol (true beacons in, SLAM map as targets) on map ``est``."""
    import jax
    from dslam.experiments.thesis_tables import ORIGINAL
    from dslam.learn import thesis_ann as ta

    return ta.thesis_protocol(ORIGINAL, est, jax.random.PRNGKey(key), n_seeds=fits, epochs=epochs)


def fig_ann(hist_path, perf_path, est, ra, label):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dslam.experiments.thesis_tables import ORIGINAL
    from dslam.io import save_figure

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    train_err = (est[None] - ra["outputs"]).reshape(-1, 2) * 1000.0
    ax[0].hist([train_err[:, 0], train_err[:, 1]], bins=20, label=["x", "y"])
    ax[0].set(
        title=f"{label}: training error t − y (targets = SLAM)", xlabel="error [mm]", ylabel="count (beacons × fits)"
    )
    ax[0].legend()
    true_err = (ORIGINAL[None] - ra["outputs"]).reshape(-1, 2)
    ax[1].hist([true_err[:, 0], true_err[:, 1]], bins=20, label=["x", "y"])
    ax[1].set(title=f"{label}: error against the surveyed beacons", xlabel="error [m]", ylabel="count")
    ax[1].legend()
    fig.tight_layout()
    save_figure(fig, hist_path)
    plt.close(fig)
    info = ra["info"]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for s in range(info["perf"].shape[0]):
        n = int(info["n_epochs"][s]) + 1
        ax.semilogy(np.arange(n), info["perf"][s, :n], lw=1, color="C0", label="msereg" if s == 0 else None)
        ax.semilogy(
            np.arange(n), info["mse"][s, :n], lw=0.8, ls="--", color="C1", label="mse part [m²]" if s == 0 else None
        )
    ax.axhline(1e-3, color="k", ls=":", label="goal 0.001")
    ax.set(xlabel="epoch", ylabel="training performance", title=f"{label}: ANN training performance (Fig. 5.10)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, perf_path)
    plt.close(fig)


def table_5_3(maps_and_ann):
    from dslam.experiments.thesis_tables import ORIGINAL, THESIS_ANN, THESIS_SLAM

    lines = [
        "# Table 5.3 reproduced: the network's output under the thesis's protocol",
        "",
        "Protocol as published: `net = train(net, landmarks, result)`, `OUT = net(landmarks)` — inputs the "
        "*true* beacons, targets the SLAM map, scored on the same 15 beacons. The output reproduces the "
        "SLAM map it was given (a robot cannot use it: it needs the true map as input).",
        "",
        "| beacon | original x | original y | thesis ANN x | thesis ANN y |"
        + "".join(f" {lab} ANN x | {lab} ANN y |" for lab, _, _ in maps_and_ann),
        "|---|---|---|---|---|" + "---|---|" * len(maps_and_ann),
    ]
    for i in range(15):
        row = f"| {i + 1} | {ORIGINAL[i, 0]:.4f} | {ORIGINAL[i, 1]:.4f} | {THESIS_ANN[i, 0]:.4f} | {THESIS_ANN[i, 1]:.4f} |"
        for _, _est, ra in maps_and_ann:
            o = ra["outputs"].mean(axis=0)
            row += f" {o[i, 0]:.4f} | {o[i, 1]:.4f} |"
        lines.append(row)
    rm = lambda a, b: float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))  # noqa: E731
    lines += [
        "",
        "| map | SLAM RMSE vs truth [m] | ANN-output RMSE vs truth [m] | ANN output vs its SLAM map, RMS [m] |",
        "|---|---|---|---|",
        f"| thesis | {rm(THESIS_SLAM, ORIGINAL):.3f} | {rm(THESIS_ANN, ORIGINAL):.3f} | {rm(THESIS_ANN, THESIS_SLAM):.4f} |",
    ]
    for lab, est, ra in maps_and_ann:
        o = ra["outputs"].mean(axis=0)
        lines.append(f"| {lab} | {rm(est, ORIGINAL):.3f} | {rm(o, ORIGINAL):.3f} | {rm(o, est):.4f} |")
    return "\n".join(lines) + "\n"


def table_5_10(maps_and_ann):
    from dslam.experiments.thesis_tables import ORIGINAL, THESIS_ANN, THESIS_SLAM, half_sq_errors

    cols = [("thesis SLAM", THESIS_SLAM), ("thesis ANN", THESIS_ANN)]
    for lab, est, ra in maps_and_ann:
        cols += [(f"{lab} SLAM", est), (f"{lab} ANN", ra["outputs"].mean(axis=0))]
    errs = [(n, half_sq_errors(ORIGINAL, e)) for n, e in cols]
    lines = [
        "# Table 5.10 recomputed: the thesis's per-coordinate error ½(t − y)²",
        "",
        "t = surveyed beacon, y = estimate. Published averages (Table 5.10): SLAM 0.0941 (x), 0.0152 (y); "
        "ANN 0.0770 (x), 0.0124 (y) — recomputed from Tables 5.2/5.3 they are SLAM 0.0942 / 0.0125 and ANN "
        "0.0943 / 0.0124 (the published ANN x-average is an arithmetic slip).",
        "",
        "| beacon |" + "".join(f" {n} x | {n} y |" for n, _ in errs),
        "|---|" + "---|---|" * len(errs),
    ]
    for i in range(15):
        lines.append(f"| {i + 1} |" + "".join(f" {e[i, 0]:.4f} | {e[i, 1]:.4f} |" for _, e in errs))
    lines.append(
        "| **average** |" + "".join(f" **{e[:, 0].mean():.4f}** | **{e[:, 1].mean():.4f}** |" for _, e in errs)
    )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/carpark_thesis.yaml")
    ap.add_argument("--learned-config", default="configs/carpark_learned.yaml")
    ap.add_argument("--checkpoint", default="results/carpark_learned/checkpoint.eqx")
    ap.add_argument("--out", default="results/thesis")
    ap.add_argument("--fits", type=int, default=5)
    ap.add_argument("--epochs", type=int, default=50_000)
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    from dslam.experiments.run import final_map
    from dslam.experiments.thesis_tables import ORIGINAL, match_to_original, table_5_2_markdown
    from dslam.io import write_text

    out = Path(args.out)
    t0 = time.time()

    runs = [("dslam EKF", None, args.config, "")]
    if Path(args.checkpoint).is_file() and Path(args.learned_config).is_file():
        runs.append(("dslam learned", args.checkpoint, args.learned_config, "_learned"))
    else:
        log(f"no learned checkpoint at {args.checkpoint}: the _learned figures are not produced")
    lines51 = [
        "# Table 5.1: the original landmarks (surveyed beacons, `estbeac`)",
        "",
        "| beacon | x [m] | y [m] |",
        "|---|---|---|",
    ] + [f"| {i + 1} | {x:.4f} | {y:.4f} |" for i, (x, y) in enumerate(ORIGINAL)]
    write_text(out / "table_5_1.md", "\n".join(lines51) + "\n")

    maps_and_ann, t52 = [], []
    for label, ckpt, config, suffix in runs:
        log(f"{label}: running the filter on the car park ...")
        cfg, seq, res, s = run_filter_on_carpark(config, ckpt)
        lms, _, _ = final_map(res)
        est, rep = match_to_original(lms)
        log(
            f"{label}: landmark RMSE {s['landmark_rmse_m']:.3f} m, {rep['matched']}/15 matched, "
            f"{rep['spurious']} spurious, ATE {s['ate_rmse_m']:.3f} m"
        )
        t52.append(
            table_5_2_markdown(
                lms,
                label=label,
                note=f"Config `{config}`"
                + (f", checkpoint `{ckpt}`" if ckpt else "")
                + f"; ATE against GPS {s['ate_rmse_m']:.3f} m.",
            )
        )
        fig_map(out / f"fig_5_5_slam_map{suffix}.png", seq, res, f"Fig. 5.5 — SLAM map ({label})", with_gps=False)
        fig_map(
            out / f"fig_5_8_true_vs_robot{suffix}.png",
            seq,
            res,
            f"Fig. 5.8 — true vs robot maps, GPS path ({label})",
            with_gps=True,
        )
        filled = np.where(np.isfinite(est), est, ORIGINAL)  # unmatched beacons cannot be fitted; marked in 5.2
        log(f"{label}: fitting the thesis ANN protocol ({args.fits} fits x {args.epochs} epochs) ...")
        ra = ann_on_map(filled, args.fits, args.epochs, key=len(maps_and_ann))
        fig_ann(
            out / f"fig_5_9_ann_error_hist{suffix}.png",
            out / f"fig_5_10_training_performance{suffix}.png",
            filled,
            ra,
            label,
        )
        maps_and_ann.append((label, filled, ra))
    write_text(out / "table_5_2.md", "\n\n".join(t52))
    write_text(out / "table_5_3.md", table_5_3(maps_and_ann))
    write_text(out / "table_5_10.md", table_5_10(maps_and_ann))
    log(f"wrote {out}/ in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
