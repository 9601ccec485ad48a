"""UTIAS: the learned config's recipe with every robot of Dataset1 as the test robot in turn.

    DSLAM_DATA=../shared/datasets python scripts/studies/utias_cv.py [--seeds 2] [--jobs 2] [--timeout 1200]
        [--out results/studies/utias_cv] [--set KEY=VALUE ... --tag NAME]

``configs/utias_learned.yaml`` trains on robots 1-3, early-stops on robot 4 and is tested on
robot 5: one held-out number. This script repeats the recipe unchanged (every setting, the seed)
on five folds: fold *t* tests on robot *t*, early-stops on robot *t-1* (robot 5 for *t* = 1) and
trains on the other three. Fold 5 is the config itself, so its run must give the committed
robot-5 numbers (checked; a mismatch is reported as an error). Nothing is chosen from this: it
is a study of how the recipe's held-out result varies with the test robot, written before any
run of it. Caveat, also in the report: the recipe's candidates were chosen on robot 4 with robots
1-3 training, so in folds 1-4 the test robot helped choose the recipe (as a training or selection
robot). Fold 5 is the least contaminated, not clean: robot 5's failures led to the deferred
initialisation, and its numbers were shown beside every candidate. Fold 5 is the number the
README claims.

Each run is a ``dslam`` subprocess pinned to its own CPU under a timeout and re-run once if it
fails (``scripts/studies/utias_select.py``'s runner). Finished runs whose ``config.yaml`` matches are
reused. Writes ``<out>/utias_cv/fold<t>/seed<s>/`` (run folder and ``eval/``),
``<out>/utias_cv.md`` and ``<out>/utias_cv.json``; the hand-tuned numbers per robot come from
``<out>/utias_baseline.json`` (``python scripts/studies/utias_baseline.py``).

``--set KEY=VALUE`` (repeatable) runs a variant of the recipe instead, under ``--tag NAME``:
``<out>/utias_cv_<NAME>/`` and ``<out>/utias_cv_<NAME>.md`` / ``.json``, each fold beside the
recipe's committed fold (``<out>/utias_cv.json``, same seed). Fold 5 is then not the config, so
it is not checked against the committed evaluation. A variant is a study too: nothing is chosen.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Optional

import numpy as np

from dslam.experiments.studies import jobs as sel

CONFIG = "configs/utias_learned.yaml"
DATASET = "utias/MRCLAM_Dataset1"
ROBOTS = (1, 2, 3, 4, 5)
KEYS = ("ate_rmse_m", "ate_aligned_rmse_m", "landmark_rmse_m", "landmarks_matched", "nees_mean", "nees_inside")
COMMITTED_R5 = "utias_learned/eval_utias_MRCLAM_Dataset1_Robot5/summary.json"
#: What each fold sets itself (a variant's --set may not).
FOLD_KEYS = ("train.train_data", "train.val_data", "train.seed")


def log(msg):
    print(f"[utias_cv] {msg}", flush=True)


def fold(t: int) -> dict:
    """Fold ``t``: ``{"test", "val", "train"}`` robot numbers (val = t-1, cyclic; train = the rest)."""
    if t not in ROBOTS:
        raise ValueError(f"fold {t}: the test robot must be one of {ROBOTS}")
    v = ROBOTS[(ROBOTS.index(t) - 1) % len(ROBOTS)]
    return {"test": t, "val": v, "train": [r for r in ROBOTS if r not in (t, v)]}


def overrides(t: int, seed: int, extra=()) -> list:
    """``--set`` overrides of fold ``t`` on top of CONFIG (``extra``: a variant's, before the last)."""
    f = fold(t)
    spec = lambda r: f"{DATASET}/Robot{r}"  # noqa: E731
    return [
        f"train.train_data=[{', '.join(spec(r) for r in f['train'])}]",
        f"train.val_data=[{spec(f['val'])}]",
        f"train.seed={seed}",
        *extra,
        "output.plots=false",
    ]


def fold_keys_moved(extra) -> list:
    """The :data:`FOLD_KEYS` that ``extra`` changes in any fold (as resolved, so that a mapping
    such as ``train={val_data: [...]}`` is caught as well as a dotted key)."""
    from dslam.config import load_config
    from dslam.learn.train import config_diff

    moved = set()
    for t in ROBOTS:
        for seed in (0, 1):  # an extra seed equal to one of them differs from the other
            moved |= set(FOLD_KEYS) & set(
                config_diff(load_config(CONFIG, overrides(t, seed)), load_config(CONFIG, overrides(t, seed, extra)))
            )
    return sorted(moved)


def commands(t: int, seed: int, run_dir: Path, extra=()) -> list:
    sets = [a for o in overrides(t, seed, extra) for a in ("--set", o)]
    dslam = [sys.executable, "-m", "dslam.cli"]
    return [
        dslam + ["train", CONFIG, *sets, "--out", str(run_dir)],
        dslam
        + [
            "eval",
            "--config",
            CONFIG,
            *sets,
            "--checkpoint",
            str(run_dir / "checkpoint.eqx"),
            "--data",
            f"{DATASET}/Robot{t}",
            "--out",
            str(run_dir / "eval"),
        ],
    ]


def finished(run_dir: Path, t: int, seed: int, extra=()) -> bool:
    """The run's evaluation exists and its config is the fold's (up to the output folder)."""
    if not (run_dir / "eval" / "summary.json").exists():
        return False
    from dslam.config import load_config
    from dslam.learn.train import config_diff

    want = load_config(CONFIG, overrides(t, seed, extra))
    return not config_diff(want, load_config(str(run_dir / "config.yaml")), ignore=("output.root", "name"))


def report(
    results: dict, baseline: dict, committed: dict, seeds, cmd: str, extra=(), recipe: Optional[dict] = None
) -> tuple[list, dict]:
    """(markdown lines, JSON data): per fold and seed the test robot's numbers beside the
    hand-tuned run's, the mean over folds, and the fold-5 check against the committed run
    (``committed`` None: no check). A variant (``extra``, its ``--set`` overrides) is shown beside
    ``recipe``, the recipe's committed folds ((fold, seed) -> numbers, as ``results``)."""
    if extra:
        head = (
            f"A variant of the recipe: `{CONFIG}` with `{' '.join(extra)}` on top, but for the robots (and "
            "`train.seed`); beside each fold, the recipe's own (`utias_cv.md` beside this file, the same seed). "
            "Fold *t* tests on robot *t*, early-stops on robot *t*-1 (5 for *t* = 1) and trains on the other "
            "three; fold 5 is not the config here. A variant is a study: it cannot adopt anything, and one "
            "run after its candidate's robot-5 numbers were seen is no test of it on robot 5. "
        )
    else:
        head = (
            f"`{CONFIG}` unchanged but for the robots (and `train.seed`): fold *t* tests on robot *t*, "
            "early-stops on robot *t*-1 (5 for *t* = 1) and trains on the other three. Fold 5 is the config. "
        )
    lines = [
        "# UTIAS Dataset1: the learned recipe"
        + (" (a variant)" if extra else "")
        + " with each robot as the test robot",
        "",
        f"Command: `{cmd}`.",
        "",
        head + "Caveat: the recipe was chosen with robots 1-3 training and robot 4 selecting, so in folds 1-4 the "
        "test robot took part in choosing it; fold 5 is the least contaminated, not clean (robot 5's "
        "failures led to the deferred initialisation, and its numbers were shown beside every "
        "candidate). Nothing is chosen here. The NEES bounds are the 95 % interval of one step's "
        "value, applied to the mean (a consistent filter's mean is 3).",
        "",
        "| fold (test) | val | train | seed | ATE [m] | aligned [m] | hand-tuned ATE [m] | vs hand-tuned "
        "| landmark RMSE [m] | matched | pose NEES (inside?) |"
        + (" recipe ATE / aligned [m] | recipe NEES |" if extra else ""),
        "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if extra else ""),
    ]
    data = {"command": cmd, "overrides": list(extra), "folds": {}, "check": None}
    recipe = recipe or {}

    def beside(t, s):
        if not extra:
            return ""
        q = recipe.get((t, s))
        return (
            " – | – |"
            if q is None
            else (f" {q['ate_rmse_m']:.3f} / {q['ate_aligned_rmse_m']:.3f} | {q['nees_mean']:.1f} |")
        )

    per_fold = []
    for t in ROBOTS:
        f = fold(t)
        base = baseline["robots"][str(t)]["ate_rmse_m"]
        for s in seeds:
            r = results.get((t, s))
            data["folds"].setdefault(str(t), {})[str(s)] = r
            if r is None:
                lines.append(
                    f"| {t} | {f['val']} | {', '.join(map(str, f['train']))} | {s} | failed | | {base:.3f} "
                    "| | | | |" + beside(t, s)
                )
                continue
            per_fold.append((t, r, base))
            lines.append(
                f"| {t} | {f['val']} | {', '.join(map(str, f['train']))} | {s} | {r['ate_rmse_m']:.3f} "
                f"| {r['ate_aligned_rmse_m']:.3f} | {base:.3f} | {100 * (r['ate_rmse_m'] / base - 1):+.0f} % "
                f"| {r['landmark_rmse_m']:.3f} | {r['landmarks_matched']}/15 | {r['nees_mean']:.1f} "
                f"({'yes' if r['nees_inside'] else 'no'}) |" + beside(t, s)
            )
    if per_fold:
        a = np.array([r["ate_rmse_m"] for _, r, _ in per_fold])
        al = np.array([r["ate_aligned_rmse_m"] for _, r, _ in per_fold])
        b = np.array([base for _, _, base in per_fold])
        lines += [
            "",
            f"Over the {len(per_fold)} runs: ATE {a.mean():.3f} ± {a.std():.3f} m (aligned {al.mean():.3f} ± "
            f"{al.std():.3f} m); hand-tuned on the same robots {b.mean():.3f} ± {b.std():.3f} m; "
            f"{int((a <= 0.5).sum())} of {len(a)} at or under 0.5 m, {int((al <= 0.22).sum())} of {len(a)} "
            f"aligned at or under 0.22 m, {int(sum(r['nees_inside'] for _, r, _ in per_fold))} with the NEES "
            "inside its bounds.",
        ]
        pairs = [(r["ate_rmse_m"], recipe[t, s]["ate_rmse_m"]) for (t, s), r in results.items() if (t, s) in recipe]
        if extra and pairs:
            lower = sum(a < b for a, b in pairs)
            lines += [
                "",
                f"Against the recipe's own folds: lower ATE in {lower} of {len(pairs)}; mean "
                f"{np.mean([a for a, _ in pairs]):.3f} m against {np.mean([b for _, b in pairs]):.3f} m.",
            ]
    r5 = None if committed is None else results.get((5, committed["seed"]))
    if r5 is not None:
        diff = max(abs(r5[k] - committed["summary"][k]) for k in ("ate_rmse_m", "ate_aligned_rmse_m"))
        ok = diff <= 1e-6
        data["check"] = {"max_abs_diff_m": diff, "ok": ok}
        lines += [
            "",
            f"Fold 5, seed {committed['seed']} against the committed robot-5 evaluation: largest difference "
            f"{diff:.1e} m ({'the same run' if ok else 'MISMATCH: the recipe did not reproduce'}).",
        ]
    return lines + [""], data


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="default: the config's train.seed")
    ap.add_argument("--folds", type=int, nargs="+", default=list(ROBOTS), choices=list(ROBOTS))
    ap.add_argument(
        "--set",
        dest="extra",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a variant of the recipe (repeatable; needs --tag)",
    )
    ap.add_argument("--tag", default=None, help="the variant's name: <out>/utias_cv_<tag>/ and utias_cv_<tag>.md")
    args = sel.parse_run_options(ap, argv, out_default="results/studies/utias_cv")
    if bool(args.extra) != bool(args.tag) or (args.tag and not re.fullmatch(r"[A-Za-z0-9_.-]+", args.tag)):
        ap.error("--set and --tag go together (a variant needs a name of letters, digits, '_', '.', '-')")
    extra = tuple(args.extra)
    from dslam.config import ConfigError, load_config

    try:
        load_config(CONFIG, list(extra))  # a bad --set fails here, not in every run
    except ConfigError as e:
        ap.error(f"--set: {e}")
    moved = fold_keys_moved(extra)
    if moved:
        ap.error(
            f"--set {' '.join(extra)} changes {', '.join(moved)}: the folds set {', '.join(FOLD_KEYS)} "
            "themselves; a variant may not"
        )
    from dslam.io import command_line, write_report

    out = Path(args.out)
    for rel, how in (
        ("utias_baseline.json", "python scripts/studies/utias_baseline.py"),
        (COMMITTED_R5, "the committed evaluation (see the README)"),
    )[: 1 if extra else 2]:
        if not (out / rel).is_file():
            raise SystemExit(f"utias_cv: {out / rel} not found ({how} writes it)")
    baseline = json.loads((out / "utias_baseline.json").read_text())
    seed = load_config(CONFIG).train.seed
    committed = None if extra else {"seed": seed, "summary": json.loads((out / COMMITTED_R5).read_text())}
    seeds = args.seeds or [seed]
    name = "utias_cv" + (f"_{args.tag}" if extra else "")
    recipe = None
    if extra:
        js = out / "utias_cv.json"
        if not js.is_file():
            log(
                f"note: {js} not found (python scripts/studies/utias_cv.py writes it): no recipe fold beside the variant's"
            )
        recipe = (
            {
                (int(t), int(s)): r
                for t, by in json.loads(js.read_text())["folds"].items()
                for s, r in by.items()
                if r is not None
            }
            if js.is_file()
            else {}
        )

    def run(job, cpu):
        t, s, d = job
        if finished(d, t, s, extra):
            return True
        for f in ("eval/summary.json", "last.eqx", "checkpoint.eqx"):  # a stale run is not resumed
            (d / f).unlink(missing_ok=True)
        return sel.run_pinned(commands(t, s, d, extra), d, cpu, args.timeout, f"fold {t} seed {s}", say=log)

    jobs = [(t, s, out / name / f"fold{t}" / f"seed{s}") for t in args.folds for s in seeds]
    done = sel.run_pool(jobs, args.jobs, run, lambda job: f"fold {job[0]} seed {job[1]}", say=log)
    ok = {(t, s): r for (t, s, _), r in zip(jobs, done)}
    results = {}
    for t in ROBOTS:
        for s in seeds:
            d = out / name / f"fold{t}" / f"seed{s}"
            if ok.get((t, s), False) or finished(d, t, s, extra):
                summ = json.loads((d / "eval" / "summary.json").read_text())
                results[(t, s)] = {k: summ.get(k) for k in KEYS}
    cmd = command_line("DSLAM_DATA=... python scripts/studies/utias_cv.py", argv)
    lines, data = report(results, baseline, committed, seeds, cmd, extra, recipe)
    write_report(out / f"{name}.md", lines, data)
    print("\n".join(lines))
    bad_check = data["check"] is not None and not data["check"]["ok"]
    return 1 if (not all(ok.values()) or bad_check) else 0


if __name__ == "__main__":
    sys.exit(main())
