"""The car-park map protocol (``configs/carpark_map.yaml``): its pre-registered verdict and its seeds.

    python scripts/carpark_map.py [--sweep results/carpark_map_seeds] [--out results/carpark_map.md]
        [--recipe results/carpark_map_recipe]

``configs/carpark_map.yaml`` trains the car-park model on the GPS of the whole log (issue 4,
section 7's map protocol; the surveyed beacons never enter training or selection). Its rule
was written in the config before any run: the reported number is the config's seed (2); the
0.12 m target counts as met only if that seed's map has RMSE <= 0.12 m, all 15 beacons matched
and at most 4 spurious landmarks; the mean over every seed is reported beside it. This script
applies that rule to the points of ``dslam sweep configs/sweeps/carpark_map_seeds.yaml``
(``points.csv``, committed) and writes ``--out``, ``<out>.json`` and ``<out>.png`` (the map
RMSE of every seed, plain and after an SE(2) alignment to the beacons, against the target).
The trajectory is in-sample under this protocol, so its ATE is listed and not claimed.

``--recipe``: the sweep that chose the config's training recipe by its training loss
(``configs/sweeps/carpark_map_recipe.yaml``; skipped if it has no ``points.csv``). Its maps,
read after that choice, are reported per arm with the same rule (the config's seed decides).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

TARGET_M, MAX_SPURIOUS, N_BEACONS = 0.12, 4, 15
COLUMNS = ("train_best_loss", "train_best_epoch", "landmark_rmse_m", "landmark_aligned_rmse_m",
           "landmarks_matched", "landmarks_spurious", "ate_rmse_m", "nees_mean")


def _same(a: str, b) -> bool:
    try:
        return float(a) == float(b)
    except (TypeError, ValueError):
        return str(a) == str(b)


def load_seeds(sweep: Path, where: dict | None = None) -> list[dict]:
    """Every ok point of the sweep as ``{"seed": int, <COLUMNS>: float}``, ordered by seed;
    ``where`` (column -> value): only the points with those values (one arm of a larger sweep).
    Raises SystemExit naming the file (and the row and column) when it is missing, a column is
    absent or empty, or a seed appears twice."""
    path = Path(sweep) / "points.csv"
    if not path.is_file():
        raise SystemExit(f"{path}: not found; run `dslam sweep configs/sweeps/carpark_map_seeds.yaml` first")
    rows = list(csv.DictReader(path.read_text().splitlines()))
    missing = [c for c in ("train.seed", "status", *COLUMNS) if rows and c not in rows[0]]
    if not rows or missing:
        raise SystemExit(f"{path}: no points" if not rows else f"{path}: columns missing: {', '.join(missing)}")
    out = {}
    for i, r in enumerate(rows, start=2):            # line 1 is the header
        if r["status"] != "ok" or not all(_same(r.get(k), v) for k, v in (where or {}).items()):
            continue
        try:
            rec = {"seed": int(float(r["train.seed"])), **{c: float(r[c]) for c in COLUMNS}}
        except ValueError as e:
            raise SystemExit(f"{path}: line {i}: an empty or non-numeric value ({e}); re-run the sweep") from None
        if rec["seed"] in out:
            raise SystemExit(f"{path}: line {i}: seed {rec['seed']} appears twice")
        out[rec["seed"]] = rec
    return [out[s] for s in sorted(out)]


def verdict(runs: list[dict], seed: int) -> dict:
    """The pre-registered rule applied to ``runs``: the config seed's row, whether it meets the
    target, and the mean / std / count of the map RMSE over all seeds (and how many meet it)."""
    by_seed = {r["seed"]: r for r in runs}
    if seed not in by_seed:
        raise SystemExit(f"the config's train.seed {seed} is not among the sweep's ok points {sorted(by_seed)} "
                         f"(points.csv); run that seed, or give the --config whose seed was swept")

    def meets(r):
        return (r["landmark_rmse_m"] <= TARGET_M and int(r["landmarks_matched"]) == N_BEACONS
                and int(r["landmarks_spurious"]) <= MAX_SPURIOUS)

    maps = np.array([r["landmark_rmse_m"] for r in runs])
    return {"seed": seed, "config_run": by_seed[seed], "met": meets(by_seed[seed]),
            "mean_map_m": float(maps.mean()), "std_map_m": float(maps.std()),     # population std, as elsewhere
            "mean_under_target": bool(maps.mean() <= TARGET_M), "seeds_meeting": sum(map(meets, runs)),
            "n_seeds": len(runs)}


def swept(recipe: Path) -> dict:
    """The recipe sweep's ``params`` (its ``sweep.yaml``): key -> the values it swept."""
    import yaml
    return yaml.safe_load((Path(recipe) / "sweep.yaml").read_text())["params"]


def recipe_arms(recipe: Path, seed: int, chosen: dict) -> list[dict]:
    """One entry per arm of the recipe sweep (its swept keys but the seed, from ``sweep.yaml``):
    ``{"arm": {key: value}, "chosen": arm == chosen's values, "loss": mean training loss,
    "verdict": verdict(...)}``."""
    import itertools
    params = swept(recipe)
    keys = [k for k in params if k != "train.seed"]
    out = []
    for values in itertools.product(*(params[k] for k in keys)):
        arm = dict(zip(keys, values))
        runs = load_seeds(recipe, arm)
        out.append({"arm": arm, "chosen": all(_same(str(v), chosen[k]) for k, v in arm.items()),
                    "loss": float(np.mean([r["train_best_loss"] for r in runs])), "verdict": verdict(runs, seed)})
    return out


def config_differences(recipe: Path, cfg) -> dict:
    """``{key: (the recipe sweep's value, the config's now)}`` for every key but the sweep's own,
    ``name`` and ``output.*`` where the sweep's base config (``base_config.yaml``, resolved when it
    ran) differs from ``cfg``: what its maps were made with that the config no longer is. None
    if the sweep folder has no ``base_config.yaml``."""
    from dslam.config import load_config
    from dslam.config.loader import flat_keys
    if not (Path(recipe) / "base_config.yaml").is_file():
        return None
    keys = set(swept(recipe))
    then, now = flat_keys(load_config(Path(recipe) / "base_config.yaml")), flat_keys(cfg)
    return {k: (then.get(k), v) for k, v in now.items()
            if k not in keys and k != "name" and not k.startswith("output.") and then.get(k) != v}


def recipe_report(arms: list[dict], differences: dict | None = None) -> list[str]:
    """Markdown lines: every arm of the recipe sweep with its maps, read after the choice, and
    what its base config had that the config no longer has (``differences``)."""
    keys = list(arms[0]["arm"])
    since = ("" if not differences else " Its runs were made with an earlier config: "
             + "; ".join(f"`{k}` {a} (now {b})" for k, (a, b) in sorted(differences.items()))
             + ", so its maps are that config's, not the current one's.")
    lines = ["", "## The recipe sweep's maps, read after its choice", "",
             "`configs/sweeps/carpark_map_recipe.yaml` chose the config's recipe by the mean training loss "
             "(results/carpark_map_recipe.md); the maps below took no part. The same rule: the config's seed "
             f"decides.{since}", "",
             "| " + " | ".join(keys) + " | mean training loss | map RMSE [m] | seeds meeting the target "
             "| the config's seed |", "|" + "---|" * (len(keys) + 4)]
    for a in sorted(arms, key=lambda a: a["loss"]):
        v, c = a["verdict"], a["verdict"]["config_run"]
        lines.append("| " + " | ".join(str(a["arm"][k]) for k in keys)
                     + f"{' **(chosen)**' if a['chosen'] else ''} | {a['loss']:.4f} "
                     f"| {v['mean_map_m']:.3f} ± {v['std_map_m']:.3f} | {v['seeds_meeting']} of {v['n_seeds']} "
                     f"| seed {v['seed']}: {c['landmark_rmse_m']:.3f} m, {int(c['landmarks_matched'])}/{N_BEACONS}, "
                     f"{int(c['landmarks_spurious'])} spurious ({'met' if v['met'] else 'not met'}) |")
    return lines


def report(runs: list[dict], v: dict, figure: str = "carpark_map.png", arms: list | None = None,
           differences: dict | None = None) -> str:
    """Markdown: the verdict, then one row per seed (and ``figure``, the plot's file name), then
    the recipe sweep's arms if given (:func:`recipe_report`)."""
    c = v["config_run"]
    lines = ["# Car park, the map protocol (`configs/carpark_map.yaml`)", "",
             "GPS of the whole log as the only supervision; the beacons never enter training or selection. "
             f"Rule fixed in the config before any run: seed {v['seed']} (the config's) is the number; the "
             f"target (map RMSE <= {TARGET_M} m, {N_BEACONS}/{N_BEACONS} matched, <= {MAX_SPURIOUS} spurious) "
             f"is met only if seed {v['seed']} meets it. The trajectory is in-sample here: the ATE column is "
             "not a claim. ± is the standard deviation over the seeds (population).", "",
             f"- **seed {v['seed']} (the config): map {c['landmark_rmse_m']:.3f} m, "
             f"{int(c['landmarks_matched'])}/{N_BEACONS} matched, {int(c['landmarks_spurious'])} spurious: "
             f"target {'met' if v['met'] else 'NOT met'}**",
             f"- over {v['n_seeds']} seeds: map {v['mean_map_m']:.3f} ± {v['std_map_m']:.3f} m "
             f"(mean {'under' if v['mean_under_target'] else 'over'} {TARGET_M} m); "
             f"{v['seeds_meeting']} of {v['n_seeds']} seeds meet the target", "",
             f"![map RMSE per seed]({figure})", "",
             "| seed | best training loss (epoch) | map RMSE [m] | aligned [m] | matched | spurious "
             "| ATE, in-sample [m] | pose NEES |",
             "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['seed']}{' (config)' if r['seed'] == v['seed'] else ''} "
                     f"| {r['train_best_loss']:.4f} ({int(r['train_best_epoch'])}) | {r['landmark_rmse_m']:.3f} "
                     f"| {r['landmark_aligned_rmse_m']:.3f} | {int(r['landmarks_matched'])} "
                     f"| {int(r['landmarks_spurious'])} | {r['ate_rmse_m']:.3f} | {r['nees_mean']:.2f} |")
    lines += recipe_report(arms, differences) if arms else []
    lines += ["", "Command: `dslam sweep configs/sweeps/carpark_map_seeds.yaml`"
              + (" and `dslam sweep configs/sweeps/carpark_map_recipe.yaml`" if arms else "")
              + ", then `python scripts/carpark_map.py`.", ""]
    return "\n".join(lines)


def plot(runs: list[dict], v: dict, path: Path) -> None:
    """Map RMSE (plain and aligned) per seed, the target line, the config's seed marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dslam.io import save_figure
    seeds = [r["seed"] for r in runs]
    x = np.arange(len(runs))
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.bar(x - 0.2, [r["landmark_rmse_m"] for r in runs], 0.4, label="map RMSE")
    ax.bar(x + 0.2, [r["landmark_aligned_rmse_m"] for r in runs], 0.4, label="after SE(2) alignment")
    ax.axhline(TARGET_M, color="k", ls="--", lw=1, label=f"target {TARGET_M} m")
    ax.set_xticks(x, [f"{s}*" if s == v["seed"] else str(s) for s in seeds])
    ax.set_xlabel("seed (* = the config's, fixed before the runs)")
    ax.set_ylabel("landmark RMSE vs estbeac [m]")
    ax.set_title("car park, trained on the whole log's GPS")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sweep", type=Path, default=Path("results/carpark_map_seeds"))
    p.add_argument("--out", type=Path, default=Path("results/carpark_map.md"))
    p.add_argument("--config", type=Path, default=Path("configs/carpark_map.yaml"),
                   help="the config whose train.seed is the reported one")
    p.add_argument("--recipe", type=Path, default=Path("results/carpark_map_recipe"),
                   help="the recipe sweep (skipped if it has no points.csv)")
    args = p.parse_args(argv)
    from dslam.config import load_config
    from dslam.config.loader import flat_keys
    cfg = load_config(args.config)
    runs = load_seeds(args.sweep)
    v = verdict(runs, cfg.train.seed)
    arms, diff = None, None
    if (args.recipe / "points.csv").is_file():
        arms = recipe_arms(args.recipe, cfg.train.seed, flat_keys(cfg))
        diff = config_differences(args.recipe, cfg)
    else:
        print(f"[carpark_map] {args.recipe / 'points.csv'} not found: the recipe sweep is left out")
    from dslam.io import write_report
    png = args.out.with_suffix(".png")
    text = report(runs, v, png.name, arms, diff)
    plot(runs, v, png)
    write_report(args.out, text.splitlines(), {"verdict": v, "runs": runs, "recipe_arms": arms,
                                               "recipe_config_differences": diff})
    print(text)
    return v


if __name__ == "__main__":
    main()
