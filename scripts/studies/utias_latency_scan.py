"""UTIAS: the filter against the measurement time stamps, on the training robots only.

    DSLAM_DATA=../shared/datasets python scripts/studies/utias_latency_scan.py
        [--offsets -0.32 -0.28 ... 0.08] [--robots 1 2 3]
        [--out results/studies/utias_latency_scan/utias_latency_scan.md]

A camera reading may be stamped after the image was taken (exposure, barcode decoding,
transfer). ``data.camera_time_offset_s`` moves every measurement by a whole number of steps of
the 0.02 s odometry grid. This is a hypothesis: the dataset documents no latency.

For each offset, Dataset1 robots 1-3 (the training robots; robots 4 and 5 are not read) are run
by (a) the untrained hand-tuned ``configs/utias.yaml``, reading the data as the learned config
does (``data.drop_repeats_s`` 2 s), and (b) the committed learned model (trained on these robots
at offset 0: its learned control lag absorbs part of any latency, so its column leans to 0).

Rule, written before this script first ran: the offset with the lowest mean over robots 1-3 of
(a)'s NIS mean (no ground truth) is the one the UTIAS selection tries, as candidate
``nll0.05+fej+defer+hetero+init+cam`` of ``scripts/studies/utias_select.py``: the config's candidate
with that offset. An offset of 0 chooses nothing to try. The ATE columns (Vicon) are shown, not
used. That candidate's rule, fixed with this one: it replaces the selection that the rules of
``utias_select.py`` make if, over seeds 0-2, its mean robot-4 ATE is lower than the selection's
and its mean robot-4 pose NEES is inside the 95 % bounds; its seed is the one with the lowest
robot-4 ATE; its checkpoint is committed whatever robot 5 gives.
One look before the rule: the committed model's NIS on robots 1-3 was lower at -0.1 s than at 0
(0.712 against 0.790), from a one-off script of an earlier session.

The NIS is the 2-dof value (a consistent filter averages 2). With the noise fixed, a lower mean
means smaller innovations, i.e. readings that fit the predicted pose better; it does not mean a
more consistent filter (1.83 at 0 is nearer 2).

History. The first scan's grid (-300 to +100 ms in 50 ms steps) had half steps of the grid
(-250, -150, -50, +50 ms), and the loader then added the offset before rounding: the stamps
below 1000 s sit on the grid, so those offsets put each reading on one or the other neighbouring
step (-250 ms: robot 1, 3194 readings 13 steps back and 2529 12 steps). Its rule chose -250 ms
(NIS 1.334, against 1.343 at -300 ms); the candidate lost on robot 4 (0.199 against 0.165 m;
robot 5, shown and not used, 0.514 m). Found by a second reader; the loader now refuses a fraction
of a step, and this grid (-320 to +80 ms in 40 ms steps, every point whole steps) is the re-run,
the rule unchanged: a second look, so weaker evidence.
"""

from __future__ import annotations

import argparse
import sys
import tempfile

import numpy as np

ROBOTS = (1, 2, 3)
DEFAULT_OFFSETS = (-0.32, -0.28, -0.24, -0.2, -0.16, -0.12, -0.08, -0.04, 0.0, 0.04, 0.08)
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
            hand, learned = load_config(HAND_TUNED, sets + ["data.drop_repeats_s=2.0"]), load_config(LEARNED[0], sets)
            for r in robots:
                seq = load_data(hand, spec(r))
                s = summarize(seq, *execute(hand, seq))
                rows.append({"offset_s": float(off), "model": "hand-tuned", "robot": r, **{k: s[k] for k in KEYS}})
                s = evaluate(learned, LEARNED[1], spec(r), out_dir=f"{tmp}/{off}_{r}", log=lambda m: None)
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
    lines = [
        "# UTIAS: the filter against the measurement time stamps (robots 1-3)",
        "",
        f"Command: `{cmd}`. Dataset1 robots 1-3 (the training robots) with each `data.camera_time_offset_s`: "
        f"the untrained `{HAND_TUNED}` (with `data.drop_repeats_s` 2 s) and the committed learned model "
        "(trained at offset 0). Means over the three robots. The rule (in the script): the lowest hand-tuned "
        "NIS chooses the offset that the UTIAS selection tries; the ATE columns are not used. The NIS is "
        "2-dof (a consistent filter averages 2): with the noise fixed, lower means readings that fit the "
        "predicted pose better, not a more consistent filter. Every offset is a whole number of 0.02 s steps; "
        "an earlier grid with half steps is in the script's history.",
        "",
        f"Chosen: **{1000 * best:+g} ms** (hand-tuned NIS {mean_over_robots(rows, best, 'hand-tuned', 'nis_mean'):.3f}"
        f" against {mean_over_robots(rows, 0.0, 'hand-tuned', 'nis_mean'):.3f} at 0)."
        if any(r["offset_s"] == 0.0 for r in rows) and best != 0.0
        else "Chosen: **0 ms**: the stamps as logged; nothing to try."
        if best == 0.0
        else f"Chosen: **{1000 * best:+g} ms**.",
        "",
        "| offset [ms] | hand-tuned NIS | hand-tuned updates | hand-tuned ATE [m] | learned NIS | learned updates "
        "| learned ATE [m] | learned ATE aligned [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for off in sorted({r["offset_s"] for r in rows}):

        def m(model, key):
            return mean_over_robots(rows, off, model, key)

        lines.append(
            f"| {1000 * off:+g} | {m('hand-tuned', 'nis_mean'):.3f} | {m('hand-tuned', 'obs_update'):.0f} "
            f"| {m('hand-tuned', 'ate_rmse_m'):.3f} | {m('learned', 'nis_mean'):.3f} "
            f"| {m('learned', 'obs_update'):.0f} | {m('learned', 'ate_rmse_m'):.3f} "
            f"| {m('learned', 'ate_aligned_rmse_m'):.3f} |"
        )
    return lines + [""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--offsets", type=float, nargs="+", default=list(DEFAULT_OFFSETS))
    ap.add_argument(
        "--robots",
        type=int,
        nargs="+",
        default=list(ROBOTS),
        choices=ROBOTS,
        help="Dataset1 training robots to run (the rule: all three)",
    )
    ap.add_argument("--out", default="results/studies/utias_latency_scan/utias_latency_scan.md")
    args = ap.parse_args(argv)
    from dslam.io import command_line, write_report

    cmd = command_line("DSLAM_DATA=... python scripts/studies/utias_latency_scan.py", argv)
    rows = scan(args.offsets, args.robots)
    lines = report(rows, cmd)
    write_report(args.out, lines, {"command": cmd, "chosen_offset_s": choose(rows), "rows": rows})
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
