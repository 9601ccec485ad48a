"""scripts/studies/utias_latency_scan.py: the filters against the UTIAS measurement stamps, robots 1-3."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import load_script, require_dataset

pytestmark = pytest.mark.slow  # real-data scans over many time offsets


def test_the_rule_reads_the_hand_tuned_nis_only():
    """choose(): the lowest robot-mean NIS of the hand-tuned filter, whatever the learned model's
    NIS or either ATE says."""
    sc = load_script("utias_latency_scan")
    rows = []
    for off, hand, learned, ate in ((-0.2, (1.0, 2.0), 0.1, 9.0), (0.0, (1.4, 1.4), 0.9, 0.1), (0.1, (1.3, 1.3), 5, 5)):
        for r, nis in zip((1, 2), hand):
            rows += [
                {"offset_s": off, "model": "hand-tuned", "robot": r, "nis_mean": nis, "ate_rmse_m": ate},
                {"offset_s": off, "model": "learned", "robot": r, "nis_mean": learned, "ate_rmse_m": 0.0},
            ]
    assert sc.choose(rows) == 0.1  # means 1.5, 1.4, 1.3


def test_the_scan_reproduces_its_committed_rows(tmp_path):
    """The chosen offset and 0 on robot 1, re-run: the committed rows' numbers, both models."""
    require_dataset("utias")
    sc = load_script("utias_latency_scan")
    js = json.loads(Path("results/studies/utias_latency_scan/utias_latency_scan.json").read_text())
    want = {(r["offset_s"], r["model"], r["robot"]): r for r in js["rows"]}
    assert js["chosen_offset_s"] == sc.choose(js["rows"]) == -0.28
    assert load_script("utias_select").CAM_OFFSET_S == js["chosen_offset_s"]  # the candidate runs the choice
    out = tmp_path / "scan.md"
    assert sc.main(["--offsets", "-0.28", "0", "--robots", "1", "--out", str(out)]) == 0
    got = json.loads(out.with_suffix(".json").read_text())["rows"]
    assert len(got) == 4
    for r in got:
        for k in sc.KEYS:
            # 1e-6 (NIS 1e-5): equal to the last bit here; the margin is for another CPU's rounding
            rel = 1e-5 if k.startswith("nis") else 1e-6
            assert r[k] == pytest.approx(want[r["offset_s"], r["model"], r["robot"]][k], rel=rel), (r, k)


def test_the_camera_candidate_and_its_fold_5_variant_are_the_same_run():
    """utias_select's '+cam' seed 1 and utias_cv's 'cam' variant fold 5 (seed 1) resolve to the same
    config (robots 1-3 train, 4 early-stops, the same offset); trained in two separate invocations,
    they give the same robot-5 numbers: the committed files agree with each other."""
    import numpy as np

    sel = json.loads(Path("results/studies/utias_select/utias_select.json").read_text())
    cv = json.loads(Path("results/studies/utias_cv/utias_cv_cam.json").read_text())
    assert cv["overrides"] == [f"data.camera_time_offset_s={load_script('utias_select').CAM_OFFSET_S}"]
    from dslam.config import load_config
    from dslam.learn.train import config_diff

    sm, cm = load_script("utias_select"), load_script("utias_cv")
    name = "nll0.05+fej+defer+hetero+init+cam"
    assert (
        config_diff(
            sm.run_config(1, sm.CANDIDATES[name]),
            load_config(cm.CONFIG, cm.overrides(5, 1, cv["overrides"])),
            ignore=("output.root", "name"),
        )
        == []
    )
    a = sel["runs"][name]["1"]["r5"]
    b = cv["folds"]["5"]["1"]
    for k in ("ate_rmse_m", "ate_aligned_rmse_m", "landmark_rmse_m", "nees_mean"):
        assert np.isclose(a[k], b[k], rtol=1e-9), k
