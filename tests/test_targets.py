"""scripts/targets.py: issue 4's targets read from the committed results."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import load_script

CP = {"landmark_rmse_m": 0.11, "landmarks_matched": 15, "landmarks_true": 15, "landmarks_spurious": 4,
      "ate_last30_rmse_m": 0.149, "nees_mean": 1.0, "nees_lo": 0.05, "nees_hi": 7.38, "nees_inside": True,
      "nees_last30_mean": 8.0, "nees_last30_inside": False, "nees_dof": 2}
R5 = {"ate_rmse_m": 0.49, "ate_aligned_rmse_m": 0.23, "nees_mean": 3.0, "nees_lo": 0.22, "nees_hi": 9.35,
      "nees_inside": True, "nees_dof": 3}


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
        "utias_baseline.json": {"robots": {"5": {"ate_rmse_m": base5, "ate_aligned_rmse_m": 0.3}}},
        "sim_learn/train_summary.json": {"learned_best": {"motion": {"steer": {"equiv_bias": bias},
                                                                     "speed": {"equiv_scale_error": scale}}},
                                         "config": {"sim": {"steer_bias_deg": 2.0, "speed_scale_error": 0.05}}},
        "sim_recovery.json": [{"bias_rel_err": e, "scale_rel_err": e} for e in draws],
    }
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(json.dumps(data))
    return root


def _met(tg, root):
    return [r["met"] for r in tg.rows(tg.load(root))]


def test_every_part_follows_its_threshold_and_targets_group_their_parts(tg, tmp_path):
    """Two result trees whose nine parts are each met in one and not in the other."""
    # a: map met (split) but not (map protocol: 0.2 m); last 30 % 0.149 met; r5 0.49 met, aligned
    # 0.23 not; 0.49 / 0.66 is 25.8 % below (met); car-park NEES judged on the last 30 % (not),
    # r5 inside; sim bias 5 % / scale 8 % off and every draw within 10 % (met)
    a = tg.rows(tg.load(_tree(tmp_path / "a")))
    assert [r["met"] for r in a] == [True, False, True, True, False, True, False, True, True]
    # b: a beacon missed; map protocol 0.11 m with 4 spurious; 0.151 m; r5 0.51 m, aligned 0.21;
    # 0.51 against 0.67 is 23.9 % below; car-park tail NEES inside, r5 outside; bias 15 % off
    b = _tree(tmp_path / "b", cp=dict(CP, landmarks_matched=14, ate_last30_rmse_m=0.151, nees_last30_inside=True),
              mp=dict(CP, landmark_rmse_m=0.11), r5=dict(R5, ate_rmse_m=0.51, ate_aligned_rmse_m=0.21,
                                                      nees_inside=False),
              base5=0.67, bias=2.3)
    b = tg.rows(tg.load(b))
    assert [r["met"] for r in b] == [not r["met"] for r in a]
    # the NEES rows say 'in' / 'outside' as the summary's own *_inside flag does
    assert a[6]["reached"].startswith("8.00 outside [0.05, 7.38]") and a[7]["reached"].startswith("3.00 in [0.22")
    assert b[6]["reached"].startswith("8.00 in [0.05, 7.38]") and b[7]["reached"].startswith("3.00 outside [0.22")
    assert [t["met"] for t in tg.targets(a)] == [True, True, False, False, True]
    assert [t["met"] for t in tg.targets(b)] == [True, False, False, False, False]
    c = tg.rows(tg.load(_tree(tmp_path / "c", draws=(0.05, 0.11))))
    assert not c[-1]["met"]                                       # one random draw off by 11 %
    with pytest.raises(ValueError, match="8 rows for 9"):
        tg.targets(a[:-1])


def test_a_missing_result_names_the_command_that_writes_it(tg, tmp_path):
    root = _tree(tmp_path / "m")
    (root / "utias_baseline.json").unlink()
    with pytest.raises(SystemExit, match=r"utias_baseline.json not found; it is written by `python scripts/utias_"):
        tg.load(root)


def test_the_committed_table_is_current(tg, tmp_path):
    """results/targets.md is what the script gives on the committed results now (regenerate it
    with `python scripts/targets.py` when a result changes)."""
    root = Path(__file__).resolve().parents[1] / "results"
    out = tmp_path / "t.md"
    assert tg.main(["--results", str(root), "--out", str(out)]) == 0
    assert out.read_text() == (root / "targets.md").read_text()
    data = json.loads(out.with_suffix(".json").read_text())
    assert len(data["rows"]) == 9 and len(data["targets"]) == 5
