"""UTIAS: the filter against the measurement time stamps, on the training robots only.

    DSLAM_DATA=../shared/datasets python scripts/utias_latency_scan.py
        [--offsets -0.3 -0.25 -0.2 -0.15 -0.1 -0.05 0 0.05 0.1] [--robots 1 2 3]
        [--out results/utias_latency_scan.md]

A camera reading may be stamped after the image was taken (exposure, barcode decoding,
transfer). ``data.camera_time_offset_s`` adds an offset to every measurement's stamp before it
is put on the 0.02 s odometry grid. This is a hypothesis: the dataset documents no latency.

For each offset, Dataset1 robots 1-3 (the training robots; robots 4 and 5 are not read) are run
by (a) the untrained hand-tuned ``configs/utias.yaml``, reading the data as the learned config
does (``data.drop_repeats_s`` 2 s), and (b) the committed learned model (trained on these robots
at offset 0: its learned control lag absorbs part of any latency, so its column leans to 0).

Rule, written before this script first ran: the offset with the lowest mean over robots 1-3 of
(a)'s NIS mean (no ground truth) is the one the UTIAS selection tries, as candidate
``nll0.05+fej+defer+hetero+init+cam`` of ``scripts/utias_select.py``: the config's candidate
with that offset. An offset of 0 chooses nothing to try. The ATE columns (Vicon) are shown, not
used. That candidate's rule, fixed with this one: it replaces the selection that the rules of
``utias_select.py`` make if, over seeds 0-2, its mean robot-4 ATE is lower than the selection's
and its mean robot-4 pose NEES is inside the 95 % bounds; its seed is the one with the lowest
robot-4 ATE; its checkpoint is committed whatever robot 5 gives.
One look before the rule: the committed model's NIS on robots 1-3 was lower at -0.1 s than at 0
(0.712 against 0.790), from a one-off script of an earlier session.
"""

from __future__ import annotations

import argparse
import sys
import tempfile

import numpy as np

ROBOTS = (1, 2, 3)
DEFAULT_OFFSETS = (-0.3, -0.25, -0.2, -0.15, -0.1, -0.05, 0.0, 0.05, 0.1)
HAND_TUNED = "configs/utias.yaml"
LEARNED = ("configs/utias_learned.yaml", "results/utias_learned/checkpoint.eqx")
KEYS = ("nis_mean", "obs_update", "ate_rmse_m", "ate_aligned_rmse_m")


def spec(robot: int) -> str:
    return f"utias/MRCLAM_Dataset1/Robot{robot}"


def scan(offsets, robots=ROBOTS, log=print) -> list[dict]:
    """One row per (offset, model, robot): ``{"offset_s", "model", "robot", *KEYS}``."""
    from dslam.config import load_config
    from dslam.experiments.run import execute, load_data, summarize
    from dslam.learn.train import evaluate
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for off in offsets:
            sets = [f"data.camera_time_offset_s={off}", "output.plots=false"]
            for r in robots:
                cfg = load_config(HAND_TUNED, sets + ["data.drop_repeats_s=2.0"])
                seq = load_data(cfg, spec(r))
                s = summarize(seq, *execute(cfg, seq))
                rows.append({"offset_s": float(off), "model": "hand-tuned", "robot": r, **{k: s[k] for k in KEYS}})
                s = evaluate(load_config(LEARNED[0], sets), LEARNED[1], spec(r), out_dir=f"{tmp}/{off}_{r}",
                             log=lambda m: None)
                rows.append({"offset_s": float(off), "model": "learned", "robot": r, **{k: s[k] for k in KEYS}})
            a = mean_over_robots(rows, off, "hand-tuned", "nis_mean")
            b = mean_over_robots(rows, off, "learned", "nis_mean")
            log(f"[utias_latency_scan] {1000 * off:+6.0f} ms: NIS hand-tuned {a:.3f}, learned {b:.3f}")
    return rows


def mean_over_robots(rows, off, model, key) -> float:
    return float(np.mean([r[key] for r in rows if r["offset_s"] == off and r["model"] == model]))


def choose(rows) -> float:
    """The rule: the offset with the lowest robot-mean NIS of the hand-tuned filter."""
    offs = sorted({r["offset_s"] for r in rows})
    return min(offs, key=lambda o: mean_over_robots(rows, o, "hand-tuned", "nis_mean"))


def report(rows, cmd: str) -> list[str]:
    best = choose(rows)
    lines = ["# UTIAS: the filter against the measurement time stamps (robots 1-3)", "",
             f"Command: `{cmd}`. Dataset1 robots 1-3 (the training robots) with each `data.camera_time_offset_s`: "
             f"the untrained `{HAND_TUNED}` (with `data.drop_repeats_s` 2 s) and the committed learned model "
             "(trained at offset 0). Means over the three robots. The rule (in the script): the lowest hand-tuned "
             "NIS chooses the offset that the UTIAS selection tries; the ATE columns are not used.", "",
             f"Chosen: **{1000 * best:+g} ms** (hand-tuned NIS {mean_over_robots(rows, best, 'hand-tuned', 'nis_mean'):.3f}"
             f" against {mean_over_robots(rows, 0.0, 'hand-tuned', 'nis_mean'):.3f} at 0)."
             if any(r["offset_s"] == 0.0 for r in rows) else f"Chosen: **{1000 * best:+g} ms**.", "",
             "| offset [ms] | hand-tuned NIS | hand-tuned updates | hand-tuned ATE [m] | learned NIS | learned updates "
             "| learned ATE [m] | learned ATE aligned [m] |", "|---|---|---|---|---|---|---|---|"]
    for off in sorted({r["offset_s"] for r in rows}):
        def m(model, key):
            return mean_over_robots(rows, off, model, key)
        lines.append(f"| {1000 * off:+g} | {m('hand-tuned', 'nis_mean'):.3f} | {m('hand-tuned', 'obs_update'):.0f} "
                     f"| {m('hand-tuned', 'ate_rmse_m'):.3f} | {m('learned', 'nis_mean'):.3f} "
                     f"| {m('learned', 'obs_update'):.0f} | {m('learned', 'ate_rmse_m'):.3f} "
                     f"| {m('learned', 'ate_aligned_rmse_m'):.3f} |")
    return lines + [""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--offsets", type=float, nargs="+", default=list(DEFAULT_OFFSETS))
    ap.add_argument("--robots", type=int, nargs="+", default=list(ROBOTS), choices=ROBOTS,
                    help="Dataset1 training robots to run (the rule: all three)")
    ap.add_argument("--out", default="results/utias_latency_scan.md")
    args = ap.parse_args(argv)
    from dslam.io import command_line, write_report
    cmd = command_line("DSLAM_DATA=... python scripts/utias_latency_scan.py", argv)
    rows = scan(args.offsets, args.robots)
    lines = report(rows, cmd)
    write_report(args.out, lines, {"command": cmd, "chosen_offset_s": choose(rows), "rows": rows})
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
