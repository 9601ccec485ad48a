"""The car-park config's selection procedure, repeated on fresh seeds: what it gives, not one draw.

    python scripts/studies/carpark_replicate.py [--group 3] [--terms pose=1,nll=0.05,innovation_nll=0.1] [--out results/studies/carpark_replicate/carpark_replicate.md]

``configs/carpark_learned.yaml`` is the result of a procedure: train seeds 0, 1, 2 and keep the
run with the lowest validation loss (GPS, 55-70 % of the log; scored with the weights
``--terms``, as ``scripts/studies/sweep_select.py --terms`` does; the default is the config's own loss,
which chose its seed). This script takes every run of the
config in each variant of :data:`VARIANTS` (the points of its training sweeps whose resolved
config equals the config's with the variant's overrides, up to the seed and ``output.plots``).
It groups them by seed value (0-2, 3-5, ... for ``--group`` 3; :func:`replicate`) and applies
the procedure to each complete group. It reports the test numbers of the run each group keeps
(map RMSE against the surveyed beacons, ATE on the held-out last 30 %) and, for comparison, of
all runs, with each map's and each track's rotation about the start; and, for the variant that
holds the seed ensembles' test (:data:`ENSEMBLE_SWEEP`), each group's maps fused into one
(:func:`fused_groups`, the seed ensembles of ``scripts/studies/carpark_map.py``) beside the kept run's map.
Nothing is chosen here; the test columns are read only to report.

Needs the sweeps' run folders (``runs/pNNNNN/train_summary.json``, git-ignored): in a fresh
clone run the sweeps first (``dslam sweep configs/studies/carpark_latency_select/carpark_latency_select.yaml --out results/studies/carpark_latency_select/carpark_latency_select``,
``carpark_latency_replicate.yaml``, ``carpark_split_replicate.yaml``, ``carpark_split_ens.yaml``
and ``carpark_meas_diag.yaml``; about 15 s a run).
Writes ``--out``, ``<out>.json`` and ``<out>.png`` (validation score against the test numbers).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from dslam.experiments.studies import carpark as cm
from dslam.experiments.studies.carpark import (  # noqa: F401  (read by the tests here)
    TEST_COLUMNS,
    config_runs,
    replicate,
)
from dslam.experiments.studies.carpark import fmt_test_columns as _fmt, mean_std_text as _agg
from dslam.experiments.studies.select import parse_terms


#: (label, sweep folders, overrides of the config) of each variant reported. The runs of the
#: config before the laser latency (data.laser_time_offset_s = 0: carpark_innov_select,
#: carpark_seed_replicate, carpark_clip_replicate) are in the committed report's history, not here:
#: their run folders are not committed.
VARIANTS = (
    (
        "the config (laser stamps -25 ms)",
        (
            "results/studies/carpark_latency_select/carpark_latency_select",
            "results/studies/carpark_replicate/carpark_latency_replicate",
            "results/studies/carpark_replicate/carpark_split_replicate",
            "results/studies/carpark_replicate/carpark_split_ens",
        ),
        (),
    ),
    (
        "the measurement correction on (a diagnosis, not adopted: configs/studies/carpark_meas_diag/carpark_meas_diag.yaml)",
        ("results/studies/carpark_meas_diag/carpark_meas_diag",),
        ("net.measurement=true",),
    ),
)
#: The sweep whose seeds are the seed ensembles' test (its groups are "test", every earlier one
#: "seen before": those runs, and their maps one by one, were seen before the ensembles were
#: written down).
ENSEMBLE_SWEEP = (
    Path(__file__).resolve().parents[2] / "configs" / "studies" / "carpark_replicate" / "carpark_split_ens.yaml"
)
#: The seeds whose validation chose the config's laser latency and seed
#: (configs/studies/carpark_latency_select/carpark_latency_select.yaml): their group is not a fresh repeat of the procedure.
CHOSEN_ON = (0, 1, 2)


def ensemble_seeds() -> set:
    """The seeds of :data:`ENSEMBLE_SWEEP` (its ``params: train.seed``)."""
    import yaml

    return {int(s) for s in yaml.safe_load(ENSEMBLE_SWEEP.read_text())["params"]["train.seed"]}


def run_maps(sweeps, runs: list) -> dict:
    """``{seed: final map}`` of ``runs`` (``scripts/studies/carpark_map.py``'s ``final_maps``: from each
    sweep's run folders, kept in its ``final_maps.json``; the rest of this report needs the run
    folders anyway, see the module docstring)."""
    maps = {}
    for d in map(Path, sweeps):
        maps.update(cm.final_maps(d, [r for r in runs if r["sweep"] == d.name]))
    return maps


def fused_groups(maps: dict, groups: list) -> list:
    """Each group's final maps (``maps``: :func:`run_maps`) fused (the seed ensembles of
    ``scripts/studies/carpark_map.py``: its ``fused_score``, the beacons scoring the fused map only),
    beside the map of the run the procedure keeps: ``[{"seeds", "prospective", "missing",
    "fused": score or None, "kept": seed, "kept_met"}, ...]``, ``prospective`` when every seed of
    the group is one of :func:`ensemble_seeds`; a group with a seed that has no map is not fused."""
    test = ensemble_seeds()
    out = []
    for g in groups:
        missing = [s for s in g["seeds"] if s not in maps]
        out.append(
            {
                "seeds": g["seeds"],
                "prospective": set(g["seeds"]) <= test,
                "missing": missing,
                "fused": None if missing else cm.fused_score([maps[s] for s in g["seeds"]]),
                "kept": g["kept"]["seed"],
                "kept_met": cm.meets(g["kept"]),
            }
        )
    return out


def _finite(rot: dict) -> dict:
    """The entries of ``rot`` (seed -> rotation dict) with a finite ``rotation_deg``."""
    return {k: r for k, r in rot.items() if r.get("rotation_deg") is not None and np.isfinite(r["rotation_deg"])}


def rotation_summary(rotations: dict, tracks: dict | None = None) -> str:
    """One paragraph on the maps' rotations about the start (``rotations``: seed ->
    ``dslam.metrics.start_rotation``, the rotation that takes the map onto the beacons; a positive
    one means the map lies clockwise of them) and how much more each needs than its own track
    (``tracks``: seed -> degrees; ``scripts/studies/carpark_map.py``'s ``track_excess``). '' without
    rotations."""
    rotations = _finite(rotations)
    spread = cm.rotation_spread(rotations)
    if not spread:
        return ""
    text = (
        f"Each map's best rotation about the start onto the beacons (`dslam.metrics.start_rotation`, read "
        f"after the runs): {spread}."
    )
    excess = cm.excess_text(cm.track_excess(rotations, tracks or {}), "held out")
    return text + (" " + excess if excess else "")


def ensemble_section(fused: list, kept: dict) -> list:
    """Markdown lines of :func:`fused_groups` (``kept``: seed -> its row, for the kept run's map
    and the chance of a seed picked at random)."""
    size = len(fused[0]["seeds"]) if fused else 0
    lines = [
        "### The same groups' maps fused (seed ensembles)",
        "",
        f"Each group's {size} final maps fused into one (`dslam.experiments.ensemble.fuse_maps`, radius 1 m; "
        "the beacons take no part), written down in `configs/studies/carpark_replicate/carpark_split_ens.yaml` before its seeds "
        "ran. Its seeds' groups are the test; the earlier ones' runs had been seen one by one before (their "
        "fused maps were computed after the rule), so they are not. A map, not a trajectory: the held-out "
        "ATE stays the kept run's.",
        "",
        "| seeds | | fused map RMSE | matched, spurious | fused meets the target | kept seed's map [m] "
        "| kept meets it |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in fused:
        k = kept[f["kept"]]
        tail = f"| {f['kept']}: {k['landmark_rmse_m']:.3f} | {'yes' if f['kept_met'] else 'no'} |"
        label = "**test**" if f["prospective"] else "seen before"
        if f["missing"]:
            lines.append(
                f"| {', '.join(map(str, f['seeds']))} | {label} | no map for seeds "
                f"{', '.join(map(str, f['missing']))} | | {tail}"
            )
            continue
        x = f["fused"]
        lines.append(
            f"| {', '.join(map(str, f['seeds']))} | {label} | {cm.fmt_rmse(x['landmark_rmse_m'])} "
            f"| {x['landmarks_matched']}/{cm.N_BEACONS}, {x['landmarks_spurious']} "
            f"| {'yes' if x['met'] else 'no'} {tail}"
        )
    counts = []
    for name, prospective in (("test groups", True), ("groups seen before", False)):
        part = [f for f in fused if f["prospective"] == prospective and not f["missing"]]
        if not part:
            continue
        better = sum(
            f["fused"]["landmark_rmse_m"] is not None
            and f["fused"]["landmark_rmse_m"] < kept[f["kept"]]["landmark_rmse_m"]
            for f in part
        )
        expected, _ = cm.chance(kept, [f["seeds"] for f in part])
        counts.append(
            f"- {name}: the fused map meets the target in {sum(f['fused']['met'] for f in part)} of "
            f"{len(part)}, the kept run's map in {sum(f['kept_met'] for f in part)} of {len(part)}, and a "
            f"seed of each picked at random in {expected:.2f} on average; the fused map is below the kept "
            f"run's in {better} of {len(part)}"
        )
    return lines + ([""] + counts if counts else []) + [""]


def _under(rs: list) -> str:
    """How many of the runs ``rs`` meet the map target and the held-out tail's."""
    return (
        f"map target met in {sum(map(cm.meets, rs))} of {len(rs)}, last 30 % <= 0.15 m in "
        f"{sum(r['ate_last30_rmse_m'] <= 0.15 for r in rs)} of {len(rs)}"
    )


def variant_section(
    label: str, sweeps, runs: list, groups: list, rotations: dict | None = None, tracks: dict | None = None
) -> list:
    """Markdown lines of one variant: the kept run of each group, then every run, with its map's
    and its track's rotations about the start (``rotations``: seed -> rotation dict; ``tracks``:
    seed -> degrees or None) and :func:`rotation_summary` of them."""
    rotations = _finite(rotations or {})
    tracks = {k: t for k, t in (tracks or {}).items() if t is not None}

    def turn(deg):
        return "–" if deg is None else f"{deg:+.2f}"

    kept = [g["kept"] for g in groups]
    fresh = [g["kept"] for g in groups if not set(g["seeds"]) & set(CHOSEN_ON)]
    lines = [
        f"## {label}",
        "",
        "Runs from " + ", ".join(f"`{s}`" for s in sweeps) + ".",
        "",
        "| seeds | kept seed | validation | map RMSE [m] | matched | spurious | ATE last 30 % [m] "
        "| ATE whole [m] | pose NEES |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {', '.join(map(str, g['seeds']))} | {g['kept']['seed']} | {g['kept']['val']:.4f} | {_fmt(g['kept'])} |"
        for g in groups
    ]
    lines += [
        "",
        f"Kept runs, mean ± std over the {len(kept)} groups: map {_agg(kept, 'landmark_rmse_m')} m, "
        f"last 30 % {_agg(kept, 'ate_last30_rmse_m')} m ({_under(kept)})."
        + (
            f" Over the {len(fresh)} groups without seeds {', '.join(map(str, CHOSEN_ON))} (whose validation "
            f"chose the config's latency and seed, so not a fresh repeat): map {_agg(fresh, 'landmark_rmse_m')} m, "
            f"last 30 % {_agg(fresh, 'ate_last30_rmse_m')} m ({_under(fresh)})."
            if fresh and len(fresh) < len(kept)
            else ""
        )
        + f" Every run ({len(runs)} seeds): validation "
        f"{np.mean([r['val'] for r in runs]):.4f} ± {np.std([r['val'] for r in runs]):.4f}, map "
        f"{_agg(runs, 'landmark_rmse_m')} m, last 30 % {_agg(runs, 'ate_last30_rmse_m')} m.",
        "",
        "| seed | validation | map RMSE [m] | matched | spurious | ATE last 30 % [m] | ATE whole [m] "
        "| pose NEES | map's rotation [deg] | track's [deg] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['seed']} | {r['val']:.4f} | {_fmt(r)} | {turn(rotations.get(r['seed'], {}).get('rotation_deg'))} | {turn(tracks.get(r['seed']))} |"
        for r in runs
    ]
    summary = rotation_summary(rotations, tracks)
    return lines + (["", summary] if summary else []) + [""]


def plot(variants: list, path: Path) -> None:
    """Validation score against the two test numbers, one point per seed (the kept run of each
    group ringed): how well the validation loss ranks runs on the held-out data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dslam.io import save_figure

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for (col, lab), ax in zip(
        (
            ("landmark_rmse_m", "map RMSE vs the beacons [m]"),
            ("ate_last30_rmse_m", "ATE on the held-out last 30 % [m]"),
        ),
        axes,
    ):
        for i, v in enumerate(variants):
            c = f"C{i}"
            ax.scatter([r["val"] for r in v["runs"]], [r[col] for r in v["runs"]], color=c, s=25, label=v["label"])
            for r in v["runs"]:
                ax.annotate(
                    str(r["seed"]), (r["val"], r[col]), fontsize=7, color=c, xytext=(3, 3), textcoords="offset points"
                )
            kept = [g["kept"] for g in v["groups"]]
            ax.scatter(
                [r["val"] for r in kept], [r[col] for r in kept], s=120, facecolors="none", edgecolors=c, linewidths=1.5
            )
        ax.axhline(
            {"landmark_rmse_m": 0.12, "ate_last30_rmse_m": 0.15}[col], color="k", ls="--", lw=0.8, label="target"
        )
        ax.set(xlabel="validation score (lower is better; GPS, 55-70 % of the log)", ylabel=lab, yscale="log")
        ax.grid(alpha=0.3, which="both")
        ax.xaxis.set_major_locator(plt.MaxNLocator(6))
    axes[1].legend(
        [h for h in axes[1].get_legend_handles_labels()[0]],
        [lab.split(" (")[0] for lab in axes[1].get_legend_handles_labels()[1]],
        fontsize=7,
        loc="center right",
    )
    fig.suptitle(
        "car park: validation against the test, one point per seed (ringed: kept by the procedure)", fontsize=9
    )
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/carpark_learned.yaml")
    ap.add_argument("--group", type=int, default=3)
    ap.add_argument("--terms", default="pose=1,nll=0.05,innovation_nll=0.1")
    ap.add_argument("--out", default="results/studies/carpark_replicate/carpark_replicate.md")
    args = ap.parse_args(argv)
    from dslam.io import command_line, write_report

    terms = parse_terms(args.terms)
    cmd = command_line("python scripts/studies/carpark_replicate.py", argv)
    lines = [
        f"# Car park: the config's selection procedure, repeated on groups of {args.group} seeds",
        "",
        f"Command: `{cmd}`. Runs of `{args.config}` that differ only in `train.seed`. The procedure: in each "
        f"group of {args.group} consecutive seeds keep the run with the lowest validation score "
        f"`val({args.terms})` (GPS, 55-70 % of the log). Test columns: map RMSE against the surveyed "
        "beacons (all 15 matched is the target's condition), ATE against GPS on the held-out last 30 % "
        "and over the whole log, pose NEES. They are reported, never used to choose.",
        "",
    ]
    data = {"command": cmd, "terms": terms, "group": args.group, "variants": []}
    for label, sweeps, overrides in VARIANTS:
        runs = config_runs(sweeps, Path(args.config), terms, overrides=list(overrides))
        if len(runs) < args.group:
            raise SystemExit(
                f"carpark_replicate: {label}: {len(runs)} run(s) of {args.config} "
                f"{' '.join(overrides)} in {', '.join(sweeps)}; need at least --group {args.group}"
            )
        groups = replicate(runs, args.group)
        maps = run_maps(sweeps, runs)
        fused, rot = fused_groups(maps, groups), cm.start_rotations(maps)
        tracks = {k: m.get("track_rotation_deg") for k, m in maps.items()}
        lines += variant_section(label, sweeps, runs, groups, rot, tracks)
        if any(f["prospective"] for f in fused):  # the variant that holds the ensembles' test
            lines += ensemble_section(fused, {r["seed"]: r for r in runs})
        data["variants"].append(
            {
                "label": label,
                "sweeps": list(sweeps),
                "overrides": list(overrides),
                "groups": groups,
                "runs": runs,
                "fused": fused,
                "start_rotations": {str(k): v for k, v in rot.items()},
                "track_rotations": {str(k): v for k, v in tracks.items()},
                "track_excess": cm.track_excess(rot, tracks),
            }
        )
    png = Path(args.out).with_suffix(".png")
    lines[3:3] = ["", f"![validation against the test]({png.name})"]
    plot(data["variants"], png)
    write_report(args.out, lines, data)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
