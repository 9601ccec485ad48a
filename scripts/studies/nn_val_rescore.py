"""Car park: frozen associations in training against the config, on one validation loss.

    python scripts/studies/nn_val_rescore.py [--terms pose=1,nll=0.05] [--out results/studies/carpark_freeze_select/carpark_freeze_select.md]

``train.freeze_association`` trains on the untrained filter's nearest-neighbour decisions as
known ids, and validates on them too, so a frozen run's own validation loss is not comparable
with the config's. This script scores every run the same way: the kept checkpoint is run as
``dslam eval`` runs it (nearest-neighbour association) on the training log, and the validation
loss ``val(--terms)`` is taken over the config's validation part (GPS, 55-70 % of the log),
with the code training validates with (:func:`dslam.learn.train.validate`). For a run trained
without freezing this is its own validation loss; the script checks that it is (to 1e-9) and
stops otherwise.

The rule (written in ``configs/studies/carpark_freeze_select/carpark_freeze_select.yaml`` before any run): adopt
``train.freeze_association`` if its mean score over seeds 0-8 is lower than the config's. The
decision is printed; the test columns (map, held-out last 30 %) are written to ``--out`` only,
below the decision, for the note. Runs: the config's seeds in ``carpark_innov_select`` and
``carpark_seed_replicate``, the candidate's in ``carpark_freeze_select`` (run folders needed:
``dslam sweep`` each first). Writes ``--out`` and ``<out>.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from dslam.experiments.studies import carpark as rep
from dslam.experiments.studies.select import parse_terms

CONFIG = "configs/carpark_learned.yaml"
#: (label, sweep folders, overrides that make the config the runs were made with)
ARMS = (
    (
        "the config (nearest neighbour in training)",
        (
            "results/studies/carpark_innov_select/carpark_innov_select",
            "results/studies/carpark_replicate/carpark_seed_replicate",
        ),
        (),
    ),
    (
        "associations frozen in training (train.freeze_association)",
        ("results/studies/carpark_freeze_select/carpark_freeze_select",),
        ("train.freeze_association=true",),
    ),
)


def rescore_config(run_dir: Path):
    """The run's resolved config with ``train.freeze_association`` off (and no plots)."""
    from dslam.config import load_config

    return load_config(Path(run_dir) / "config.yaml", ["train.freeze_association=false", "output.plots=false"])


def nn_val(run_dir: Path, terms: dict, data_cache: dict) -> float:
    """``sum_k w_k * term_k`` of the validation part for the run's kept checkpoint, filtered with
    nearest-neighbour association (:func:`rescore_config`); ``data_cache`` (a dict) keeps the
    loaded training sequences between calls."""
    from dslam.learn.train import eval_model, load_spec, prepare, train_specs, validate

    run_dir = Path(run_dir)
    for f in ("config.yaml", "checkpoint.eqx"):
        if not (run_dir / f).is_file():
            raise SystemExit(
                f"nn_val_rescore: {run_dir / f} not found (run folders are git-ignored: run the "
                f"sweep of {run_dir.parents[1]} first, e.g. `dslam sweep configs/studies/"
                f"{run_dir.parents[1].name}/{run_dir.parents[1].name}.yaml`)"
            )
    cfg = rescore_config(run_dir)
    specs = tuple(train_specs(cfg))
    if specs not in data_cache:
        data_cache[specs] = [load_spec(cfg, s) for s in specs]
    setup = prepare(cfg, train_seqs=data_cache[specs], log=lambda m: None)
    model, _, _ = eval_model(cfg, run_dir / "checkpoint.eqx")
    _, parts, finite = validate(setup, model)
    missing = [k for k in terms if k not in parts]
    if missing or not finite:
        raise SystemExit(
            f"nn_val_rescore: {run_dir}: "
            + (f"no validation term(s) {missing}" if missing else "non-finite validation")
        )
    return float(sum(w * parts[k] for k, w in terms.items()))


def score_arm(sweeps, overrides, terms: dict, data_cache: dict, frozen: bool) -> list:
    """The arm's runs (carpark_replicate.config_runs: own ``val`` and test columns) with
    ``nn_val``; for an arm trained without freezing, ``nn_val`` must equal ``val``."""
    runs = rep.config_runs(sweeps, Path(CONFIG), terms, overrides=list(overrides))
    folders = {Path(d).name: Path(d) for d in sweeps}
    for r in runs:
        run_dir = folders[r["sweep"]] / "runs" / f"p{r['point']:05d}"
        r["nn_val"] = nn_val(run_dir, terms, data_cache)
        if not frozen and abs(r["nn_val"] - r["val"]) > 1e-9 * max(1.0, abs(r["val"])):
            raise SystemExit(
                f"nn_val_rescore: {run_dir}: rescored {r['nn_val']!r} but the run validated at "
                f"{r['val']!r}: the rescore is not the training's validation loss"
            )
    return runs


def decide(arms: list) -> dict:
    """The rule: adopt the candidate (arm 1) if its mean ``nn_val`` is below the config's (arm 0),
    both over the same seeds (SystemExit if they differ)."""
    seeds = [sorted(r["seed"] for r in a) for a in arms]
    if seeds[0] != seeds[1]:
        raise SystemExit(f"nn_val_rescore: the arms have different seeds: {seeds[0]} and {seeds[1]}")
    means = [float(np.mean([r["nn_val"] for r in a])) for a in arms]
    stds = [float(np.std([r["nn_val"] for r in a])) for a in arms]
    return {"seeds": seeds[0], "means": means, "stds": stds, "adopt": means[1] < means[0]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--terms", default="pose=1,nll=0.05")
    ap.add_argument("--out", default="results/studies/carpark_freeze_select/carpark_freeze_select.md")
    args = ap.parse_args(argv)
    from dslam.io import command_line, write_report

    terms = parse_terms(args.terms)
    cache: dict = {}
    arms = [score_arm(sweeps, over, terms, cache, frozen=bool(over)) for _, sweeps, over in ARMS]
    d = decide(arms)
    verdict = (
        f"mean validation val({args.terms}) over seeds {d['seeds'][0]}-{d['seeds'][-1]}, nearest-neighbour "
        f"association: config {d['means'][0]:.4f} ± {d['stds'][0]:.4f}, frozen {d['means'][1]:.4f} ± "
        f"{d['stds'][1]:.4f} -> {'ADOPT' if d['adopt'] else 'keep the config'}"
    )
    print(verdict)
    cmd = command_line("python scripts/studies/nn_val_rescore.py", argv)
    lines = [
        "# Car park: associations frozen in training, against the config",
        "",
        f"Command: `{cmd}`.",
        "",
        "Rule, fixed before the runs (`configs/studies/carpark_freeze_select/carpark_freeze_select.yaml`): every run scored by "
        "the same validation loss under nearest-neighbour association; adopt the frozen associations if "
        "their mean is lower. The decision reads the validation columns only. The config's test "
        "numbers were published before (`results/studies/carpark_replicate/carpark_replicate.md`); the frozen runs' were first "
        "looked at after the decision.",
        "",
        f"**{verdict}**",
        "",
    ]
    data = {"command": cmd, "terms": terms, "decision": d, "arms": []}
    for (label, sweeps, over), runs in zip(ARMS, arms):
        groups = rep.replicate([dict(r, val=r["nn_val"]) for r in runs], 3)
        kept = [g["kept"] for g in groups]
        lines += [
            f"## {label}",
            "",
            "| seed | own validation | validation, nearest neighbour | map RMSE [m] | "
            "matched | spurious | ATE last 30 % [m] | ATE whole [m] | pose NEES |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        lines += [f"| {r['seed']} | {r['val']:.4f} | {r['nn_val']:.4f} | {rep.fmt_test_columns(r)} |" for r in runs]
        lines += [
            "",
            "The procedure (keep the lowest score of seeds 0-2, 3-5, 6-8): kept seeds "
            + ", ".join(str(k["seed"]) for k in kept)
            + f"; map {rep.mean_std_text(kept, 'landmark_rmse_m')} m, "
            f"last 30 % {rep.mean_std_text(kept, 'ate_last30_rmse_m')} m; every run: map "
            f"{rep.mean_std_text(runs, 'landmark_rmse_m')} m, last 30 % {rep.mean_std_text(runs, 'ate_last30_rmse_m')} m.",
            "",
        ]
        data["arms"].append(
            {"label": label, "sweeps": list(sweeps), "overrides": list(over), "runs": runs, "kept": kept}
        )
    write_report(args.out, lines, data)
    return 0


if __name__ == "__main__":
    sys.exit(main())
