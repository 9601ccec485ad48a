"""scripts/studies/carpark_replicate.py: the config's keep-the-best-of-3-seeds procedure on groups of seeds."""

from __future__ import annotations

import json

import pytest
from conftest import load_script, write_points_csv

from dslam.config import dump_config, load_config

CONFIG = "configs/carpark_learned.yaml"
TEST = {
    "landmark_rmse_m": 0.1,
    "landmarks_matched": 15,
    "landmarks_spurious": 0,
    "ate_last30_rmse_m": 0.2,
    "ate_rmse_m": 0.3,
    "nees_mean": 0.5,
}


@pytest.fixture(scope="module")
def rep():
    return load_script("carpark_replicate")


def _sweep(d, base_overrides, seeds, vals, maps):
    """A training sweep folder over train.seed: points.csv, sweep.yaml, the base config and each
    run's train summary (validation terms at the kept epoch give ``vals``: pose = v, nll = 0)."""
    d.mkdir(parents=True)
    dump_config(load_config(CONFIG, base_overrides), d / "base_config.yaml")
    (d / "sweep.yaml").write_text("params:\n  train.seed: [" + ", ".join(map(str, seeds)) + "]\n")
    rows = []
    for i, (s, v, m) in enumerate(zip(seeds, vals, maps)):
        run = d / "runs" / f"p{i:05d}"
        run.mkdir(parents=True)
        (run / "train_summary.json").write_text(
            json.dumps(
                {"best_epoch": 2, "history": [{"val_pose": 9.0, "val_nll": 9.0}, {"val_pose": v, "val_nll": 0.0}]}
            )
        )
        rows.append(dict(TEST, point=i, status="ok", **{"train.seed": s, "landmark_rmse_m": m}))
    write_points_csv(d / "points.csv", rows)
    return d


def test_groups_keep_the_lowest_validation_and_only_the_configs_runs_count(rep, tmp_path):
    terms = {"pose": 1.0, "nll": 0.05}
    a = _sweep(tmp_path / "a", [], [0, 1, 2, 3, 4], [0.3, 0.1, 0.2, 0.5, 0.4], [0.10, 0.11, 0.12, 0.13, 0.14])
    b = _sweep(tmp_path / "b", [], [5], [0.05], [0.15])
    other = _sweep(tmp_path / "c", ["train.lr=0.01"], [6], [-1.0], [9.0])  # another config: not counted
    runs = rep.config_runs([a, b, other], CONFIG, terms)
    assert [r["seed"] for r in runs] == [0, 1, 2, 3, 4, 5]
    assert runs[5]["val"] == pytest.approx(0.05) and runs[5]["sweep"] == "b"
    groups = rep.replicate(runs, 3)
    assert [g["seeds"] for g in groups] == [[0, 1, 2], [3, 4, 5]]
    assert [g["kept"]["seed"] for g in groups] == [1, 5]
    assert groups[0]["kept"]["landmark_rmse_m"] == pytest.approx(0.11)
    assert [g["seeds"] for g in rep.replicate(runs[:5], 3)] == [[0, 1, 2]]  # a short group is dropped
    # the variant's overrides say how the runs were made: they apply to the sweep's base as well
    assert len(rep.config_runs([other], CONFIG, terms, overrides=["train.lr=0.01"])) == 1
    assert rep.config_runs([a], CONFIG, terms, overrides=["train.lr=0.01"])[0]["seed"] == 0


def test_one_seed_with_two_different_runs_is_an_error(rep, tmp_path):
    a = _sweep(tmp_path / "a", [], [0, 1], [0.3, 0.1], [0.1, 0.1])
    b = _sweep(tmp_path / "b", [], [1], [0.7], [0.1])
    with pytest.raises(SystemExit, match="seed 1 has two different runs"):
        rep.config_runs([a, b], CONFIG, {"pose": 1.0})


def test_each_groups_maps_are_fused_and_reported_beside_the_kept_runs(rep, tmp_path, monkeypatch):
    """Seeds 15-17 (seen before the ensembles were written down) and 18-20 (the test), each map the
    15 beacons turned about the start by +1, -1 or 0 deg: fused, 18-20 cancel (met) while the kept
    run, seed 18 at +1 deg, misses; 15-17, all +1 deg, stay turned. A seed without a map leaves its
    group unfused. The maps are read from the run folders and kept in final_maps.json."""
    import numpy as np

    from dslam.metrics import match_landmarks

    true = np.array([[6.0 * (i % 5) - 12.0, 8.0 * (i // 5) - 8.0] for i in range(15)])
    start = np.array([-2.0, -1.0, 0.0])

    def turned(deg):
        a = np.radians(deg)
        return (true - start[:2]) @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]).T + start[:2]

    turns = {15: 1.0, 16: 1.0, 17: 1.0, 18: 1.0, 19: -1.0, 20: 0.0, 21: 0.0, 22: 0.0, 23: 0.0}
    maps = [match_landmarks(turned(t), true)["rmse"] for t in turns.values()]
    vals = [0.2, 0.1, 0.3, 0.1, 0.2, 0.3, 0.1, 0.2, 0.3]  # keeps 16, 18 and 21
    d = _sweep(tmp_path / "s", [], list(turns), vals, maps)
    for i, t in enumerate(turns.values()):
        if i != 7:  # seed 22 has no map
            (d / "runs" / f"p{i:05d}" / "eval").mkdir()
            np.savez(
                d / "runs" / f"p{i:05d}" / "eval" / "trajectory.npz",
                landmarks=turned(t),
                true_landmarks=true,
                pose=start[None],
            )
    runs = rep.config_runs([d], CONFIG, {"pose": 1.0})
    groups = rep.replicate(runs, 3)
    (tmp_path / "ens.yaml").write_text("params:\n  train.seed: [18, 19, 20, 21, 22, 23]\n")
    monkeypatch.setattr(rep, "ENSEMBLE_SWEEP", tmp_path / "ens.yaml")
    fused = rep.fused_groups(rep.run_maps([d], runs), groups)
    assert [(f["seeds"], f["prospective"], f["kept"], f["kept_met"], f["missing"]) for f in fused] == [
        ([15, 16, 17], False, 16, False, []),
        ([18, 19, 20], True, 18, False, []),
        ([21, 22, 23], True, 21, True, [22]),
    ]
    assert fused[0]["fused"]["landmark_rmse_m"] == pytest.approx(maps[0]) and not fused[0]["fused"]["met"]
    assert fused[1]["fused"]["landmark_rmse_m"] < 0.005 and fused[1]["fused"]["met"] and fused[2]["fused"] is None
    assert json.loads((d / "final_maps.json").read_text()).keys() == {str(s) for s in turns if s != 22}
    rot = {s: {"rotation_deg": t, "rotated_rmse_m": 0.0} for s, t in turns.items() if s != 22}
    assert rep.rotation_summary(rot).endswith(
        "run from -1.00 to +1.00 deg over the 8 seeds (mean +0.38 ± 0.70, 4 of 8 positive: of either sign), leaving "
        "0.000-0.000 m."
    )
    text = "\n".join(rep.ensemble_section(fused, {r["seed"]: r for r in runs}))
    assert f"| 15, 16, 17 | seen before | {maps[0]:.3f} m | 15/15, 0 | no | 16: {maps[1]:.3f} | no |" in text
    assert "| 21, 22, 23 | **test** | no map for seeds 22 | | | 21: 0.000 | yes |" in text
    # 18-20: seed 20 (0 deg) alone meets the target, so a random pick does in 1/3 of the group
    assert (
        "- test groups: the fused map meets the target in 1 of 1, the kept run's map in 0 of 1, and a seed of "
        "each picked at random in 0.33 on average; the fused map is below the kept run's in 1 of 1"
    ) in text
    assert (
        "- groups seen before: the fused map meets the target in 0 of 1, the kept run's map in 0 of 1, and a "
        "seed of each picked at random in 0.00 on average; the fused map is below the kept run's in 0 of 1"
    ) in text
    one_sign = {s: {"rotation_deg": 0.5, "rotated_rmse_m": 0.04} for s in turns}
    assert rep.rotation_summary(one_sign).endswith(
        "(mean +0.50 ± 0.00, 9 of 9 positive: all of one sign, which a mean does not cancel), leaving 0.040-0.040 m."
    )
    # with the tracks: each map 0.2 deg more than its track, whatever the track does
    tracks = {s: 0.1 * i for i, s in enumerate(turns)}
    turned_more = {s: {"rotation_deg": t + 0.2, "rotated_rmse_m": 0.0} for s, t in tracks.items()}
    assert (
        "need +0.40 ± 0.26 deg; each map needs +0.20 ± 0.00 deg more than its own track (9 of 9 seeds more; a "
        "positive excess: the map lies clockwise of its track); over the seeds these correlate: the map's and "
        "the track's rotations +1.00."
    ) in rep.rotation_summary(turned_more, tracks)


def test_groups_are_fixed_by_the_seed_values_and_sweeps_must_have_distinct_names(rep, tmp_path):
    """Seed 4 failed: group 3-5 is incomplete and dropped, and 6-8 stays 6-8 (not 5-7). Two sweep
    folders of one name would mix their runs' folders: refused."""
    a = _sweep(tmp_path / "a", [], [0, 1, 2, 3, 5, 6, 7, 8], [0.3, 0.1, 0.2, 0.5, 0.4, 0.6, 0.2, 0.9], [0.1] * 8)
    runs = rep.config_runs([a], CONFIG, {"pose": 1.0})
    assert [(g["seeds"], g["kept"]["seed"]) for g in rep.replicate(runs, 3)] == [([0, 1, 2], 1), ([6, 7, 8], 7)]
    b = _sweep(tmp_path / "x" / "a", [], [9], [0.1], [0.1])
    with pytest.raises(SystemExit, match="two sweep folders are named a"):
        rep.config_runs([a, b], CONFIG, {"pose": 1.0})


def test_main_writes_the_groups_the_fused_maps_and_the_rotations(rep, tmp_path, monkeypatch):
    import numpy as np

    true = np.array([[6.0 * (i % 5) - 12.0, 8.0 * (i // 5) - 8.0] for i in range(15)])
    d = _sweep(tmp_path / "s", [], [0, 1, 2], [0.3, 0.1, 0.2], [0.1, 0.05, 0.2])
    # a track turned by -0.5 deg about its start: +0.5 deg onto the GPS; only the last 30 % counts,
    # so the first 70 % (here off by 5 m) takes no part
    n = 100
    gps = np.c_[np.linspace(0.0, 30.0, n), np.linspace(0.0, 10.0, n), np.zeros(n)]
    a = np.radians(-0.5)
    track = gps.copy()
    track[:, :2] = gps[:, :2] @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]).T
    track[:70, 1] += 5.0
    track[0] = gps[0]
    for i in range(3):
        (d / "runs" / f"p{i:05d}" / "eval").mkdir()
        np.savez(
            d / "runs" / f"p{i:05d}" / "eval" / "trajectory.npz",
            landmarks=true + 0.01 * i,
            true_landmarks=true,
            pose=track,
            true_pose=gps,
            true_pose_mask=np.ones(n, bool),
            t=np.arange(n) * 0.1,
        )
    monkeypatch.setattr(rep, "VARIANTS", (("v", (str(d),), ()),))
    out = tmp_path / "r.md"
    assert rep.main(["--terms", "pose=1", "--out", str(out)]) == 0
    got = json.loads(out.with_suffix(".json").read_text())["variants"][0]
    assert [g["kept"]["seed"] for g in got["groups"]] == [1]
    assert got["fused"][0]["seeds"] == [0, 1, 2] and got["fused"][0]["fused"]["landmark_rmse_m"] == pytest.approx(
        0.01 * 2**0.5
    )
    assert sorted(got["start_rotations"]) == ["0", "1", "2"]
    assert [got["track_rotations"][k] for k in "012"] == [pytest.approx(0.5, abs=1e-9)] * 3
    text = out.read_text()
    assert "(map target met in 1 of 1, last 30 % <= 0.15 m in 0 of 1). Every run (3 seeds)" in text
    assert "### The same groups' maps fused" not in text  # seeds 0-2 are not the ensembles' test
    (tmp_path / "ens.yaml").write_text("params:\n  train.seed: [0, 1, 2]\n")
    monkeypatch.setattr(rep, "ENSEMBLE_SWEEP", tmp_path / "ens.yaml")
    rep.main(["--terms", "pose=1", "--out", str(out)])
    assert "### The same groups' maps fused" in out.read_text()
    assert "need +0.50 ± 0.00 deg; each map needs -0.50 ± 0.00 deg more than its own track (0 of 3 seeds more" in text
    assert "| 1 | 0.1000 | 0.050 | 15 | 0 | 0.200 | 0.300 | 0.50 | +0.00 | +0.50 |" in text
