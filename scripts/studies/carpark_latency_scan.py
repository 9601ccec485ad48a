"""The untrained filter against the car park's laser time stamps: what was looked at before the
latency sweep (configs/studies/carpark_latency_select/carpark_latency_select.yaml) was written.

    DSLAM_DATA=../shared/datasets python scripts/studies/carpark_latency_scan.py
        [--offsets -0.2 -0.1 -0.05 -0.025 0 0.025 0.05 0.1 0.2] [--out results/studies/carpark_latency_select/carpark_latency_scan.md]

Runs ``configs/carpark_thesis.yaml`` on the whole log (``data.max_time_s`` null) with each
``data.laser_time_offset_s`` and reports, per offset: the laser's NIS mean (no ground truth),
the ATE against the GPS over the whole log (the held-out last 30 % included: this is why the
sweep's file says the held-out part was not kept blind) and, in columns of their own, the map
against the surveyed beacons, which nothing chose by (they were first computed after the sweep's
choice). Nothing is trained or chosen here.
"""

from __future__ import annotations

import argparse
import sys

DEFAULT_OFFSETS = (-0.2, -0.1, -0.075, -0.0625, -0.05, -0.0375, -0.025, -0.0125, 0.0, 0.025, 0.05, 0.1, 0.2)
KEYS = (
    "nis_mean",
    "ate_rmse_m",
    "ate_aligned_rmse_m",
    "obs_update",
    "landmark_rmse_m",
    "landmark_aligned_rmse_m",
    "landmarks_matched",
)


def scan(config: str, offsets, log=print) -> list[dict]:
    """One row per offset: ``{"offset_s", *KEYS}`` of the untrained filter's run."""
    from dslam.config import load_config
    from dslam.experiments.run import execute, load_data, summarize

    rows = []
    for off in offsets:
        cfg = load_config(config, ["data.max_time_s=null", f"data.laser_time_offset_s={off}", "output.plots=false"])
        seq = load_data(cfg)
        res, rt, ct = execute(cfg, seq)
        s = summarize(seq, res, rt, ct)
        rows.append({"offset_s": float(off), **{k: s[k] for k in KEYS}})
        log(f"[latency_scan] {1000 * off:+7.1f} ms: NIS {s['nis_mean']:.3f}, GPS ATE {s['ate_rmse_m']:.3f} m")
    return rows


def report(rows: list[dict], cmd: str, config: str) -> list[str]:
    best = min(rows, key=lambda r: r["nis_mean"])
    lines = [
        "# Car park: the untrained filter against the laser's time stamps",
        "",
        f"Command: `{cmd}`. `{config}` on the whole log, untrained, with each `data.laser_time_offset_s`. "
        "The NIS needs no ground truth; the GPS ATE is over the whole log, the held-out last 30 % included. "
        "The map columns (against the surveyed beacons) were computed only after the latency sweep had chosen "
        "(`results/studies/carpark_latency_select/carpark_latency_select.md`); nothing chooses by them.",
        "",
        f"Lowest NIS mean: {1000 * best['offset_s']:+g} ms ({best['nis_mean']:.3f}).",
        "",
        "| offset [ms] | laser NIS mean | GPS ATE [m] | GPS ATE aligned [m] | updates | map RMSE [m] "
        "| map aligned [m] | matched |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {1000 * r['offset_s']:+g} | {r['nis_mean']:.3f} | {r['ate_rmse_m']:.3f} "
            f"| {r['ate_aligned_rmse_m']:.3f} | {r['obs_update']} | {r['landmark_rmse_m']:.3f} "
            f"| {r['landmark_aligned_rmse_m']:.3f} | {r['landmarks_matched']} |"
        )
    return lines + [""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/carpark_thesis.yaml")
    ap.add_argument("--offsets", type=float, nargs="+", default=list(DEFAULT_OFFSETS))
    ap.add_argument("--out", default="results/studies/carpark_latency_select/carpark_latency_scan.md")
    args = ap.parse_args(argv)
    from dslam.io import command_line, write_report

    cmd = command_line("DSLAM_DATA=... python scripts/studies/carpark_latency_scan.py", argv)
    rows = scan(args.config, args.offsets)
    lines = report(rows, cmd, args.config)
    write_report(args.out, lines, {"command": cmd, "config": args.config, "rows": rows})
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
