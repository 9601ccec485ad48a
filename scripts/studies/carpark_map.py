"""The car-park map protocol (``configs/carpark_map.yaml``): its pre-registered verdict and its seeds.

    python scripts/studies/carpark_map.py [--sweep results/studies/carpark_map/carpark_map_seeds] [--out results/studies/carpark_map/carpark_map.md]
        [--recipe results/studies/carpark_map/carpark_map_recipe] [--prospective results/studies/carpark_map/carpark_map_seeds_gps]
        [--ensemble results/studies/carpark_map/carpark_map_seeds_ens]

``configs/carpark_map.yaml`` trains the car-park model on the GPS of the whole log (issue 4,
section 7's map protocol; the surveyed beacons never enter training or selection). Its rule
was written in the config before any run: the reported number is the config's seed (2); the
0.12 m target counts as met only if that seed's map has RMSE <= 0.12 m, all 15 beacons matched
and at most 4 spurious landmarks; the mean over every seed is reported beside it. This script
applies that rule to the points of ``dslam sweep configs/studies/carpark_map/carpark_map_seeds.yaml --out results/studies/carpark_map/carpark_map_seeds``
(``points.csv``, committed) and writes ``--out``, ``<out>.json`` and ``<out>.png`` (the map
RMSE of every seed, plain and after an SE(2) alignment to the beacons, against the target).
The trajectory is in-sample under this protocol, so its ATE is listed and not claimed.

``--prospective``: the sweep of new seeds (``configs/studies/carpark_map/carpark_map_seeds_gps.yaml``) on
which the GPS pick (:func:`gps_pick`, a rule written down after seeds 0-8 had been seen) is tested.

``--ensemble``: the sweep of new seeds (``configs/studies/carpark_map/carpark_map_seeds_ens.yaml``) on which the
seed ensembles (:func:`ensembles`: each group of three seeds' maps fused, a procedure written
down after seeds 0-17 had been seen) are tested.

Every seed's final map is also reported as one rotation about the start and what is left after
it (:func:`start_rotations`). The maps come from the run folders (git-ignored) and are kept in
each sweep's ``final_maps.json`` (committed), so a fresh clone rebuilds the same report.

``--recipe``: the sweep that chose the config's training recipe by its training loss
(``configs/studies/carpark_map/carpark_map_recipe.yaml``; skipped if it has no ``points.csv``). Its maps,
read after that choice, are reported per arm with the same rule (the config's seed decides).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from dslam.experiments.studies.carpark import (  # noqa: F401  (read by the tests here)
    GROUP,
    MAPS_FILE,
    MAX_SPURIOUS,
    N_BEACONS,
    TARGET_M,
    chance,
    excess_text,
    final_maps,
    fmt_rmse,
    fused_score,
    meets,
    rotation_spread,
    seed_groups,
    start_rotations,
    tail_track_rotation,
    track_excess,
)

#: The GPS pick's prospective seeds (:func:`gps_pick`), run after the rule was committed.
PROSPECTIVE_SWEEP = "configs/studies/carpark_map/carpark_map_seeds_gps.yaml"
COLUMNS = (
    "train_best_loss",
    "train_best_epoch",
    "landmark_rmse_m",
    "landmark_aligned_rmse_m",
    "landmarks_matched",
    "landmarks_spurious",
    "ate_rmse_m",
    "nees_mean",
)


def _same(a: str, b) -> bool:
    try:
        return float(a) == float(b)
    except (TypeError, ValueError):
        return str(a) == str(b)


def load_seeds(sweep: Path, where: dict | None = None) -> list[dict]:
    """Every ok point of the sweep as ``{"seed": int, "point": int or None, <COLUMNS>: float}``, ordered by seed;
    ``where`` (column -> value): only the points with those values (one arm of a larger sweep).
    Raises SystemExit naming the file (and the row and column) when it is missing, a column is
    absent or empty, or a seed appears twice."""
    path = Path(sweep) / "points.csv"
    if not path.is_file():
        raise SystemExit(
            f"{path}: not found; run `dslam sweep configs/studies/carpark_map/carpark_map_seeds.yaml --out results/studies/carpark_map/carpark_map_seeds` first"
        )
    rows = list(csv.DictReader(path.read_text().splitlines()))
    missing = [c for c in ("train.seed", "status", *COLUMNS) if rows and c not in rows[0]]
    if not rows or missing:
        raise SystemExit(f"{path}: no points" if not rows else f"{path}: columns missing: {', '.join(missing)}")
    out = {}
    for i, r in enumerate(rows, start=2):  # line 1 is the header
        if r["status"] != "ok" or not all(_same(r.get(k), v) for k, v in (where or {}).items()):
            continue
        try:
            rec = {
                "seed": int(float(r["train.seed"])),
                "point": int(float(r["point"])) if r.get("point") else None,
                **{c: float(r[c]) for c in COLUMNS},
            }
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
        raise SystemExit(
            f"the config's train.seed {seed} is not among the sweep's ok points {sorted(by_seed)} "
            f"(points.csv); run that seed, or give the --config whose seed was swept"
        )

    maps = np.array([r["landmark_rmse_m"] for r in runs])
    return {
        "seed": seed,
        "config_run": by_seed[seed],
        "met": meets(by_seed[seed]),
        "mean_map_m": float(maps.mean()),
        "std_map_m": float(maps.std()),  # population std, as elsewhere
        "mean_under_target": bool(maps.mean() <= TARGET_M),
        "seeds_meeting": sum(map(meets, runs)),
        "n_seeds": len(runs),
    }


#: The GPS pick's criterion: the whole log's GPS ATE (in-sample: the GPS that trained the run).
PICK_KEY = "ate_rmse_m"


def gps_pick(runs: list[dict], group: int = GROUP, key: str = PICK_KEY) -> list[dict]:
    """The GPS-only seed choice: groups of ``group`` consecutive seed values (:func:`seed_groups`:
    0-2, 3-5, ... for three); in each, the run with the
    lowest ``key`` (ties: the lower seed). The beacons take no part. Returns one entry per group:
    ``{"seeds": [...], "pick": seed, "run": its row, "met": meets(its row), "missing": []}``; a group
    with a seed not among ``runs`` (failed, or not run) is not picked from: ``"pick"`` and ``"run"``
    None, ``"met"`` False, ``"missing"`` those seeds."""
    by = {r["seed"]: r for r in runs}
    out = []
    for seeds, missing in seed_groups(by, group):
        if missing:
            out.append({"seeds": seeds, "pick": None, "run": None, "met": False, "missing": missing})
            continue
        best = min((by[s] for s in seeds), key=lambda r: (r[key], r["seed"]))
        out.append({"seeds": seeds, "pick": best["seed"], "run": best, "met": meets(best), "missing": []})
    return out


#: The seed ensembles' prospective seeds (:func:`seed_ensembles`), run after the procedure was committed.
ENSEMBLE_SWEEP = "configs/studies/carpark_map/carpark_map_seeds_ens.yaml"


def seed_ensembles(maps: dict, seeds, group: int = GROUP) -> list[dict]:
    """Each group of ``group`` consecutive seed values that holds one of ``seeds`` (the runs';
    :func:`seed_groups`), its members' maps (``maps``: :func:`final_maps`) fused into one map
    (:func:`dslam.experiments.ensemble.fuse_maps`: no beacons) and then scored against the beacons
    as one run is: ``{"seeds", "missing", "landmark_rmse_m", "landmarks_matched",
    "landmarks_spurious", "met"}``; a group with a seed that has no run or no map is not fused (its
    scores None, ``"met"`` False, ``"missing"`` those seeds)."""
    out = []
    for members, _ in seed_groups(seeds, group):
        missing = [s for s in members if s not in maps]
        scores = (
            {"landmark_rmse_m": None, "landmarks_matched": None, "landmarks_spurious": None, "met": False}
            if missing
            else fused_score([maps[s] for s in members])
        )
        out.append({"seeds": members, "missing": missing, **scores})
    return out


def ensembles(conceived_maps: dict, conceived_seeds, maps: dict, runs: list[dict]) -> dict:
    """The seed ensembles (:func:`seed_ensembles`) of the seeds the procedure was conceived on
    (``conceived_maps`` of the runs of ``conceived_seeds``) and of the prospective ones (``maps``
    of the sweep's ``runs``), computed once for the report and its JSON: ``{"conceived", "prospective", "every", "prospective_skill"}``.
    ``every``: all the prospective maps fused together (:func:`fused_score`; None unless every run
    has a map). ``prospective_skill``: over the seeds of the complete prospective groups, ``seeds``,
    how many meet the target alone (``alone``) and, for one seed of each group picked at random,
    the expected number of groups met and the probability that all are (:func:`chance`; None
    without a complete group)."""
    pro = seed_ensembles(maps, [r["seed"] for r in runs])
    complete = [g["seeds"] for g in pro if not g["missing"]]
    by = {r["seed"]: r for r in runs}
    expected, every_group = chance(by, complete) if complete else (None, None)
    return {
        "conceived": seed_ensembles(conceived_maps, conceived_seeds),
        "prospective": pro,
        "every": fused_score([maps[s] for s in sorted(maps)]) if runs and len(maps) == len(runs) else None,
        "prospective_skill": {
            "seeds": [s for g in complete for s in g],
            "alone": sum(meets(by[s]) for g in complete for s in g),
            "chance_groups": expected,
            "chance_all_groups": every_group,
        },
    }


def ensemble_report(e: dict) -> list[str]:
    """Markdown lines of :func:`ensembles`' result ``e``: the groups fused on the seeds the
    procedure was conceived on and on the prospective seeds, with the chance it had to beat."""

    def rows(groups, label):
        span = lambda g: f"{g['seeds'][0]}-{g['seeds'][-1]}"  # noqa: E731
        return [
            f"| {label} | {span(g)} | {fmt_rmse(g['landmark_rmse_m'])} | {g['landmarks_matched']}/{N_BEACONS}, "
            f"{g['landmarks_spurious']} | {'yes' if g['met'] else 'no'} |"
            if not g["missing"]
            else f"| {label} | {span(g)} | none: seeds {', '.join(map(str, g['missing']))} have no map | | |"
            for g in groups
        ]

    lines = [
        "",
        f"## Seed ensembles: {GROUP} seeds' maps fused (a procedure conceived after seeds 0-17)",
        "",
        f"Procedure: train {GROUP} seeds and fuse their final maps (`dslam.experiments.ensemble.fuse_maps`, "
        "radius 1.0 m: landmarks associated across the runs by their estimated positions, averaged, kept "
        "where more than half of the runs have them; the beacons take no part). The rotations above are of "
        "either sign, and opposite ones cancel in a mean. It was conceived after the seeds above had been "
        f"seen, so on them it is not a test; its test is the prospective seeds, `{ENSEMBLE_SWEEP}`, trained "
        "after the procedure and its rule were committed. The config's seed and the verdict above do not "
        "change with it.",
        "",
        "| the seeds | group | fused map RMSE | matched, spurious | target met |",
        "|---|---|---|---|---|",
        *rows(e["conceived"], "conceived on (not a test)"),
    ]
    sk = e["prospective_skill"]
    if not sk["seeds"]:
        return lines + ["", f"- prospective: no complete group of {GROUP} seeds yet (`dslam sweep {ENSEMBLE_SWEEP}`)"]
    lines += rows(e["prospective"], "**prospective**")
    complete = [g for g in e["prospective"] if not g["missing"]]
    lines += [
        "",
        f"- **prospective: the fused map meets the target in {sum(g['met'] for g in complete)} of "
        f"{len(complete)} groups**; alone, {sk['alone']} of their {len(sk['seeds'])} seeds meet it, so one "
        f"seed of each group picked at random would meet it in {sk['chance_groups']:.2f} of the "
        f"{len(complete)} groups on average, and in all of them with probability {sk['chance_all_groups']:.2f}",
    ]
    if e["every"] is not None:
        lines.append(
            f"- every prospective seed's map fused together (not the test): {fmt_rmse(e['every']['landmark_rmse_m'])}"
            f", {e['every']['landmarks_matched']}/{N_BEACONS}, {e['every']['landmarks_spurious']} spurious"
        )
    return lines


def skill(runs: list[dict], group: int = GROUP) -> dict:
    """What a pick had to beat: how many of ``runs`` meet the target, their map mean / std
    (population), the number of groups a pick at random would meet on average (the sum over the
    complete groups of :func:`gps_pick` of the share of each group's runs that meet it), and the
    Spearman rank correlation of GPS ATE and map RMSE (None for fewer than 3 runs or a constant
    column)."""
    from scipy.stats import spearmanr

    maps = np.array([r["landmark_rmse_m"] for r in runs])
    ates = np.array([r[PICK_KEY] for r in runs])
    rho = float(spearmanr(ates, maps).statistic) if len(runs) >= 3 and np.ptp(maps) > 0 and np.ptp(ates) > 0 else None
    expected, _ = chance(
        {r["seed"]: r for r in runs}, [g["seeds"] for g in gps_pick(runs, group) if g["pick"] is not None]
    )
    return {
        "n": len(runs),
        "meeting": sum(map(meets, runs)),
        "mean_map_m": float(maps.mean()),
        "std_map_m": float(maps.std()),
        "spearman": rho,
        "chance_groups": expected,
    }


def picks(conceived_runs: list[dict], pool: list[dict]) -> dict:
    """The GPS pick and what it had to beat (:func:`gps_pick`, :func:`skill`) on the seeds it was
    conceived on and on the prospective seeds (``pool``; []: none yet), computed once for the
    report and its JSON."""
    return {
        "conceived": gps_pick(conceived_runs),
        "prospective": gps_pick(pool),
        "conceived_skill": skill(conceived_runs),
        "prospective_skill": skill(pool) if pool else None,
    }


def pick_report(p: dict, prospective_sweep: str) -> list[str]:
    """Markdown lines of :func:`picks`' result: the GPS pick on the seeds it was conceived on and
    on the prospective seeds, with the chance it had to beat."""
    conceived, prospective = p["conceived"], p["prospective"]

    def rows(picks, label):
        span = lambda p: f"{p['seeds'][0]}-{p['seeds'][-1]}"  # noqa: E731
        return [
            f"| {label} | {span(p)} | {p['pick']} | {p['run'][PICK_KEY]:.3f} | {p['run']['landmark_rmse_m']:.3f} "
            f"| {int(p['run']['landmarks_matched'])}/{N_BEACONS}, {int(p['run']['landmarks_spurious'])} "
            f"| {'yes' if p['met'] else 'no'} |"
            if p["pick"] is not None
            else f"| {label} | {span(p)} | none: seeds {', '.join(map(str, p['missing']))} missing | | | | |"
            for p in picks
        ]

    lines = [
        "",
        "## Choosing the seed by its GPS ATE (a rule conceived after the table above)",
        "",
        f"Rule: in each group of {GROUP} consecutive seeds, the run with the lowest whole-log GPS ATE "
        "(in-sample: the GPS that trained it; the beacons take no part). It was written down after the "
        "seeds above had been seen, so on them it is not a test; its test is the prospective seeds, "
        f"`{prospective_sweep}`, trained after the rule was committed. The config's seed and the "
        "verdict above do not change with it.",
        "",
        "| the seeds | group | pick | GPS ATE [m] | map RMSE [m] | matched, spurious | target met |",
        "|---|---|---|---|---|---|---|",
        *rows(conceived, "conceived on (not a test)"),
    ]
    complete = [p for p in prospective if p["pick"] is not None]
    if complete:
        lines += rows(prospective, "**prospective**")
        n = sum(p["met"] for p in complete)
        sk, rho0 = p["prospective_skill"], p["conceived_skill"]["spearman"]
        fmt = lambda r: "undefined" if r is None else f"{r:+.2f}"  # noqa: E731
        lines += [
            "",
            f"- **prospective: the pick meets the target in {n} of {len(complete)} groups**",
            f"- against chance (this line was added after the prospective runs): of the {sk['n']} "
            f"prospective seeds {sk['meeting']} meet the target (map {sk['mean_map_m']:.3f} ± "
            f"{sk['std_map_m']:.3f} m), so a seed picked at random would meet it in "
            f"{sk['chance_groups']:.2f} of the {len(complete)} groups on average; the Spearman rank "
            f"correlation of GPS ATE and map RMSE is {fmt(sk['spearman'])} over them and "
            f"{fmt(rho0)} over the seeds the rule was conceived on ({sk['n']} and {p['conceived_skill']['n']} "
            "seeds: too few for either to be strong evidence)",
        ]
    else:
        lines += ["", f"- prospective: no complete group of {GROUP} seeds yet (`dslam sweep {prospective_sweep}`)"]
    return lines


def rotation_report(rot: dict, runs: list[dict], tracks: dict | None = None) -> list[str]:
    """Markdown lines: per seed, the map's rotation about the start, the RMSE left after it and
    the track's own rotation (``tracks``: seed -> degrees or None); the seeds of ``runs`` with no
    map (:func:`final_maps`) are named."""
    if not rot:
        return []
    tracks = tracks or {}
    by = {r["seed"]: r for r in runs}
    lacking = sorted(set(by) - set(rot))
    lines = [
        "",
        "## The map's error is one rotation about the start",
        "",
        "The best rotation of each seed's final map about the start position onto the beacons "
        "(`dslam.metrics.start_rotation`: evaluation only, read after the runs). What is left after it is "
        "the map's shape. Every run starts from the same pose, so the rotation is not the start heading's "
        "error: the part that follows the track's own rotation (below) is heading error that the filter "
        "built up as it went and carried into the map, and the rest is the map turned against its own "
        "track. Nothing the car observes can undo either (turning the whole frame about the start changes "
        "no observation: the SLAM gauge).",
        "",
        f"- {rotation_spread(rot)} after it (figure, right)"
        + (
            f"; seeds {', '.join(map(str, lacking))} have no map here (neither a run folder nor {MAPS_FILE})"
            if lacking
            else ""
        ),
    ]
    excess = excess_text(track_excess(rot, tracks), "the GPS that trained it: in-sample on this protocol")
    lines += ([f"- {excess}"] if excess else []) + [
        "",
        "| seed | map RMSE [m] | rotation [deg] | RMSE after it [m] | the track's rotation [deg] |",
        "|---|---|---|---|---|",
    ]
    for s in sorted(rot):
        t = tracks.get(s)
        lines.append(
            f"| {s} | {by[s]['landmark_rmse_m']:.3f} | {rot[s]['rotation_deg']:+.2f} "
            f"| {rot[s]['rotated_rmse_m']:.3f} | {'–' if t is None else format(t, '+.2f')} |"
        )
    return lines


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
        out.append(
            {
                "arm": arm,
                "chosen": all(_same(str(v), chosen[k]) for k, v in arm.items()),
                "loss": float(np.mean([r["train_best_loss"] for r in runs])),
                "verdict": verdict(runs, seed),
            }
        )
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
    return {
        k: (then.get(k), v)
        for k, v in now.items()
        if k not in keys and k != "name" and not k.startswith("output.") and then.get(k) != v
    }


def recipe_report(arms: list[dict], differences: dict | None = None) -> list[str]:
    """Markdown lines: every arm of the recipe sweep with its maps, read after the choice, and
    what its base config had that the config no longer has (``differences``)."""
    keys = list(arms[0]["arm"])
    since = (
        ""
        if not differences
        else " Its runs were made with an earlier config: "
        + "; ".join(f"`{k}` {a} (now {b})" for k, (a, b) in sorted(differences.items()))
        + ", so its maps are that config's, not the current one's."
    )
    lines = [
        "",
        "## The recipe sweep's maps, read after its choice",
        "",
        "`configs/studies/carpark_map/carpark_map_recipe.yaml` chose the config's recipe by the mean training loss "
        "(results/studies/carpark_map/carpark_map_recipe.md); the maps below took no part. The same rule: the config's seed "
        f"decides.{since}",
        "",
        "| " + " | ".join(keys) + " | mean training loss | map RMSE [m] | seeds meeting the target "
        "| the config's seed |",
        "|" + "---|" * (len(keys) + 4),
    ]
    for a in sorted(arms, key=lambda a: a["loss"]):
        v, c = a["verdict"], a["verdict"]["config_run"]
        lines.append(
            "| "
            + " | ".join(str(a["arm"][k]) for k in keys)
            + f"{' **(chosen)**' if a['chosen'] else ''} | {a['loss']:.4f} "
            f"| {v['mean_map_m']:.3f} ± {v['std_map_m']:.3f} | {v['seeds_meeting']} of {v['n_seeds']} "
            f"| seed {v['seed']}: {c['landmark_rmse_m']:.3f} m, {int(c['landmarks_matched'])}/{N_BEACONS}, "
            f"{int(c['landmarks_spurious'])} spurious ({'met' if v['met'] else 'not met'}) |"
        )
    return lines


def report(
    runs: list[dict],
    v: dict,
    figure: str = "carpark_map.png",
    arms: list | None = None,
    differences: dict | None = None,
    rotations: dict | None = None,
    pool: list | None = None,
    gps: dict | None = None,
    fused: dict | None = None,
    ensemble_runs: list | None = None,
    tracks: dict | None = None,
) -> str:
    """Markdown: the verdict, then one row per seed (and ``figure``, the plot's file name), the
    maps' rotations about the start if given (:func:`rotation_report`; ``rotations`` may hold the
    ensembles' seeds too), the GPS pick on these seeds and on the prospective ones (``pool``: that
    sweep's runs; None: the section is left out, []: no prospective points yet; ``gps``:
    :func:`picks` of them, if already computed), the seed ensembles if given (``fused``:
    :func:`ensembles` of them; ``ensemble_runs``: their prospective sweep's runs; ``tracks``: each
    seed's track rotation, :func:`tail_track_rotation`), then the recipe sweep's arms if given
    (:func:`recipe_report`)."""
    c = v["config_run"]
    lines = [
        "# Car park, the map protocol (`configs/carpark_map.yaml`)",
        "",
        "GPS of the whole log as the only supervision; the beacons never enter training or selection. "
        f"Rule fixed in the config before any run: seed {v['seed']} (the config's) is the number; the "
        f"target (map RMSE <= {TARGET_M} m, {N_BEACONS}/{N_BEACONS} matched, <= {MAX_SPURIOUS} spurious) "
        f"is met only if seed {v['seed']} meets it. The trajectory is in-sample here: the ATE column is "
        "not a claim. ± is the standard deviation over the seeds (population).",
        "",
        f"- **seed {v['seed']} (the config): map {c['landmark_rmse_m']:.3f} m, "
        f"{int(c['landmarks_matched'])}/{N_BEACONS} matched, {int(c['landmarks_spurious'])} spurious: "
        f"target {'met' if v['met'] else 'NOT met'}**",
        f"- over {v['n_seeds']} seeds: map {v['mean_map_m']:.3f} ± {v['std_map_m']:.3f} m "
        f"(mean {'under' if v['mean_under_target'] else 'over'} {TARGET_M} m); "
        f"{v['seeds_meeting']} of {v['n_seeds']} seeds meet the target",
        "",
        f"![map RMSE per seed]({figure})",
        "",
        "| seed | best training loss (epoch) | map RMSE [m] | aligned [m] | matched | spurious "
        "| ATE, in-sample [m] | pose NEES |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        lines.append(
            f"| {r['seed']}{' (config)' if r['seed'] == v['seed'] else ''} "
            f"| {r['train_best_loss']:.4f} ({int(r['train_best_epoch'])}) | {r['landmark_rmse_m']:.3f} "
            f"| {r['landmark_aligned_rmse_m']:.3f} | {int(r['landmarks_matched'])} "
            f"| {int(r['landmarks_spurious'])} | {r['ate_rmse_m']:.3f} | {r['nees_mean']:.2f} |"
        )
    lines += rotation_report(rotations or {}, runs + (pool or []) + (ensemble_runs or []), tracks)
    lines += pick_report(gps or picks(runs, pool), PROSPECTIVE_SWEEP) if pool is not None else []
    lines += ensemble_report(fused) if fused is not None else []
    lines += recipe_report(arms, differences) if arms else []
    lines += [
        "",
        "Command: `dslam sweep configs/studies/carpark_map/carpark_map_seeds.yaml --out results/studies/carpark_map/carpark_map_seeds`"
        + (f", `dslam sweep {PROSPECTIVE_SWEEP}`" if pool is not None else "")
        + (f", `dslam sweep {ENSEMBLE_SWEEP}`" if fused is not None else "")
        + (
            " and `dslam sweep configs/studies/carpark_map/carpark_map_recipe.yaml --out results/studies/carpark_map/carpark_map_recipe`"
            if arms
            else ""
        )
        + ", then `python scripts/studies/carpark_map.py`.",
        "",
    ]
    return "\n".join(lines)


def plot(runs: list[dict], v: dict, path: Path, pool: list | None = None, rot: dict | None = None) -> None:
    """Left: map RMSE (plain and aligned) per seed, the prospective seeds (``pool``) after a gap,
    the target line, the config's seed marked. Right, if ``rot`` (seed -> start_rotation) has
    entries: each seed's map RMSE against its rotation about the start."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dslam.io import save_figure

    pool = pool or []
    every = runs + pool
    x = np.concatenate([np.arange(len(runs)), len(runs) + 0.6 + np.arange(len(pool))])
    fig, axes = plt.subplots(
        1,
        2 if rot else 1,
        figsize=(10.4 if rot else 6.4, 3.8),
        squeeze=False,
        gridspec_kw={"width_ratios": [1.6, 1] if rot else [1]},
    )
    ax = axes[0, 0]
    ax.bar(x - 0.2, [r["landmark_rmse_m"] for r in runs] + [np.nan] * len(pool), 0.4, color="C0", label="map RMSE")
    if pool:
        ax.bar(
            x - 0.2,
            [np.nan] * len(runs) + [r["landmark_rmse_m"] for r in pool],
            0.4,
            color="C2",
            label="map RMSE, seeds run later",
        )
    ax.bar(x + 0.2, [r["landmark_aligned_rmse_m"] for r in every], 0.4, color="C1", label="after SE(2) alignment")
    ax.axhline(TARGET_M, color="k", ls="--", lw=1, label=f"target {TARGET_M} m")
    ax.set_xticks(
        x,
        [f"{r['seed']}*" if r["seed"] == v["seed"] and r in runs else str(r["seed"]) for r in every],
        fontsize=7 if len(every) > 20 else None,
    )
    ax.set_xlabel("seed (* = the config's, fixed before the runs)")
    ax.set_ylabel("landmark RMSE vs estbeac [m]")
    ax.set_title("car park, trained on the whole log's GPS")
    ax.legend(fontsize=8)
    if rot:
        ax = axes[0, 1]
        by = {r["seed"]: r for r in every}
        later = {r["seed"] for r in pool}
        first = sorted(r["seed"] for r in runs)
        for group, colour, label in ((False, "C0", f"seeds {first[0]}-{first[-1]}"), (True, "C2", "seeds run later")):
            ss = [s for s in rot if (s in later) == group]
            ax.scatter(
                [rot[s]["rotation_deg"] for s in ss], [by[s]["landmark_rmse_m"] for s in ss], color=colour, label=label
            )
            ax.scatter(
                [rot[s]["rotation_deg"] for s in ss], [rot[s]["rotated_rmse_m"] for s in ss], color=colour, marker="x"
            )
        ax.axhline(TARGET_M, color="k", ls="--", lw=1)
        ax.set_xlabel("map's rotation about the start [deg]")
        ax.set_ylabel("map RMSE [m] (x: after that rotation)")
        ax.set_title("the error is one angle")
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def new_seeds(sweep: Path, seen: list[dict], absent: str) -> list[dict]:
    """The ok points of a sweep of new seeds (:func:`load_seeds`; [] with ``absent`` printed if it
    has no points.csv). Raises SystemExit if any of its seeds is among ``seen``'s."""
    if not (Path(sweep) / "points.csv").is_file():
        print(f"[carpark_map] {Path(sweep) / 'points.csv'} not found: {absent}")
        return []
    new = load_seeds(sweep)
    overlap = sorted(set(r["seed"] for r in new) & set(r["seed"] for r in seen))
    if overlap:
        raise SystemExit(
            f"{Path(sweep) / 'points.csv'}: seeds {overlap} overlap the earlier sweeps' "
            f"{sorted(r['seed'] for r in seen)}: prospective seeds must be new"
        )
    return new


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sweep", type=Path, default=Path("results/studies/carpark_map/carpark_map_seeds"))
    p.add_argument("--out", type=Path, default=Path("results/studies/carpark_map/carpark_map.md"))
    p.add_argument(
        "--config",
        type=Path,
        default=Path("configs/carpark_map.yaml"),
        help="the config whose train.seed is the reported one",
    )
    p.add_argument(
        "--recipe",
        type=Path,
        default=Path("results/studies/carpark_map/carpark_map_recipe"),
        help="the recipe sweep (skipped if it has no points.csv)",
    )
    p.add_argument(
        "--prospective",
        type=Path,
        default=Path("results/studies/carpark_map/carpark_map_seeds_gps"),
        help="the GPS pick's prospective seeds (configs/studies/carpark_map/carpark_map_seeds_gps.yaml)",
    )
    p.add_argument(
        "--ensemble",
        type=Path,
        default=Path("results/studies/carpark_map/carpark_map_seeds_ens"),
        help="the seed ensembles' prospective seeds (configs/studies/carpark_map/carpark_map_seeds_ens.yaml)",
    )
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
    pool = new_seeds(args.prospective, runs, "the GPS pick shows no prospective seeds")
    ens = new_seeds(args.ensemble, runs + pool, "the seed ensembles show no prospective seeds")
    maps = {**final_maps(args.sweep, runs), **final_maps(args.prospective, pool)}
    ens_maps = final_maps(args.ensemble, ens)
    rot = start_rotations({**maps, **ens_maps})
    tracks = {s: m.get("track_rotation_deg") for s, m in {**maps, **ens_maps}.items()}
    if not rot:
        print(
            f"[carpark_map] no run folders and no {MAPS_FILE} in {args.sweep}, {args.prospective} or "
            f"{args.ensemble}: the rotation and ensemble sections are left out"
        )
    fused = ensembles(maps, [r["seed"] for r in runs + pool], ens_maps, ens) if rot else None
    from dslam.io import write_report

    png = args.out.with_suffix(".png")
    gps = picks(runs, pool)
    text = report(runs, v, png.name, arms, diff, rot, pool, gps, fused, ens, tracks)
    plot(runs, v, png, pool + ens, rot)
    write_report(
        args.out,
        text.splitlines(),
        {
            "verdict": v,
            "runs": runs,
            "recipe_arms": arms,
            "recipe_config_differences": diff,
            "start_rotations": {str(k): r for k, r in rot.items()},
            "track_rotations": {str(k): t for k, t in tracks.items()},
            "track_excess": track_excess(rot, tracks),
            "gps_pick": gps,
            "prospective_runs": pool,
            "ensembles": fused,
            "ensemble_runs": ens,
        },
    )
    print(text)
    return v


if __name__ == "__main__":
    main()
