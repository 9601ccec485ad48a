"""How the committed UTIAS model fares on a robot whose odometry gains or delay differ.

    DSLAM_DATA=../shared/datasets python scripts/studies/utias_shift.py [--robots 4 5] [--out results/studies/utias_shift/utias_shift.md]

The datasets README: "Gains and delay differ between datasets and robots". The learned
model's gains and lag were fitted on Dataset1 robots 1-3, so on another ``MRCLAM_DatasetK``
they may be off. Without such a dataset here, this script makes one: the held-out robots'
commanded velocities are scaled (``v`` or ``omega`` x 0.95 / 1.05) or shifted in time
(the command taken 0.1 s later or earlier, i.e. a lead of about 0.1 s or 0.3 s instead of
about 0.2 s), and both the learned model (``configs/utias_learned.yaml`` with its
checkpoint) and the hand-tuned ``configs/utias.yaml`` run on each. Nothing is trained or
selected here; the shifts were fixed before any run.

Writes the table to ``--out`` (default ``results/studies/utias_shift/utias_shift.md``) and the raw numbers to
``<out>.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

#: (label, v gain, omega gain, delay [s]) applied to the recorded commands.
SHIFTS = (
    ("as recorded", 1.0, 1.0, 0.0),
    ("v x 0.95", 0.95, 1.0, 0.0),
    ("v x 1.05", 1.05, 1.0, 0.0),
    ("omega x 0.95", 1.0, 0.95, 0.0),
    ("omega x 1.05", 1.0, 1.05, 0.0),
    ("command 0.1 s later", 1.0, 1.0, 0.1),
    ("command 0.1 s earlier", 1.0, 1.0, -0.1),
)


def shift_controls(seq, v_gain: float, w_gain: float, delay_s: float):
    """``seq`` with its unicycle commands ``u = (v, omega)`` scaled and delayed.

    ``delay_s > 0``: the command in force at time t becomes the one recorded at
    ``t - delay_s`` (held at the first command before the start), so the commands lead
    the truth by ``delay_s`` less. Steps, observations and truth are unchanged.
    """
    s = seq.steps
    u = np.asarray(s.u, np.float64)
    if delay_s:
        t = np.asarray(s.t, np.float64)
        # the step whose interval (t[j] - dt[j], t[j]] holds time t - delay (1 ns of slack for
        # the rounding of t - delay on a grid)
        j = np.clip(np.searchsorted(t, t - delay_s - 1e-9, side="left"), 0, len(t) - 1)
        u = u[j]
    u = u * np.array([v_gain, w_gain])
    return dataclasses.replace(
        seq,
        steps=s._replace(u=u.astype(np.asarray(s.u).dtype)),
        name=f"{seq.name} (v x{v_gain:g}, omega x{w_gain:g}, delay {delay_s:+g} s)",
    )


def run_one(cfg, seq, model=None) -> dict:
    from dslam.experiments.run import execute, summarize

    res, rt, ct = execute(cfg, seq, model=model)
    s = summarize(seq, res, rt, ct)
    return {
        k: s[k]
        for k in (
            "ate_rmse_m",
            "ate_aligned_rmse_m",
            "nees_mean",
            "nees_inside",
            "landmark_rmse_m",
            "landmarks_matched",
        )
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 5])
    ap.add_argument("--dataset", default="MRCLAM_Dataset1")
    ap.add_argument("--learned", default="configs/utias_learned.yaml")
    ap.add_argument("--checkpoint", default="results/utias_learned/checkpoint.eqx")
    ap.add_argument("--baseline", default="configs/utias.yaml")
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        help="KEY=VALUE for both configs (e.g. data.max_time_s=120 for a quick look)",
    )
    ap.add_argument(
        "--shifts",
        type=int,
        nargs="+",
        default=None,
        help=f"indices into the shift list (0-{len(SHIFTS) - 1}); default all",
    )
    ap.add_argument("--out", default="results/studies/utias_shift/utias_shift.md")
    args = ap.parse_args(argv)
    from dslam.config import config_hash, load_config
    from dslam.experiments.run import load_data
    from dslam.io import write_report
    from dslam.learn.train import eval_model

    shifts = [SHIFTS[i] for i in args.shifts] if args.shifts is not None else list(SHIFTS)
    cfg_l = load_config(args.learned, args.overrides)
    cfg_b = load_config(args.baseline, args.overrides)
    model, _, _ = eval_model(cfg_l, args.checkpoint)
    rows = []
    for r in args.robots:
        spec = f"utias/{args.dataset}/Robot{r}"
        seq_l, seq_b = load_data(cfg_l, spec), load_data(cfg_b, spec)  # each config's own loading
        for label, gv, gw, d in shifts:
            learned = run_one(cfg_l, shift_controls(seq_l, gv, gw, d), model=model)
            base = run_one(cfg_b, shift_controls(seq_b, gv, gw, d))
            rows.append(
                {
                    "robot": r,
                    "shift": label,
                    "v_gain": gv,
                    "omega_gain": gw,
                    "delay_s": d,
                    "learned": learned,
                    "hand_tuned": base,
                }
            )
            print(
                f"[shift] Robot{r} {label:>22}: learned ATE {learned['ate_rmse_m']:.3f} m "
                f"(aligned {learned['ate_aligned_rmse_m']:.3f}, NEES {learned['nees_mean']:.1f}); "
                f"hand-tuned {base['ate_rmse_m']:.3f} m (aligned {base['ate_aligned_rmse_m']:.3f})",
                flush=True,
            )
    f = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
    lines = [
        "# UTIAS: the learned model on robots whose odometry gains or delay differ",
        "",
        "Command: `DSLAM_DATA=... python scripts/studies/utias_shift.py --robots "
        + " ".join(map(str, args.robots))
        + "".join(f" --set {s}" for s in args.overrides)
        + "`.",
        f"Learned: `{args.learned}` (hash {config_hash(cfg_l)}) with `{args.checkpoint}`; hand-tuned: "
        f"`{args.baseline}` (hash {config_hash(cfg_b)}). {args.dataset}'s recorded commands are scaled or "
        "shifted in time before both filters see them (`shift_controls`); the truth, the measurements "
        "and the models are unchanged. Nothing here is trained or selected.",
        "",
        "| robot | commands | learned ATE [m] | aligned | NEES | hand-tuned ATE [m] | aligned | learned / hand-tuned |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lr, b = row["learned"], row["hand_tuned"]
        lines.append(
            f"| {row['robot']} | {row['shift']} | {f(lr['ate_rmse_m'])} | {f(lr['ate_aligned_rmse_m'])} | "
            f"{lr['nees_mean']:.1f} | {f(b['ate_rmse_m'])} | {f(b['ate_aligned_rmse_m'])} | "
            f"{lr['ate_aligned_rmse_m'] / b['ate_aligned_rmse_m']:.2f} (aligned) |"
        )
    write_report(args.out, lines, rows)
    print(f"[shift] wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
