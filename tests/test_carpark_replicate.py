"""scripts/carpark_replicate.py: the config's keep-the-best-of-3-seeds procedure on groups of seeds."""

from __future__ import annotations

import json

import pytest
from conftest import load_script, write_points_csv

from dslam.config import dump_config, load_config

CONFIG = "configs/carpark_learned.yaml"
TEST = {"landmark_rmse_m": 0.1, "landmarks_matched": 15, "landmarks_spurious": 0, "ate_last30_rmse_m": 0.2,
        "ate_rmse_m": 0.3, "nees_mean": 0.5}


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
        (run / "train_summary.json").write_text(json.dumps(
            {"best_epoch": 2, "history": [{"val_pose": 9.0, "val_nll": 9.0}, {"val_pose": v, "val_nll": 0.0}]}))
        rows.append(dict(TEST, point=i, status="ok", **{"train.seed": s, "landmark_rmse_m": m}))
    write_points_csv(d / "points.csv", rows)
    return d


def test_groups_keep_the_lowest_validation_and_only_the_configs_runs_count(rep, tmp_path):
    terms = {"pose": 1.0, "nll": 0.05}
    a = _sweep(tmp_path / "a", [], [0, 1, 2, 3, 4], [0.3, 0.1, 0.2, 0.5, 0.4], [0.10, 0.11, 0.12, 0.13, 0.14])
    b = _sweep(tmp_path / "b", [], [5], [0.05], [0.15])
    other = _sweep(tmp_path / "c", ["train.lr=0.01"], [6], [-1.0], [9.0])   # another config: not counted
    runs = rep.config_runs([a, b, other], CONFIG, terms)
    assert [r["seed"] for r in runs] == [0, 1, 2, 3, 4, 5]
    assert runs[5]["val"] == pytest.approx(0.05) and runs[5]["sweep"] == "b"
    groups = rep.replicate(runs, 3)
    assert [g["seeds"] for g in groups] == [[0, 1, 2], [3, 4, 5]]
    assert [g["kept"]["seed"] for g in groups] == [1, 5]
    assert groups[0]["kept"]["landmark_rmse_m"] == pytest.approx(0.11)
    assert [g["seeds"] for g in rep.replicate(runs[:5], 3)] == [[0, 1, 2]]          # a short group is dropped
    # the variant's overrides say how the runs were made: they apply to the sweep's base as well
    assert len(rep.config_runs([other], CONFIG, terms, overrides=["train.lr=0.01"])) == 1
    assert rep.config_runs([a], CONFIG, terms, overrides=["train.lr=0.01"])[0]["seed"] == 0


def test_one_seed_with_two_different_runs_is_an_error(rep, tmp_path):
    a = _sweep(tmp_path / "a", [], [0, 1], [0.3, 0.1], [0.1, 0.1])
    b = _sweep(tmp_path / "b", [], [1], [0.7], [0.1])
    with pytest.raises(SystemExit, match="seed 1 has two different runs"):
        rep.config_runs([a, b], CONFIG, {"pose": 1.0})
