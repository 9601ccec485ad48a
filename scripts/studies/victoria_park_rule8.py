"""Rule 8 of docs/victoria_park.md: B3's recipe retrained on the odometry read at Rule 7's scale
(candidate B3s) against the shipped model (B3 with Rule 7's scale in its checkpoint header).

Both are scored by Rule 2 on the validation part (the last 30 % of the steps, the filter run from
the start), each on the data as ``dslam eval`` would read it for that checkpoint; the lower score
wins (a tie keeps the shipped model). The reference numbers are computed after the choice.

    DSLAM_DATA=... python scripts/studies/victoria_park_rule8.py [--out results/victoria_park_rule8.md]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

LEARNED = "configs/victoria_park_learned.yaml"
#: the model shipped before Rule 8 (B3 with Rule 7's scale in its header), kept here since
SHIPPED = "results/victoria_park_variants/B3_rule7/checkpoint.eqx"
CANDIDATE = "results/victoria_park_variants/B3s/checkpoint.eqx"
#: Rule 7's scale, which B3s was trained on (``--set data.odom_scale=[1.0,1.02]``)
SCALE = "[1.0,1.02]"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shipped", default=SHIPPED)
    ap.add_argument("--candidate", default=CANDIDATE)
    ap.add_argument("--out", default="results/victoria_park_rule8.md")
    args = ap.parse_args(argv)
    from dslam.config import load_config
    from dslam.experiments.run import enable_x64_if_needed, load_data
    from dslam.io import command_line, write_report
    from dslam.learn.train import split_points
    from victoria_park_report import REFERENCE_COLUMNS, reference_cells, rule2_score, run_row

    cmd = command_line("python scripts/studies/victoria_park_rule8.py", argv)
    shipped_cfg = load_config(LEARNED, ["output.plots=false", "data.odom_scale=[1.0,1.0]"])  # + its header's scale
    enable_x64_if_needed(shipped_cfg)
    cand_cfg = load_config(LEARNED, ["output.plots=false", f"data.odom_scale={SCALE}"])
    seq = load_data(shipped_cfg)  # run_row re-reads it with the shipped checkpoint's calibration
    tc = shipped_cfg.train
    _, val_start, _ = split_points(seq.steps.num_steps, tc.train_fraction, tc.val_fraction, tc.test_fraction)
    rows = []
    for label, cfg, ck in (
        ("shipped: B3 + Rule 7's scale (checkpoint header)", shipped_cfg, args.shipped),
        ("B3s: B3's recipe trained on data.odom_scale " + SCALE, cand_cfg, args.candidate),
    ):
        data_seq = load_data(cfg) if cfg is cand_cfg else seq
        s, res, _ = run_row(cfg, data_seq, ck)
        rows.append({"label": label, "checkpoint": ck, "rule2": rule2_score(res, val_start), "summary": s})
        print(f"[rule8] {label}: Rule 2 {rows[-1]['rule2']:.4f}", flush=True)
    win = rows[1] if rows[1]["rule2"] < rows[0]["rule2"] else rows[0]
    lines = [
        "# Victoria Park: Rule 8 (docs/victoria_park.md)",
        "",
        f"Command: `DSLAM_DATA=... {cmd}`. Rule 2's score (C0 = 9.438) on the validation part (steps >= "
        f"{val_start}), the filter run from the start, each model on the data as `dslam eval` reads them for it; "
        "lower wins. The reference columns were computed after the choice.",
        "",
        "| model | Rule 2 (validation) | pose RMSE vs ref [m] | pose max [m] | map RMSE [m] |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['label']}{' **(chosen)**' if r is win else ''} | {r['rule2']:.4f} | {reference_cells(r['summary'])} |"
        )
    data = {
        "command": cmd,
        "val_start": int(val_start),
        "rows": [
            {
                "label": r["label"],
                "checkpoint": r["checkpoint"],
                "rule2": r["rule2"],
                **{k: r["summary"].get(k) for k in REFERENCE_COLUMNS},
            }
            for r in rows
        ],
        "winner": win["label"],
    }
    write_report(args.out, lines, data)
    print(f"[rule8] winner: {win['label']}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
