"""The car-park studies' shared parts: the map target, groups of seeds, a map's rotation about
its start, and the runs of one config found across training sweeps (used by
``scripts/studies/carpark_map.py``, ``carpark_replicate.py`` and ``nn_val_rescore.py``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dslam.config import load_config
from dslam.experiments.ensemble import fuse_maps
from dslam.experiments.studies.select import add_term_metric, load_points
from dslam.io import write_json
from dslam.metrics import landmark_report, rotation_about, start_rotation

TARGET_M, MAX_SPURIOUS, N_BEACONS = 0.12, 4, 15


def meets(r: dict) -> bool:
    """The target, on one run: map RMSE <= TARGET_M, every beacon matched, <= MAX_SPURIOUS others."""
    return (
        r["landmark_rmse_m"] <= TARGET_M
        and int(r["landmarks_matched"]) == N_BEACONS
        and int(r["landmarks_spurious"]) <= MAX_SPURIOUS
    )


#: Seeds per group of the GPS pick: the split protocol's procedure also picks one seed of three.
GROUP = 3


def seed_groups(have, group: int = GROUP) -> list[tuple[list[int], list[int]]]:
    """The groups of seed values k*group .. k*group + group - 1 (0-2, 3-5, ... for three) that hold
    a seed of ``have`` (seeds, or a dict keyed by seed), in order, each as ``(seeds, the ones not
    in have)``. The groups are fixed by the seed values, so a failed seed leaves its group
    incomplete and moves no other group."""
    have = set(have)
    return (
        [
            (list(range(a, a + group)), [s for s in range(a, a + group) if s not in have])
            for a in range(min(have) // group * group, max(have) + 1, group)
            if any(s in have for s in range(a, a + group))
        ]
        if have
        else []
    )


def track_excess(rot: dict, tracks: dict) -> dict | None:
    """How much more each map's rotation onto the beacons (``rot``: seed -> start_rotation) is
    than its own track's onto the GPS (``tracks``: seed -> degrees, :func:`tail_track_rotation`),
    over the seeds that have both (None for fewer than 3): ``{"seeds", "track_mean", "track_std",
    "excess_mean", "excess_std", "excess_positive", "corr_map_track", "corr_track_excess"}``
    (a correlation None where one side is constant). A positive excess: the map lies clockwise of
    its track."""
    both = sorted(k for k in set(rot) & set(tracks) if rot[k]["rotation_deg"] is not None and tracks[k] is not None)
    if len(both) < 3:
        return None
    tr = np.array([tracks[k] for k in both])
    mp = np.array([rot[k]["rotation_deg"] for k in both])
    ex = mp - tr

    def corr(x, y):  # None where a side is constant (to rounding)
        flat = lambda v: np.ptp(v) <= 1e-9 * (1.0 + np.max(np.abs(v)))  # noqa: E731
        return None if flat(x) or flat(y) else float(np.corrcoef(x, y)[0, 1])

    return {
        "seeds": both,
        "track_mean": float(tr.mean()),
        "track_std": float(tr.std()),
        "excess_mean": float(ex.mean()),
        "excess_std": float(ex.std()),
        "excess_positive": int((ex > 0).sum()),
        "corr_map_track": corr(mp, tr),
        "corr_track_excess": corr(tr, ex),
    }


def start_rotations(maps: dict) -> dict:
    """``{seed: metrics.start_rotation(...)}`` of each run's final map (``maps``: :func:`final_maps`)
    against the beacons, about its first position: how much of the map's error is one rotation
    about the start."""
    return {s: start_rotation(m["landmarks"], m["true_landmarks"], m["start"]) for s, m in maps.items()}


TEST_COLUMNS = (
    "landmark_rmse_m",
    "landmarks_matched",
    "landmarks_spurious",
    "ate_last30_rmse_m",
    "ate_rmse_m",
    "nees_mean",
)


def config_runs(sweep_dirs, config_path: Path, terms: dict, seed_key: str = "train.seed", overrides=()) -> list:
    """Every ok run of the sweeps whose resolved config is ``config_path``'s (with ``overrides``)
    up to the seed:
    dicts with ``seed``, ``sweep``, ``point``, ``val`` (the ``terms`` score) and the test columns,
    one per seed (a seed found twice must agree, else SystemExit)."""
    names = [Path(d).name for d in sweep_dirs]
    same = sorted({n for n in names if names.count(n) > 1})
    if same:  # a run is known by its sweep's folder name (and point): two such folders would mix
        raise SystemExit(f"carpark_replicate: two sweep folders are named {', '.join(same)}: rename one")
    base = load_config(config_path, list(overrides))
    runs = {}
    for d in map(Path, sweep_dirs):
        rows, keys = load_points(d)
        metric = add_term_metric(rows, d, terms)
        for r in rows:
            if r.get("status") != "ok":
                continue
            over = [f"{k}={r[k]}" for k in keys if k != seed_key]
            # the overrides go on the sweep's recorded base too: they say how its runs were made
            # (a base_config.yaml written before a key existed reads as that key's default)
            cfg = load_config(
                d / "base_config.yaml",
                list(overrides)
                + over
                + [f"{seed_key}={base.train.seed}", f"output.plots={str(base.output.plots).lower()}"],
            )
            if cfg != base:
                continue
            seed = int(float(r[seed_key]))
            rec = {"seed": seed, "sweep": d.name, "point": int(r["point"]), "val": float(r[metric])}
            rec.update({c: float(r[c]) for c in TEST_COLUMNS})
            if seed in runs and abs(runs[seed]["val"] - rec["val"]) > 1e-9 * max(1.0, abs(rec["val"])):
                raise SystemExit(
                    f"carpark_replicate: seed {seed} has two different runs ({runs[seed]['sweep']} and {d.name})"
                )
            runs.setdefault(seed, rec)
    return [runs[s] for s in sorted(runs)]


def replicate(runs: list, group: int) -> list:
    """The groups of ``group`` consecutive seed values (0-2, 3-5, ... for three:
    ``scripts/studies/carpark_map.py``'s ``seed_groups``, so a failed seed moves no other group) whose
    every seed has a run, each with the run of lowest ``val``: ``[{"seeds": [...], "kept": run}, ...]``;
    an incomplete group is dropped."""
    by = {r["seed"]: r for r in runs}
    return [
        {"seeds": seeds, "kept": min((by[s] for s in seeds), key=lambda r: r["val"])}
        for seeds, missing in seed_groups(by, group)
        if not missing
    ]


def fmt_test_columns(r: dict) -> str:
    return (
        f"{r['landmark_rmse_m']:.3f} | {int(r['landmarks_matched'])} | {int(r['landmarks_spurious'])} | "
        f"{r['ate_last30_rmse_m']:.3f} | {r['ate_rmse_m']:.3f} | {r['nees_mean']:.2f}"
    )


def mean_std_text(rs: list, c: str) -> str:
    return f"{np.mean([r[c] for r in rs]):.3f} ± {np.std([r[c] for r in rs]):.3f}"


#: The few numbers of each run that :func:`start_rotations` needs, kept beside the sweep's
#: points.csv (the run folders are not committed): ``{seed: {"landmarks", "true_landmarks", "start"}}``.
MAPS_FILE = "final_maps.json"


def tail_track_rotation(traj) -> float | None:
    """The track's rotation about its first position onto the GPS over the last 30 % of the steps
    (the car park's held-out part, as ``ate_last30_rmse_m``; ``dslam.metrics.rotation_about``),
    from a ``trajectory.npz``'s arrays (steps without GPS or with a non-finite pose left out);
    None where no step is left."""
    if "true_pose" not in getattr(traj, "files", traj):
        return None
    n = len(traj["pose"])
    tail = (
        np.asarray(traj["true_pose_mask"], bool)
        & (np.arange(n) >= n - int(round(0.3 * n)))
        & np.all(np.isfinite(traj["pose"][:, :2]), axis=1)
    )
    return (
        rotation_about(traj["pose"][tail, :2], traj["true_pose"][tail, :2], traj["pose"][0, :2])["rotation_deg"]
        if tail.any()
        else None
    )


def rotation_spread(rot: dict) -> str:
    """'the rotations run from a to b deg over the N seeds (mean ± std, k of N positive: all of one
    sign, which a mean does not cancel / of either sign), leaving c-d m' for ``rot`` (seed -> :func:`start_rotations` entry; those
    without a rotation left out), '' for none."""
    rot = [r for r in rot.values() if r["rotation_deg"] is not None and np.isfinite(r["rotation_deg"])]
    if not rot:
        return ""
    deg = np.array([r["rotation_deg"] for r in rot])
    left = [r["rotated_rmse_m"] for r in rot]
    sign = "all of one sign, which a mean does not cancel" if np.all(deg > 0) or np.all(deg < 0) else "of either sign"
    return (
        f"the rotations run from {deg.min():+.2f} to {deg.max():+.2f} deg over the {len(deg)} seeds (mean "
        f"{deg.mean():+.2f} ± {deg.std():.2f}, {int((deg > 0).sum())} of {len(deg)} positive: {sign}), leaving "
        f"{min(left):.3f}-{max(left):.3f} m"
    )


def excess_text(x: dict | None, where: str) -> str:
    """A sentence of :func:`track_excess`' result (``where``: what the tracks' GPS is), '' for None."""
    if x is None:
        return ""
    corr = [
        f"{what} {x[k]:+.2f}"
        for k, what in (
            ("corr_map_track", "the map's and the track's rotations"),
            ("corr_track_excess", "the track's rotation and the excess"),
        )
        if x[k] is not None
    ]
    return (
        f"The tracks, turned about the start onto the GPS over the last 30 % of the steps ({where}; "
        f"`dslam.metrics.rotation_about`), need {x['track_mean']:+.2f} ± {x['track_std']:.2f} deg; each map "
        f"needs {x['excess_mean']:+.2f} ± {x['excess_std']:.2f} deg more than its own track "
        f"({x['excess_positive']} of {len(x['seeds'])} seeds more; a positive excess: the map lies clockwise of "
        f"its track)" + (f"; over the seeds these correlate: {', '.join(corr)}" if corr else "") + "."
    )


def final_maps(sweep: Path, runs: list[dict]) -> dict:
    """``{seed: {"landmarks": (K, 2) list, "true_landmarks": (L, 2) list, "start": (2,) list,
    "track_rotation_deg": float or None}}``: each run's final map, the beacons, its first
    position and its track's rotation onto the GPS (:func:`tail_track_rotation`), read from
    ``runs/p<point>/eval/trajectory.npz`` where the run folder is there, else from the sweep's
    :data:`MAPS_FILE` (written here, atomically, whenever a run folder gave something new, so a
    fresh clone rebuilds the same report). Seeds in neither are left out."""

    path = Path(sweep) / MAPS_FILE
    kept = json.loads(path.read_text()) if path.is_file() else {}
    out, fresh = {}, False
    for r in runs:
        f = Path(sweep) / "runs" / f"p{r['point']:05d}" / "eval" / "trajectory.npz" if r["point"] is not None else None
        if f is not None and f.is_file():
            with np.load(f) as d:
                m = {
                    "landmarks": d["landmarks"].tolist(),
                    "true_landmarks": d["true_landmarks"].tolist(),
                    "start": d["pose"][0, :2].tolist(),
                    "track_rotation_deg": tail_track_rotation(d),
                }
            fresh |= kept.get(str(r["seed"])) != m
            out[r["seed"]] = kept[str(r["seed"])] = m
        elif str(r["seed"]) in kept:
            out[r["seed"]] = kept[str(r["seed"])]
    if fresh:
        write_json(path, kept)
    return out


def fused_score(members: list[dict]) -> dict:
    """The fused map of ``members`` (:func:`final_maps` entries) scored against their beacons:
    ``landmark_rmse_m`` (None without a match), ``landmarks_matched``, ``landmarks_spurious``, ``met``."""
    rep = landmark_report(fuse_maps([m["landmarks"] for m in members])["landmarks"], members[0]["true_landmarks"])
    row = {k: rep[k] for k in ("landmark_rmse_m", "landmarks_matched", "landmarks_spurious")}
    return {**row, "met": row["landmark_rmse_m"] is not None and meets(row)}


def chance(by: dict, groups: list[list[int]]) -> tuple[float, float]:
    """For one seed of each of ``groups`` picked at random (``by``: seed -> run): the expected
    number of groups whose pick meets the target (the sum of each group's share of runs that
    meet it) and the probability that every group's does (the product of the shares)."""
    shares = [float(np.mean([meets(by[s]) for s in g])) for g in groups]
    return float(sum(shares)), float(np.prod(shares))


def fmt_rmse(x) -> str:
    """A map RMSE in metres for a report, or 'none matched' (None: no landmark within the gate)."""
    return "none matched" if x is None else f"{x:.3f} m"
