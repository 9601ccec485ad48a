"""Unsupervised adaptation on the validation robot: does fine-tuning the trained UTIAS
model on a new robot's own data, with the innovation NLL (no ground truth), help?

    DSLAM_DATA=../shared/datasets python scripts/studies/utias_adapt.py [--robot 4]

The datasets README says the odometry gains and delay differ between robots and
datasets, so a model trained on robots 1-3 might be re-calibrated on a new robot
without its ground truth: ``train.init_checkpoint`` starts from the committed
``results/utias_learned/checkpoint.eqx``, every supervised loss weight is 0 and
``loss.innovation_nll`` is 1, the state is carried across windows (windows that
restart at the truth would use the ground truth), and ``train.freeze`` picks what
adapts. The ground truth is used only afterwards, to score each variant on the same
robot. The protocol allows this on robot 4 (the selection robot) only: adaptation
would enter the pipeline only if a variant lowered robot 4's ATE, and only then be run
on robot 5. Writes ``results/studies/utias_adapt/utias_adapt.md`` and the runs under ``--work``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: The robot on which adaptation is decided (the config's selection robot).
SELECTION_ROBOT = 4
#: (label, train.freeze) of each variant
VARIANTS = (
    ("everything adapts", "[]"),
    ("motion + measurement corrections", "[noise, hetero]"),
    ("motion correction only", "[noise, hetero, measurement]"),
)
ADAPT = (
    "loss.pose=0",
    "loss.heading=0",
    "loss.nll=0",
    "loss.innovation_nll=1",
    "train.val_data=[]",
    "train.carry_state=true",
    "train.batch_size=1",
    "train.train_fraction=1.0",
)


def run_dir(work: Path, label: str) -> Path:
    """The folder of variant ``label``'s training run under ``work``."""
    return Path(work) / label.replace(" ", "_").replace("+", "and")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="configs/utias_learned.yaml")
    ap.add_argument("--checkpoint", default="results/utias_learned/checkpoint.eqx")
    ap.add_argument("--dataset", default="MRCLAM_Dataset1")
    ap.add_argument("--robot", type=int, default=4)
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--work", default="results/studies/utias_adapt/utias_adapt")
    ap.add_argument("--out", default="results/studies/utias_adapt/utias_adapt.md")
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override for every run, e.g. data.max_time_s=300 (repeatable)",
    )
    ap.add_argument(
        "--variants",
        nargs="+",
        type=int,
        default=list(range(len(VARIANTS))),
        metavar="I",
        help="which variants to run (indices into: "
        + "; ".join(f"{i} = {label}" for i, (label, _) in enumerate(VARIANTS))
        + "; default all)",
    )
    args = ap.parse_args(argv)
    bad = [i for i in args.variants if not 0 <= i < len(VARIANTS)]
    if bad:
        ap.error(f"--variants: {bad} not in 0..{len(VARIANTS) - 1}")
    from dslam.config import load_config
    from dslam.io import command_line, write_text
    from dslam.learn.train import evaluate, train

    spec = f"utias/{args.dataset}/Robot{args.robot}"
    quiet = lambda *a: None  # noqa: E731
    base = load_config(args.config, args.overrides)
    work = Path(args.work)
    rows = []
    s0 = evaluate(base, args.checkpoint, spec=spec, out_dir=work / "unadapted", log=quiet)
    rows.append(("not adapted (the committed checkpoint)", "–", None, s0))
    print(f"[adapt] not adapted: ATE {s0['ate_rmse_m']:.3f} m", flush=True)
    for label, freeze in (VARIANTS[i] for i in args.variants):
        over = [
            f"train.init_checkpoint={args.checkpoint}",
            f"train.train_data=[{spec}]",
            f"train.epochs={args.epochs}",
            f"train.lr={args.lr}",
            f"train.freeze={freeze}",
            *ADAPT,
            *args.overrides,
        ]
        cfg = load_config(args.config, over)
        run = run_dir(work, label)
        t = train(cfg, out_dir=run, log=quiet)
        s = evaluate(cfg, run / "checkpoint.eqx", spec=spec, out_dir=run / "eval", log=quiet)
        hist = t["history"]
        rows.append((label, freeze, (hist[0]["train_innovation_nll"], hist[-1]["train_innovation_nll"]), s))
        print(
            f"[adapt] {label}: ATE {s['ate_rmse_m']:.3f} m (innovation NLL {hist[0]['train_innovation_nll']:.3f}"
            f" -> {hist[-1]['train_innovation_nll']:.3f})",
            flush=True,
        )
    f = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
    lines = [
        f"# Unsupervised adaptation on {spec} (innovation NLL, no ground truth)",
        "",
        f"Command: `{command_line('DSLAM_DATA=... python scripts/studies/utias_adapt.py', argv)}`. Start: "
        f"`{args.checkpoint}` ({args.config}); {args.epochs} epochs over the whole robot at lr {args.lr}, "
        f"cosine schedule; losses {', '.join(ADAPT[:4])}; the filter state carried across windows. "
        "The ground truth scores the result only.",
        "",
        "| adapted | train.freeze | innovation NLL per update (epoch 1 -> last) | ATE [m] | ATE aligned [m] | "
        "pose NEES | landmark RMSE [m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, freeze, nll, s in rows:
        n = "–" if nll is None else f"{nll[0]:.3f} -> {nll[1]:.3f}"
        lines.append(
            f"| {label} | {freeze} | {n} | {f(s['ate_rmse_m'])} | {f(s['ate_aligned_rmse_m'])} | "
            f"{f(s['nees_mean'])} | {f(s['landmark_rmse_m'])} |"
        )
    if args.robot != SELECTION_ROBOT:
        lines += [
            "",
            f"Robot {args.robot} is not the selection robot ({SELECTION_ROBOT}): nothing is decided here. "
            f"Variants run: {', '.join(repr(VARIANTS[i][0]) for i in args.variants)}; what robot "
            f"{SELECTION_ROBOT}'s decision adopted is in results/studies/utias_adapt/utias_adapt.md. The adaptation used no "
            "ground truth, which scores the rows only.",
        ]
    else:
        lines += decision(rows, s0)
    write_text(args.out, "\n".join(lines) + "\n")
    print(f"[adapt] wrote {args.out}")
    return 0


def decision(rows: list, s0: dict) -> list:
    """The decision lines of the selection robot's report: the rule and what it adopts."""
    best = min(rows[1:], key=lambda r: r[3]["ate_rmse_m"])
    better = best[3]["ate_rmse_m"] < s0["ate_rmse_m"]
    return [
        "",
        f"Decision rule: adopt the variant with the lowest ATE if it is below the "
        f"unadapted {s0['ate_rmse_m']:.3f} m. Result: "
        + (
            f"'{best[0]}' ({best[3]['ate_rmse_m']:.3f} m) is below it, so it enters the pipeline: run "
            f"on the test robot with `--robot 5 --variants {[v[0] for v in VARIANTS].index(best[0])} "
            "--work results/studies/utias_adapt/utias_adapt_r5 --out results/studies/utias_adapt/utias_adapt_r5.md` (and the same --set, "
            "--epochs and --lr as this run)."
            if better
            else f"no variant is (best: '{best[0]}', {best[3]['ate_rmse_m']:.3f} m), so adaptation is not "
            "part of the pipeline and was not run on the test robot."
        ),
    ]


if __name__ == "__main__":
    sys.exit(main())
