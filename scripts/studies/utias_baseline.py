"""UTIAS baseline table: the hand-tuned configs/utias.yaml on robots 1-5 of a dataset.

    DSLAM_DATA=../shared/datasets python scripts/studies/utias_baseline.py [--dataset MRCLAM_Dataset1]

Writes results/studies/utias_baseline/utias_baseline.md (ATE raw and aligned, landmark RMSE per robot) and, beside it,
``utias_baseline.json`` (every robot's whole summary, as ``dslam run`` writes it).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="configs/utias.yaml")
    ap.add_argument("--dataset", default="MRCLAM_Dataset1")
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--out", default="results/studies/utias_baseline/utias_baseline.md")
    args = ap.parse_args(argv)
    from dslam.config import config_hash, load_config
    from dslam.experiments.run import execute, load_data, summarize
    from dslam.io import write_report

    cfg = load_config(args.config, args.overrides)
    rows = []
    for r in args.robots:
        spec = f"utias/{args.dataset}/Robot{r}"
        seq = load_data(cfg, spec)
        res, rt, ct = execute(cfg, seq)
        s = summarize(seq, res, rt, ct)
        rows.append((r, s))
        print(
            f"[utias] Robot{r}: ATE {s['ate_rmse_m']:.3f} m (aligned {s['ate_aligned_rmse_m']:.3f}), "
            f"landmark RMSE {s['landmark_rmse_m']:.3f} m, {s['steps']} steps in {rt:.2f} s",
            flush=True,
        )
    keys = ["ate_rmse_m", "ate_aligned_rmse_m", "landmark_rmse_m", "landmark_aligned_rmse_m", "nees_mean"]
    lines = [
        f"# UTIAS {args.dataset}: hand-tuned EKF-SLAM baseline",
        "",
        f"Config `{args.config}` (hash {config_hash(cfg)}), known association by barcode, float64. "
        f"Command: `DSLAM_DATA=... python scripts/studies/utias_baseline.py --dataset {args.dataset}`.",
        "",
        "| robot | steps | ATE [m] | ATE aligned [m] | landmark RMSE [m] | landmark RMSE aligned [m] | "
        "landmarks matched | pose NEES | updates | rejected | forward [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    f = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
    for r, s in rows:
        lines.append(
            f"| {r} | {s['steps']} | {f(s['ate_rmse_m'])} | {f(s['ate_aligned_rmse_m'])} | "
            f"{f(s['landmark_rmse_m'])} | {f(s['landmark_aligned_rmse_m'])} | "
            f"{s['landmarks_matched']}/{s['landmarks_true']} | {f(s['nees_mean'])} | {s['obs_update']} | "
            f"{s['obs_rejected']} | {s['runtime_s']:.2f} |"
        )
    means = {k: float(np.mean([s[k] for _, s in rows if s[k] is not None])) for k in keys}
    lines.append(
        f"| mean | | {means['ate_rmse_m']:.3f} | {means['ate_aligned_rmse_m']:.3f} | "
        f"{means['landmark_rmse_m']:.3f} | {means['landmark_aligned_rmse_m']:.3f} | | "
        f"{means['nees_mean']:.3f} | | | |"
    )
    lines += [
        "",
        "Anchors (datasets README, Dataset1 robots 1-5, means): hand-tuned NumPy EKF-SLAM ATE 0.79 m "
        "(≈0.25 m aligned), landmark RMSE 1.05 m; GTSAM batch smoother ATE 0.45 m (≈0.11 m aligned), "
        "landmark RMSE 0.54 m.",
        "",
        "The unaligned ATE of one run carries one random global heading error (only the start pose "
        "fixes the frame); compare methods on the aligned ATE and over many runs.",
    ]
    write_report(
        args.out,
        lines,
        {
            "config": args.config,
            "config_hash": config_hash(cfg),
            "dataset": args.dataset,
            "robots": {str(r): s for r, s in rows},
        },
    )
    print(f"[utias] wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
