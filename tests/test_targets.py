"""scripts/targets.py: issue 4's targets read from the committed results."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import load_script

CP = {"landmark_rmse_m": 0.11, "landmarks_matched": 15, "landmarks_spurious": 4, "ate_last30_rmse_m": 0.149,
      "nees_mean": 1.0, "nees_lo": 0.05, "nees_hi": 7.38, "nees_inside": True, "nees_last30_mean": 8.0,
      "nees_last30_inside": False}
R5 = {"ate_rmse_m": 0.49, "ate_aligned_rmse_m": 0.23, "nees_mean": 3.0, "nees_lo": 0.22, "nees_hi": 9.35,
      "nees_inside": True}


@pytest.fixture(scope="module")
def tg():
    return load_script("targets")


def _tree(root: Path, cp=CP, mp=None, r5=R5, base5=0.66, bias=2.1, scale=0.054, draws=(0.05, 0.09)):
    files = {
        "carpark_learned/eval_carpark/summary.json": cp,
        "carpark_map/eval_carpark/summary.json": mp or dict(CP, landmark_rmse_m=0.2),
        "carpark_replicate.json": {"variants": [{"groups": [
            {"kept": {"landmark_rmse_m": 0.1, "ate_last30_rmse_m": 0.14}},
            {"kept": {"landmark_rmse_m": 0.2, "ate_last30_rmse_m": 0.2}}]}]},
        "carpark_map.json": {"verdict": {"mean_map_m": 0.3, "std_map_m": 0.2}},
        "utias_learned/eval_utias_MRCLAM_Dataset1_Robot5/summary.json": r5,
        "utias_baseline.json": {"robots": {"5": {"ate_rmse_m": base5}}},
        "sim_learn/train_summary.json": {"learned_best": {"motion": {"steer": {"equiv_bias": bias},
                                                                     "speed": {"equiv_scale_error": scale}}}},
        "sim_recovery.json": [{"bias_rel_err": e, "scale_rel_err": e} for e in draws],
    }
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(json.dumps(data))
    return root


def _met(tg, root):
    return [r["met"] for r in tg.rows(tg.load(root))]


def test_each_target_is_met_exactly_at_its_threshold_side(tg, tmp_path):
    # map met (split), not (map protocol); last 30 % met; r5 0.49 met, aligned 0.23 not; 0.49 / 0.66
    # is 25.8 % below (met); car-park NEES judged on the last 30 % (8.0: not), r5 inside; sim 5 % / 8 %
    assert _met(tg, _tree(tmp_path / "a")) == [True, False, True, True, False, True, False, True, True]
    # one beacon missed, 5 spurious, 0.151 m; 24 % below; a draw at 11 %; bias off by 15 %
    b = _tree(tmp_path / "b", cp=dict(CP, landmarks_matched=14, ate_last30_rmse_m=0.151, nees_last30_inside=True),
              mp=dict(CP, landmarks_spurious=5), base5=0.49 / 0.76, bias=2.3, draws=(0.05, 0.11))
    assert _met(tg, b) == [False, False, False, True, False, False, True, True, False]


def test_a_missing_result_names_the_command_that_writes_it(tg, tmp_path):
    root = _tree(tmp_path / "c")
    (root / "utias_baseline.json").unlink()
    with pytest.raises(SystemExit, match=r"utias_baseline.json not found; it is written by `python scripts/utias_"):
        tg.load(root)


def test_the_committed_results_hold_every_field_the_table_reads(tg, tmp_path):
    """The committed summaries (regenerated when summary.json gains a field) answer every row."""
    out = tmp_path / "t.md"
    assert tg.main(["--out", str(out)]) == 0
    rows = json.loads(out.with_suffix(".json").read_text())["rows"]
    assert len(rows) == 9 and all(isinstance(r["met"], bool) for r in rows)
