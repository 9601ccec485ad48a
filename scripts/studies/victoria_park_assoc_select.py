"""Rule 3 of docs/victoria_park.md: the association gates for ``victoria_park/noassoc``, chosen
without the reference.

    DSLAM_DATA=../shared/datasets python scripts/studies/victoria_park_assoc_select.py \
        [--out results/victoria_park_assoc.md]

The learned model (``configs/victoria_park_learned.yaml`` + its checkpoint) with
``assoc.mode=jcbb`` on ``victoria_park/noassoc``, one whole run per grid point
(:data:`GRID`: ``assoc.gate`` x ``assoc.new_gate``, then Rule 3's extension of round 3: ``assoc.defer_new``
1.0 and 3.0 at gate 13.82 x the three new gates). Score (truth-free): the mean over every
observation of the log of an update's contaminated-Gaussian cost ``-log(exp(-nll) + exp(-C0))``
and C0 for any other decision, a new landmark included (:func:`score_all`). The lowest score is
the choice; the batch-reference numbers of every point are computed after it and reported, not
used. Writes ``--out`` (+ ``.json``, aggregate numbers only). Exit 1 when the learned config does
not hold the chosen gates.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import victoria_park_report as vpr  # noqa: E402

#: (assoc.gate, assoc.new_gate, assoc.defer_new): Rule 3's 6 points, then round 3's deferral points
GRID = [(g, n, None) for g in (5.99, 13.82) for n in (40.0, 100.0, 400.0)] + [
    (13.82, n, d) for d in (1.0, 3.0) for n in (40.0, 100.0, 400.0)
]
#: points the score may pick that the learned config cannot hold, and why (docs/victoria_park.md,
#: round 3): the learned config is also the training config, and assoc.defer_new acts in training
#: Rule 4 (round 4 of docs/victoria_park.md): wider individual gates, chi2(2) at 1 - 10^-k
GRID4 = [(g, n, None) for g in (13.82, 18.42, 23.03, 27.63, 36.84, 46.05) for n in (100.0, 400.0)]
#: Rule 5: deferral at Rule 4's gates, run with assoc.mode jcbb (where it acts whatever
#: assoc.defer_new_known says); adopting a point would also need assoc.defer_new_known false in the
#: learned config, so that its known-association training does not defer
GRID5 = [(27.63, 100.0, d) for d in (None, 1.0, 3.0)]
#: Rule 6: assoc.gate_inflation_* [m, deg] (None: off), new gate 100; (gate, inflation)
GRID6 = [(27.63, None)] + [(g, i) for g in (13.82, 27.63) for i in ((0.5, 1.0), (1.0, 2.0), (2.0, 4.0))]
NOT_ADOPTED = {
    (13.82, 100.0, 1.0): "training the learned config with it stops on a NaN after epoch 1",
}


#: The reference numbers each round's JSON rows keep (for the report only, never the choice).
REF_KEYS = (
    "reference_pose_rmse_m",
    "reference_map_rmse_m",
    "reference_landmarks_matched",
    "reference_landmarks_spurious",
)


def score_all(out, c0: float = vpr.C0) -> tuple:
    """(score, updates, other decisions) over every observation of a run (StepOutputs ``out``)."""
    from dslam.filter.state import NONE, UPDATE

    dec = np.asarray(out.decision)
    nll = np.asarray(out.innov_nll, np.float64)
    counted = dec != NONE
    upd = dec == UPDATE
    cost = np.where(upd, -np.logaddexp(-np.where(upd, nll, 0.0), -c0), c0)
    return float(cost[counted].mean()), int(upd.sum()), int((counted & ~upd).sum())


#: Rules 3-6 were run on the odometry as in the file (B3); the learned config reads it scaled since
#: Rules 7-8, and a calibrated --checkpoint brings its own scale (:func:`_calibrated`)
ODOMETRY_AS_IN_FILE = "data.odom_scale=[1.0,1.0]"


def _calibrated(cfg, checkpoint):
    """``cfg`` with ``checkpoint``'s calibration (if any) read into the data, as ``dslam eval`` does."""
    from dslam.learn.checkpoint import read_header
    from dslam.learn.evaluation import calibrated_config

    return calibrated_config(cfg, read_header(checkpoint)[0], print)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    # B3, the model Rules 3-6 chose for (the learned checkpoint is B3 plus Rule 7's odometry scale,
    # which a run with --checkpoint results/victoria_park_learned/checkpoint.eqx reads into the data)
    ap.add_argument("--checkpoint", default="results/victoria_park_variants/B3/checkpoint.eqx")
    ap.add_argument("--out", default=None, help="default results/victoria_park_assoc.md (round N: _assocN.md)")
    ap.add_argument(
        "--round", type=int, default=3, choices=(3, 4, 5, 6), help="the rule of docs/victoria_park.md (3-6)"
    )
    args = ap.parse_args(argv)
    if args.round == 6:
        return round6(args, argv)
    grid = {3: GRID, 4: GRID4, 5: GRID5}[args.round]
    if args.out is None:
        args.out = (
            "results/victoria_park_assoc.md" if args.round == 3 else f"results/victoria_park_assoc{args.round}.md"
        )
    from dslam.config import load_config
    from dslam.experiments.run import enable_x64_if_needed, execute, load_data, summarize
    from dslam.io import command_line, write_report
    from dslam.learn.train import eval_model

    cmd = command_line("python scripts/studies/victoria_park_assoc_select.py", argv)
    learned = load_config(vpr.LEARNED)
    enable_x64_if_needed(learned)
    seq = load_data(
        _calibrated(load_config(vpr.LEARNED, ["assoc.mode=jcbb", ODOMETRY_AS_IN_FILE]), args.checkpoint),
        "victoria_park/noassoc",
    )
    rows = []
    for g, n, d in grid:
        cfg = load_config(
            vpr.LEARNED,
            [
                "assoc.mode=jcbb",
                f"assoc.gate={g}",
                f"assoc.new_gate={n}",
                f"assoc.defer_new={'null' if d is None else d}",
                "output.plots=false",
            ],
        )
        model = eval_model(cfg, args.checkpoint)[0]
        res, rt, ct = execute(cfg, seq, model=model)
        sc, nu, no = score_all(res.out)
        rows.append(
            {"gate": g, "new_gate": n, "defer_new": d, "score": sc, "updates": nu, "other": no, "res": res, "rt": rt}
        )
        print(
            f"[assoc] gate {g} new_gate {n} defer_new {d}: score {sc:.4f} ({nu} updates, {no} other decisions)",
            flush=True,
        )
    best = min(rows, key=lambda r: r["score"])  # grid order breaks a tie
    why_not = NOT_ADOPTED.get((best["gate"], best["new_gate"], best["defer_new"]))
    if why_not:
        print(
            f"[assoc] the score picks {best['gate']} / {best['new_gate']} / {best['defer_new']}: not adopted ({why_not})"
        )
    ok = [r for r in rows if (r["gate"], r["new_gate"], r["defer_new"]) not in NOT_ADOPTED]
    win = min(ok, key=lambda r: r["score"])
    same = (
        learned.assoc.gate == win["gate"]
        and learned.assoc.new_gate == win["new_gate"]
        and learned.assoc.defer_new == win["defer_new"]
    )
    print(
        f"[assoc] Rule {args.round}: gate {win['gate']} new_gate {win['new_gate']} defer_new {win['defer_new']} (score {win['score']:.4f}); "
        f"{vpr.LEARNED} {'holds it' if same else 'does NOT hold it'}",
        flush=True,
    )
    # only now the reference, for the report
    for r in rows:
        r["summary"] = summarize(seq, r.pop("res"), r["rt"], None, assoc_mode="jcbb")
    f = vpr.fmt
    lines = [
        f"# Victoria Park without association: the gates (and deferral) chosen by Rule {args.round}",
        "",
        f"Command: `DSLAM_DATA=... {cmd}` (docs/victoria_park.md, Rule {args.round}). The learned model, "
        "`assoc.mode=jcbb`, `victoria_park/noassoc`; score: the mean over every observation of an "
        f"update's contaminated-Gaussian cost and C0 = {vpr.C0} for any other decision (a new landmark "
        "included); lower is better, the choice. Against the batch reference (not ground truth) for the "
        "report only.",
        "",
        "| assoc.gate | assoc.new_gate | assoc.defer_new | score | updates | other decisions | pose RMSE vs ref [m] | "
        "ref landmarks within 5 m (of 151) | other estimated landmarks |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["summary"]
        lines.append(
            f"| {r['gate']} | {r['new_gate']} | {'off' if r['defer_new'] is None else r['defer_new']} | "
            f"{r['score']:.4f}{' **(chosen)**' if r is win else ''}"
            f"{' (lowest score; not adopted: ' + why_not + ')' if r is best and why_not else ''} | "
            f"{r['updates']} | {r['other']} | {f(s['reference_pose_rmse_m'])} | "
            f"{s['reference_landmarks_matched']} | {s['reference_landmarks_spurious']} |"
        )
    data = {
        "command": cmd,
        "chosen": {"gate": win["gate"], "new_gate": win["new_gate"], "defer_new": win["defer_new"]},
        "lowest_score_not_adopted": None
        if not why_not
        else {"gate": best["gate"], "new_gate": best["new_gate"], "defer_new": best["defer_new"], "why": why_not},
        "learned_holds_it": same,
        "rows": [
            {k: r[k] for k in ("gate", "new_gate", "defer_new", "score", "updates", "other")}
            | {k: r["summary"].get(k) for k in REF_KEYS}
            for r in rows
        ],
    }
    write_report(args.out, lines, data)
    print(f"[assoc] wrote {args.out}")
    return 0 if same else 1


def round6(args, argv) -> int:
    """Rule 6: the gating-only inflation of R (assoc.gate_inflation_*), scored like Rules 3-5."""
    from dslam.config import load_config
    from dslam.experiments.run import enable_x64_if_needed, execute, load_data, summarize
    from dslam.io import command_line, write_report
    from dslam.learn.train import eval_model

    cmd = command_line("python scripts/studies/victoria_park_assoc_select.py", argv)
    learned = load_config(vpr.LEARNED)
    enable_x64_if_needed(learned)
    seq = load_data(
        _calibrated(load_config(vpr.LEARNED, ["assoc.mode=jcbb", ODOMETRY_AS_IN_FILE]), args.checkpoint),
        "victoria_park/noassoc",
    )
    rows = []
    for g, infl in GRID6:
        r_m, b_deg = (0.0, 0.0) if infl is None else infl
        ov = [
            "assoc.mode=jcbb",
            f"assoc.gate={g}",
            "assoc.new_gate=100.0",
            f"assoc.gate_inflation_range_m={r_m}",
            f"assoc.gate_inflation_bearing_deg={b_deg}",
            "output.plots=false",
        ]
        cfg = load_config(vpr.LEARNED, ov)
        res, rt, _ = execute(cfg, seq, model=eval_model(cfg, args.checkpoint)[0])
        sc, nu, no = score_all(res.out)
        rows.append({"gate": g, "inflation": infl, "score": sc, "updates": nu, "other": no, "res": res, "rt": rt})
        print(f"[assoc] gate {g} inflation {infl}: score {sc:.4f} ({nu} updates, {no} other decisions)", flush=True)
    win = min(rows, key=lambda r: r["score"])  # grid order breaks a tie
    a = learned.assoc
    held = (a.gate_inflation_range_m, a.gate_inflation_bearing_deg)
    same = a.gate == win["gate"] and a.new_gate == 100.0 and held == (win["inflation"] or (0.0, 0.0))
    print(
        f"[assoc] Rule 6: gate {win['gate']} inflation {win['inflation']} (score {win['score']:.4f}); "
        f"{vpr.LEARNED} {'holds it' if same else 'does NOT hold it'}",
        flush=True,
    )
    for r in rows:  # only now the reference, for the report
        r["summary"] = summarize(seq, r.pop("res"), r["rt"], None, assoc_mode="jcbb")
    f = vpr.fmt
    lines = [
        "# Victoria Park without association: gating-only inflation of R, Rule 6",
        "",
        f"Command: `DSLAM_DATA=... {cmd}` (docs/victoria_park.md, Rule 6). The learned model, "
        "`assoc.mode=jcbb`, `assoc.new_gate` 100, `victoria_park/noassoc`; score as Rules 3-5 (lower is "
        f"better, the choice; C0 = {vpr.C0}). Against the batch reference (not ground truth) for the report only.",
        "",
        "| assoc.gate | gate inflation [m, deg] | score | updates | other decisions | pose RMSE vs ref [m] | "
        "ref landmarks within 5 m (of 151) | other estimated landmarks |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["summary"]
        lines.append(
            f"| {r['gate']} | {'off' if r['inflation'] is None else list(r['inflation'])} | "
            f"{r['score']:.4f}{' **(chosen)**' if r is win else ''} | {r['updates']} | {r['other']} | "
            f"{f(s['reference_pose_rmse_m'])} | {s['reference_landmarks_matched']} | "
            f"{s['reference_landmarks_spurious']} |"
        )
    data = {
        "command": cmd,
        "chosen": {"gate": win["gate"], "inflation": win["inflation"]},
        "learned_holds_it": same,
        "rows": [
            {k: r[k] for k in ("gate", "inflation", "score", "updates", "other")}
            | {k: r["summary"].get(k) for k in REF_KEYS}
            for r in rows
        ],
    }
    write_report(args.out or "results/victoria_park_assoc6.md", lines, data)
    print(f"[assoc] wrote {args.out or 'results/victoria_park_assoc6.md'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
