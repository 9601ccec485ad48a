"""scripts/studies/carpark_map.py: the map protocol's pre-registered rule applied to its seed sweep."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import load_script, write_points_csv

ROW = {
    "train_best_loss": -0.5,
    "train_best_epoch": 40,
    "landmark_aligned_rmse_m": 0.03,
    "landmarks_matched": 15,
    "landmarks_spurious": 0,
    "ate_rmse_m": 0.1,
    "nees_mean": 0.5,
}


@pytest.fixture(scope="module")
def cm():
    return load_script("carpark_map")


def _main(cm, tmp_path, argv):
    """``cm.main(argv)`` with ``--recipe``, ``--prospective`` and ``--ensemble`` pointed at empty
    folders unless given, so that the repository's own results never enter a test."""
    for flag in ("--recipe", "--prospective", "--ensemble"):
        if flag not in argv:
            argv = argv + [flag, str(tmp_path / f"no{flag[2:]}")]
    return cm.main(argv)


def _points(d, maps, status=None, **over):
    """A sweep folder whose points.csv has seeds 0.. with map RMSEs ``maps``; ``over`` maps a
    seed to column overrides."""
    d.mkdir(parents=True, exist_ok=True)
    rows = [
        {
            **ROW,
            "point": s,
            "status": (status or {}).get(s, "ok"),
            "train.seed": s,
            "landmark_rmse_m": m,
            **over.get(f"s{s}", {}),
        }
        for s, m in enumerate(maps)
    ]
    write_points_csv(d / "points.csv", rows)
    return d


def test_the_config_seed_alone_decides_the_verdict(cm, tmp_path):
    """Seed 2 (the config's) is the number: under the target it is met even though the other
    seeds are over it and the mean is over it; over the target it is not met even though every
    other seed is under."""
    v = cm.verdict(cm.load_seeds(_points(tmp_path / "a", [0.5, 0.5, 0.11, 0.5])), 2)
    assert v["met"] and not v["mean_under_target"] and v["seeds_meeting"] == 1
    assert v["mean_map_m"] == pytest.approx((0.5 * 3 + 0.11) / 4)
    v = cm.verdict(cm.load_seeds(_points(tmp_path / "b", [0.05, 0.05, 0.13, 0.05])), 2)
    assert not v["met"] and v["mean_under_target"] and v["seeds_meeting"] == 3


def test_a_map_under_the_target_with_a_beacon_missed_or_too_many_spurious_is_not_met(cm, tmp_path):
    for name, over in (("missed", {"landmarks_matched": 14}), ("spurious", {"landmarks_spurious": 5})):
        v = cm.verdict(cm.load_seeds(_points(tmp_path / name, [0.1, 0.1, 0.1], s2=over)), 2)
        assert not v["met"], name
        assert v["seeds_meeting"] == 2, name
    v = cm.verdict(cm.load_seeds(_points(tmp_path / "edge", [0.1, 0.1, 0.1], s2={"landmarks_spurious": 4})), 2)
    assert v["met"]


def test_failed_points_are_left_out_and_a_missing_config_seed_is_an_error(cm, tmp_path):
    runs = cm.load_seeds(_points(tmp_path / "f", [0.1, 0.9, 0.1], status={1: "failed"}))
    assert [r["seed"] for r in runs] == [0, 2]
    with pytest.raises(SystemExit, match=r"seed 1 is not among .*\[0, 2\]"):
        cm.verdict(runs, 1)
    with pytest.raises(SystemExit, match="carpark_map_seeds.yaml"):
        cm.load_seeds(tmp_path / "nowhere")


def test_main_writes_report_json_and_figure_with_the_config_seed(cm, tmp_path):
    sweep = _points(tmp_path / "s", [0.2, 0.3, 0.1])
    out = tmp_path / "r" / "map.md"
    v = _main(
        cm,
        tmp_path,
        [
            "--sweep",
            str(sweep),
            "--out",
            str(out),
            "--recipe",
            str(tmp_path / "none"),
            "--prospective",
            str(tmp_path / "none"),
        ],
    )
    assert v["seed"] == 2 and v["met"]  # configs/carpark_map.yaml's train.seed
    text = out.read_text()
    assert "seed 2 (the config): map 0.100 m, 15/15 matched, 0 spurious: target met" in text
    seeds_table = text[: text.index("## Choosing the seed")]  # no run folders: no rotation section
    assert "| 2 (config) |" in text and seeds_table.count("\n| ") == 4  # header + 3 seeds
    assert json.loads(out.with_suffix(".json").read_text())["verdict"]["config_run"]["landmark_rmse_m"] == 0.1
    assert out.with_suffix(".png").stat().st_size > 1000


def test_the_reported_seed_is_the_configs_and_bad_rows_are_named(cm, tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("base: " + str(Path("configs/carpark_map.yaml").resolve()) + "\ntrain: {seed: 1}\n")
    sweep = _points(tmp_path / "s", [0.2, 0.11, 0.3])
    out = tmp_path / "m.md"
    v = _main(cm, tmp_path, ["--sweep", str(sweep), "--out", str(out), "--config", str(cfg)])
    assert v["seed"] == 1 and v["met"]
    assert "seed 1 (the config's) is the number" in out.read_text() and "| 1 (config) |" in out.read_text()
    assert v["std_map_m"] == pytest.approx(np.std([0.2, 0.11, 0.3]))  # population std
    _points(tmp_path / "dup", [0.1, 0.1], s1={"train.seed": 0})
    with pytest.raises(SystemExit, match=r"points.csv: line 3: seed 0 appears twice"):
        cm.load_seeds(tmp_path / "dup")
    _points(tmp_path / "empty", [0.1, 0.1], s1={"landmark_rmse_m": ""})
    with pytest.raises(SystemExit, match=r"points.csv: line 3: an empty or non-numeric value"):
        cm.load_seeds(tmp_path / "empty")


def test_the_recipe_sweep_is_reported_per_arm_with_the_config_seed_and_the_chosen_arm(cm, tmp_path):
    """main --recipe: one row per (lr, patience) arm, ordered by its mean training loss, the arm
    with the config's values marked chosen, and each arm's verdict decided by the config's seed
    (here seed 2: the chosen arm's seed 2 misses the target, the other arm's meets it)."""
    rec = tmp_path / "recipe"
    rec.mkdir()
    (rec / "sweep.yaml").write_text("params:\n  train.lr: [0.003, 0.001]\n  train.seed: [0, 1, 2]\n")
    rows = []
    for lr, maps, loss in ((0.003, [0.05, 0.05, 0.13], -0.6), (0.001, [0.5, 0.5, 0.1], -0.4)):
        rows += [
            {
                **ROW,
                "point": len(rows),
                "status": "ok",
                "train.lr": lr,
                "train.seed": s,
                "landmark_rmse_m": m,
                "train_best_loss": loss,
            }
            for s, m in enumerate(maps)
        ]
    write_points_csv(rec / "points.csv", rows)
    sweep = _points(tmp_path / "s", [0.05, 0.05, 0.13])
    out = tmp_path / "m.md"
    _main(
        cm, tmp_path, ["--sweep", str(sweep), "--out", str(out), "--recipe", str(rec)]
    )  # the config: lr 0.003, seed 2
    text = out.read_text()
    first = text.index(
        "| 0.003 **(chosen)** | -0.6000 | 0.077 ± 0.038 | 2 of 3 | seed 2: 0.130 m, 15/15, 0 spurious (not met) |"
    )
    assert first < text.index("| 0.001 | -0.4000 | 0.367 ± 0.189 | 1 of 3 | seed 2: 0.100 m, 15/15, 0 spurious (met) |")
    arms = json.loads(out.with_suffix(".json").read_text())["recipe_arms"]
    assert [a["chosen"] for a in arms] == [True, False]
    assert "earlier config" not in text  # no base_config.yaml: nothing to compare
    # a recipe sweep run before a later change of the config says so, naming the key
    (rec / "base_config.yaml").write_text(
        f"base: {Path('configs/carpark_map.yaml').resolve()}\ndata:\n  laser_time_offset_s: 0.01\n"
    )
    _main(cm, tmp_path, ["--sweep", str(sweep), "--out", str(out), "--recipe", str(rec)])
    from dslam.config import load_config

    now = load_config("configs/carpark_map.yaml").data.laser_time_offset_s
    assert f"an earlier config: `data.laser_time_offset_s` 0.01 (now {now})" in out.read_text()
    assert json.loads(out.with_suffix(".json").read_text())["recipe_config_differences"] == {
        "data.laser_time_offset_s": [0.01, now]
    }
    assert len(cm.load_seeds(rec, {"train.lr": 0.001})) == 3
    _main(cm, tmp_path, ["--sweep", str(sweep), "--out", str(out), "--recipe", str(tmp_path / "none")])
    assert "recipe sweep" not in out.read_text()


def test_gps_pick_takes_the_lowest_gps_ate_of_each_group_of_three(cm, tmp_path):
    """Groups of three consecutive seed values; the lowest whole-log GPS ATE wins whatever its map
    (the beacons take no part), a tie goes to the lower seed; a group with a seed missing (here
    seed 4 failed, and 7-8 were never run) is not picked from and says which seeds it lacks."""
    ates = {
        "s0": {"ate_rmse_m": 0.3},
        "s1": {"ate_rmse_m": 0.1},
        "s2": {"ate_rmse_m": 0.2},
        "s3": {"ate_rmse_m": 0.1},
        "s4": {"ate_rmse_m": 0.1},
        "s5": {"ate_rmse_m": 0.4},
        "s6": {"ate_rmse_m": 0.0},
        "s9": {"ate_rmse_m": 0.2},
        "s10": {"ate_rmse_m": 0.1},
        "s11": {"ate_rmse_m": 0.1},
    }
    maps = [0.01, 0.5, 0.01, 0.11, 0.01, 0.01, 0.01, 0.0, 0.0, 0.01, 0.2, 0.01]
    runs = cm.load_seeds(_points(tmp_path / "g", maps, status={4: "failed", 7: "failed", 8: "failed"}, **ates))
    picks = cm.gps_pick(runs)
    assert [(p["seeds"], p["pick"], p["met"], p["missing"]) for p in picks] == [
        ([0, 1, 2], 1, False, []),
        ([3, 4, 5], None, False, [4]),
        ([6, 7, 8], None, False, [7, 8]),
        ([9, 10, 11], 10, False, []),
    ]
    # a random pick: 2/3 of group 0-2 and 2/3 of group 9-11 meet the target
    assert cm.skill(runs)["chance_groups"] == pytest.approx(4 / 3)
    assert cm.gps_pick([]) == []


def test_main_reports_the_prospective_picks_and_refuses_seeds_seen_before(cm, tmp_path):
    sweep = _points(tmp_path / "s", [0.2, 0.3, 0.1])
    pro = tmp_path / "p"
    pro.mkdir()
    rows = [
        {**ROW, "point": i, "status": "ok", "train.seed": s, "landmark_rmse_m": m, "ate_rmse_m": a}
        for i, (s, m, a) in enumerate(((9, 0.05, 0.2), (10, 0.3, 0.1), (11, 0.02, 0.3)))
    ]
    write_points_csv(pro / "points.csv", rows)
    out = tmp_path / "m.md"
    _main(
        cm,
        tmp_path,
        ["--sweep", str(sweep), "--out", str(out), "--prospective", str(pro), "--recipe", str(tmp_path / "x")],
    )
    text = out.read_text()
    assert "| **prospective** | 9-11 | 10 | 0.100 | 0.300 | 15/15, 0 | no |" in text
    assert "prospective: the pick meets the target in 0 of 1 groups" in text
    # the pick had a 2-in-3 chance; the ATE ranks the maps backwards; seeds 0-2 have one ATE
    assert (
        "of the 3 prospective seeds 2 meet the target (map 0.123 ± 0.126 m), so a seed picked at random "
        "would meet it in 0.67 of the 1 groups on average; the Spearman rank correlation of GPS ATE and map "
        "RMSE is -1.00 over them and undefined over the seeds the rule was conceived on"
    ) in text
    assert "| conceived on (not a test) | 0-2 | 0 |" in text  # all ATEs 0.1: the lower seed
    got = json.loads(out.with_suffix(".json").read_text())["gps_pick"]
    assert got["prospective"][0]["pick"] == 10 and got["conceived"][0]["pick"] == 0
    _main(cm, tmp_path, ["--sweep", str(sweep), "--out", str(out), "--prospective", str(tmp_path / "none")])
    assert "prospective: no complete group of 3 seeds yet" in out.read_text()
    write_points_csv(pro / "points.csv", [{**rows[0], "train.seed": 2}])
    with pytest.raises(SystemExit, match=r"seeds \[2\] overlap the earlier sweeps' \[0, 1, 2\]"):
        _main(cm, tmp_path, ["--sweep", str(sweep), "--out", str(out), "--prospective", str(pro)])


def test_the_rotation_section_reads_each_runs_trajectory_and_keeps_the_maps(cm, tmp_path):
    """A run folder whose final map is the beacons turned by -1 deg about the first pose gives
    +1.00 deg and nothing left; a seed without its folder is named as having no map. The maps
    are kept in the sweep's final_maps.json, so with the run folder gone the report is the same."""
    sweep = _points(tmp_path / "s", [0.2, 0.3, 0.1])
    true = np.array([[10.0, 0.0], [0.0, 12.0], [-8.0, -3.0]])
    start = np.array([[1.0, 1.0, 0.3]])
    c, s = np.cos(np.radians(-1.0)), np.sin(np.radians(-1.0))
    est = (true - start[0, :2]) @ np.array([[c, -s], [s, c]]).T + start[0, :2]
    f = sweep / "runs" / "p00001" / "eval"
    f.mkdir(parents=True)
    np.savez(f / "trajectory.npz", landmarks=est, true_landmarks=true, pose=start)
    rot = cm.start_rotations(cm.final_maps(sweep, cm.load_seeds(sweep)))
    assert list(rot) == [1] and rot[1]["rotation_deg"] == pytest.approx(1.0, abs=1e-10)
    out = tmp_path / "m.md"
    _main(cm, tmp_path, ["--sweep", str(sweep), "--out", str(out)])
    text = out.read_text()
    assert "| 1 | 0.300 | +1.00 | 0.000 |" in text
    assert "seeds 0, 2 have no map here (neither a run folder nor final_maps.json)" in text
    import shutil

    shutil.rmtree(sweep / "runs")
    assert json.loads((sweep / "final_maps.json").read_text())["1"]["start"] == [1.0, 1.0]
    _main(cm, tmp_path, ["--sweep", str(sweep), "--out", str(out)])
    assert out.read_text() == text


def test_seed_ensembles_fuse_each_group_of_three_and_are_scored_like_a_run(cm, tmp_path):
    """Each map is the 15 beacons turned about the start by 1 deg, one way or the other, or not
    at all (about 0.17 m off: no turned seed meets the target alone). Fused, seeds 0-2 (all +1)
    are the same map (not met); the ensemble sweep's 3-5 (+1, -1, 0) cancel to millimetres (met);
    seed 6 alone is an incomplete group. The maps come from final_maps.json; seeds already run
    are refused."""
    from dslam.metrics import match_landmarks

    true = np.array([[6.0 * (i % 5) - 12.0, 8.0 * (i // 5) - 8.0] for i in range(15)])
    start = np.array([-2.0, -1.0])

    def turned(deg):
        a = np.radians(deg)
        return (true - start) @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]).T + start

    def sweep(d, turns):
        d.mkdir()
        write_points_csv(
            d / "points.csv",
            [
                {
                    **ROW,
                    "point": i,
                    "status": "ok",
                    "train.seed": seed,
                    "landmark_rmse_m": match_landmarks(turned(t), true)["rmse"],
                }
                for i, (seed, t) in enumerate(turns.items())
            ],
        )
        (d / "final_maps.json").write_text(
            json.dumps(
                {
                    str(k): {"landmarks": turned(t).tolist(), "start": start.tolist(), "true_landmarks": true.tolist()}
                    for k, t in turns.items()
                }
            )
        )
        return d

    s, e = sweep(tmp_path / "s", {0: 1.0, 1: 1.0, 2: 1.0}), sweep(tmp_path / "e", {3: 1.0, 4: -1.0, 5: 0.0, 6: 0.0})
    out = tmp_path / "m.md"
    _main(cm, tmp_path, ["--sweep", str(s), "--out", str(out), "--ensemble", str(e)])
    text, got = out.read_text(), json.loads(out.with_suffix(".json").read_text())
    alone = match_landmarks(turned(1.0), true)["rmse"]
    conceived, (pro, partial) = got["ensembles"]["conceived"], got["ensembles"]["prospective"]
    assert alone > 0.12 and [g["seeds"] for g in conceived] == [[0, 1, 2]]
    assert conceived[0]["landmark_rmse_m"] == pytest.approx(alone, abs=1e-12) and not conceived[0]["met"]
    assert pro["landmark_rmse_m"] < 0.005 and pro["met"] and pro["landmarks_spurious"] == 0
    assert partial == {
        "seeds": [6, 7, 8],
        "missing": [7, 8],
        "landmark_rmse_m": None,
        "landmarks_matched": None,
        "landmarks_spurious": None,
        "met": False,
    }
    assert f"| conceived on (not a test) | 0-2 | {conceived[0]['landmark_rmse_m']:.3f} m | 15/15, 0 | no |" in text
    assert f"| **prospective** | 3-5 | {pro['landmark_rmse_m']:.3f} m | 15/15, 0 | yes |" in text
    assert "| **prospective** | 6-8 | none: seeds 7, 8 have no map | | |" in text
    assert (
        "prospective: the fused map meets the target in 1 of 1 groups**; alone, 1 of their 3 seeds meet it, "
        "so one seed of each group picked at random would meet it in 0.33 of the 1 groups on average, and in "
        "all of them with probability 0.33"
    ) in text
    assert got["ensembles"]["prospective_skill"] == {
        "seeds": [3, 4, 5],
        "alone": 1,
        "chance_groups": pytest.approx(1 / 3),
        "chance_all_groups": pytest.approx(1 / 3),
    }
    assert got["ensembles"]["every"]["landmarks_matched"] == 15 and [r["seed"] for r in got["ensemble_runs"]] == [
        3,
        4,
        5,
        6,
    ]
    with pytest.raises(SystemExit, match=r"seeds \[0, 1, 2\] overlap the earlier sweeps' \[0, 1, 2\]"):
        _main(cm, tmp_path, ["--sweep", str(s), "--out", str(out), "--ensemble", str(s)])


def test_groups_are_fixed_by_the_seed_values_and_a_fused_map_matching_nothing_is_reported(cm, tmp_path):
    """Seed 18 missing leaves group 18-20 incomplete and moves no other group; a complete group
    whose fused map lies far from every beacon is scored 'none matched', not a crash."""
    assert cm.seed_groups({19, 20, 21, 25}) == [
        ([18, 19, 20], [18]),
        ([21, 22, 23], [22, 23]),
        ([24, 25, 26], [24, 26]),
    ]
    assert cm.seed_groups([]) == []
    true = [[0.0, 0.0], [10.0, 0.0]]
    far = {s: {"landmarks": [[50.0, 50.0]], "true_landmarks": true, "start": [0.0, 0.0]} for s in (3, 4, 5)}
    e = cm.ensembles({}, [], far, [{**ROW, "seed": s, "landmark_rmse_m": 1.0} for s in (3, 4, 5)])
    assert e["prospective"][0]["landmark_rmse_m"] is None and not e["prospective"][0]["met"]
    text = "\n".join(cm.ensemble_report(e))
    assert "| **prospective** | 3-5 | none matched | 0/15, 1 | no |" in text
    assert "fused together (not the test): none matched, 0/15, 1 spurious" in text
    # a group of runs none of which has a map is listed, not left out
    e = cm.ensembles({}, [], far, [{**ROW, "seed": s, "landmark_rmse_m": 1.0} for s in (3, 4, 5, 6)])
    assert e["prospective"][1] == {
        "seeds": [6, 7, 8],
        "missing": [6, 7, 8],
        "landmark_rmse_m": None,
        "landmarks_matched": None,
        "landmarks_spurious": None,
        "met": False,
    }


def test_the_tracks_rotation_is_read_over_the_last_30_percent_and_compared_with_the_maps(cm):
    """A track turned by -1 deg about its start over the last 30 % of the steps (the first 70 %
    elsewhere) needs +1 deg; no GPS there, no rotation. Maps needing 0.3 deg more than their
    tracks, whatever the track: an excess of +0.30, the map's rotation following the track's."""
    n = 50
    gps = np.c_[np.linspace(0.0, 20.0, n), np.linspace(0.0, 5.0, n), np.zeros(n)]
    a = np.radians(-1.0)
    track = gps.copy()
    track[:, :2] = gps[:, :2] @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]).T
    track[1:35, 0] += 3.0
    traj = {"pose": track, "true_pose": gps, "true_pose_mask": np.ones(n, bool)}
    assert cm.tail_track_rotation(traj) == pytest.approx(1.0, abs=1e-9)
    assert cm.tail_track_rotation({**traj, "true_pose_mask": np.arange(n) < 35}) is None
    assert cm.tail_track_rotation({"pose": track}) is None
    lost = track.copy()
    lost[40:] = np.nan  # a track lost in the tail: its steps left out
    assert cm.tail_track_rotation({**traj, "pose": lost}) == pytest.approx(1.0, abs=1e-9)
    tracks = {s: 0.2 * s for s in range(4)}
    rot = {s: {"rotation_deg": t + 0.3} for s, t in tracks.items()}
    x = cm.track_excess(rot, {**tracks, 9: 1.0})
    assert x["seeds"] == [0, 1, 2, 3] and x["excess_mean"] == pytest.approx(0.3) and x["excess_positive"] == 4
    assert x["corr_map_track"] == pytest.approx(1.0) and x["corr_track_excess"] is None
    assert cm.track_excess(rot, {0: 0.0, 1: None}) is None
    assert "each map needs +0.30 ± 0.00 deg more than its own track (4 of 4 seeds more" in cm.excess_text(x, "held out")
