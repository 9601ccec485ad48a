"""scripts/studies/targets.py: issue 4's targets read from the committed results."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import load_script

CP = {
    "landmark_rmse_m": 0.11,
    "landmarks_matched": 15,
    "landmarks_true": 15,
    "landmarks_spurious": 4,
    "ate_last30_rmse_m": 0.149,
    "nees_mean": 1.0,
    "nees_lo": 0.05,
    "nees_hi": 7.38,
    "nees_inside": True,
    "nees_last30_mean": 8.0,
    "nees_last30_inside": False,
    "nees_dof": 2,
}
R5 = {
    "ate_rmse_m": 0.49,
    "ate_aligned_rmse_m": 0.23,
    "nees_mean": 3.0,
    "nees_lo": 0.22,
    "nees_hi": 9.35,
    "nees_inside": True,
    "nees_dof": 3,
}


@pytest.fixture(scope="module")
def tg():
    return load_script("targets")


def _tree(
    root: Path, cp=CP, mp=None, r5=R5, base5=0.66, bias=2.1, scale=0.054, draws=(0.05, 0.09), map_seeds=(0, 1, 2, 3)
):
    files = {
        "carpark_learned/eval_carpark/summary.json": cp,
        "carpark_map/eval_carpark/summary.json": mp or dict(CP, landmark_rmse_m=0.2),
        "studies/carpark_replicate/carpark_replicate.json": {
            "variants": [
                {
                    "groups": [
                        {"kept": {"landmark_rmse_m": 0.1, "ate_last30_rmse_m": 0.14}},
                        {"kept": {"landmark_rmse_m": 0.2, "ate_last30_rmse_m": 0.2}},
                    ]
                }
            ]
        },
        "studies/carpark_map/carpark_map.json": {
            "verdict": {"mean_map_m": 0.3, "std_map_m": 0.2},
            "runs": [{"seed": k} for k in map_seeds],
        },
        "utias_learned/eval_utias_MRCLAM_Dataset1_Robot5/summary.json": r5,
        "studies/utias_baseline/utias_baseline.json": {
            "robots": {"5": {"ate_rmse_m": base5, "ate_aligned_rmse_m": 0.3}}
        },
        "sim_learn/train_summary.json": {
            "learned_best": {"motion": {"steer": {"equiv_bias": bias}, "speed": {"equiv_scale_error": scale}}},
            "config": {"sim": {"steer_bias_deg": 2.0, "speed_scale_error": 0.05}},
        },
        "studies/sim_recovery/sim_recovery.json": [
            {"bias_rel_err": e, "scale_rel_err": e} if np.isscalar(e) else {"bias_rel_err": e[0], "scale_rel_err": e[1]}
            for e in draws
        ],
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
    b = _tree(
        tmp_path / "b",
        cp=dict(CP, landmarks_matched=14, ate_last30_rmse_m=0.151, nees_last30_inside=True),
        mp=dict(CP, landmark_rmse_m=0.11),
        r5=dict(R5, ate_rmse_m=0.51, ate_aligned_rmse_m=0.21, nees_inside=False),
        base5=0.67,
        bias=2.3,
    )
    b = tg.rows(tg.load(b))
    assert [r["met"] for r in b] == [not r["met"] for r in a]
    # the NEES rows say 'in' / 'outside' as the summary's own *_inside flag does
    assert a[6]["reached"].startswith("8.00 outside [0.05, 7.38]") and a[7]["reached"].startswith("3.00 in [0.22")
    assert b[6]["reached"].startswith("8.00 in [0.05, 7.38]") and b[7]["reached"].startswith("3.00 outside [0.22")
    # counts come from the files, not from the text: 2 groups, the map sweep's seeds, 15 beacons
    assert "over 2 groups of seeds" in a[0]["reached"] and "seeds 0-3:" in a[1]["reached"]
    assert a[0]["reached"].startswith("0.110 m, 15/15, 4 spurious")
    d = tg.rows(tg.load(_tree(tmp_path / "d", map_seeds=(1, 4, 6))))
    assert "seeds 1, 4, 6:" in d[1]["reached"]
    # a NEES far from the dof says which way it leans (8 / 2: overconfident; 0.53 / 2: conservative)
    assert "overconfident" in a[6]["reached"] and "conservative" not in a[7]["reached"]
    f = tg.rows(tg.load(_tree(tmp_path / "f", cp=dict(CP, nees_last30_mean=0.53, nees_last30_inside=True))))
    assert "conservative" in f[6]["reached"]
    assert [t["met"] for t in tg.targets(a)] == [True, True, False, False, True]
    # a: the split map (0.11 m) and the tail (0.149 m) are met by the committed run, while the
    # procedure's two groups meet each in one: the headline says so; a target not met says NOT met
    ta = tg.targets(a)
    assert ta[0]["procedure"] == {"met": 1, "of": 2} and ta[1]["procedure"] == {"met": 1, "of": 2}
    assert tg._verdict(ta[0]).startswith("met by the committed run") and "1 of 2 groups" in tg._verdict(ta[0])
    assert tg._verdict(ta[2]) == "NOT met" and tg._verdict(ta[4]) == "met"
    assert [t["met"] for t in tg.targets(b)] == [True, False, False, False, False]
    c = tg.rows(tg.load(_tree(tmp_path / "c", draws=(0.05, 0.11))))
    assert not c[-1]["met"]  # one random draw off by 11 %
    e = tg.rows(tg.load(_tree(tmp_path / "e", draws=())))
    assert not e[-1]["met"]  # no random draws: not shown, not met
    # each condition of a row fails it on its own (a only changed in that one number)
    g = tg.rows(tg.load(_tree(tmp_path / "g", cp=dict(CP, landmarks_spurious=5))))
    assert [r["met"] for r in g] == [False] + [r["met"] for r in a[1:]]  # 5 spurious landmarks
    h = tg.rows(tg.load(_tree(tmp_path / "h", scale=0.056)))
    assert not h[-1]["met"] and [r["met"] for r in h[:-1]] == [r["met"] for r in a[:-1]]  # scale 12 % off
    i = tg.rows(tg.load(_tree(tmp_path / "i", draws=(0.05, (0.05, 0.11)))))
    assert not i[-1]["met"]  # a draw's scale off by 11 %, its bias 5 %
    with pytest.raises(ValueError, match="8 rows for 9"):
        tg.targets(a[:-1])


def test_a_missing_result_names_the_command_that_writes_it(tg, tmp_path):
    root = _tree(tmp_path / "m")
    (root / "studies/utias_baseline/utias_baseline.json").unlink()
    with pytest.raises(
        SystemExit, match=r"utias_baseline.json not found; it is written by `python scripts/studies/utias_"
    ):
        tg.load(root)


def test_the_committed_table_is_current(tg, tmp_path):
    """results/studies/targets/targets.md is what the script gives on the committed results now (regenerate it
    with `python scripts/studies/targets.py` when a result changes)."""
    root = Path(__file__).resolve().parents[2] / "results"
    out = tmp_path / "t.md"
    assert tg.main(["--results", str(root), "--out", str(out)]) == 0
    assert out.read_text() == (root / "studies" / "targets" / "targets.md").read_text()
    data = json.loads(out.with_suffix(".json").read_text())
    assert len(data["rows"]) == 9 and len(data["targets"]) == 5


@pytest.mark.slow
def test_the_learned_bias_it_reads_is_the_committed_sim_checkpoints(tmp_path):
    """targets.py reads the simulator recovery from results/sim_learn/train_summary.json; the
    committed checkpoint beside it, evaluated now, reports the same learned bias and scale."""
    from dslam.config import load_config
    from dslam.learn.train import evaluate

    want = json.loads(Path("results/sim_learn/train_summary.json").read_text())["learned_best"]["motion"]
    got = evaluate(
        load_config("configs/sim_learn.yaml", ["output.plots=false"]),
        "results/sim_learn/checkpoint.eqx",
        out_dir=tmp_path,
        log=lambda m: None,
    )["learned"]["motion"]
    for part, key in (("steer", "equiv_bias"), ("speed", "equiv_scale_error")):
        assert got[part][key] == pytest.approx(want[part][key], rel=1e-9), (part, key)


@pytest.mark.slow
def test_the_hand_tuned_robot5_baseline_it_reads_is_reproduced(tmp_path):
    """targets.py's '-64 %' divides by results/studies/utias_baseline/utias_baseline.json's robot 5: re-run now, the
    hand-tuned config gives that summary (every number but the timings, to 1e-6; NEES / NIS 1e-5)."""
    from conftest import require_dataset

    require_dataset("utias")
    out = tmp_path / "utias_baseline.md"
    assert load_script("utias_baseline").main(["--robots", "5", "--out", str(out)]) == 0
    got = json.loads(out.with_suffix(".json").read_text())["robots"]["5"]
    want = json.loads(Path("results/studies/utias_baseline/utias_baseline.json").read_text())["robots"]["5"]
    for k, v in want.items():
        if k in ("runtime_s", "compile_s", "steps_per_s") or isinstance(v, str) or v is None:
            continue
        rel = 1e-5 if k.startswith(("nees", "nis")) else 1e-6  # another CPU's rounding, as in test_real_runs
        assert got[k] == (v if isinstance(v, (bool, int)) else pytest.approx(v, rel=rel, abs=1e-12)), k


def test_the_utias_note_names_the_candidates_robot_4_refused_that_robot_5_would_pass(tg):
    """utias_note: a candidate other than the selection whose mean robot-5 ATE is <= 0.50 m is named
    with its robot-4 and robot-5 means (not counted); one over 0.50 m and the selection are not."""
    run = lambda a4, a5, e5: {"r4": {"ate_rmse_m": a4}, "r5": {"ate_rmse_m": a5, "nees_mean": e5}}  # noqa: E731
    sel = {
        "selected": "A",
        "score_robot4_mean_ate": {"A": 0.165, "B": 0.205, "C": 0.3},
        "runs": {
            "A": {"0": run(0.165, 0.45, 40.0)},
            "B": {"0": run(0.2, 0.47, 9.0), "1": run(0.21, 0.49, 11.0)},
            "C": {"0": run(0.3, 0.51, 5.0)},
        },
        "robot4_robot5_rank_correlation": {"candidates": 3, "ate": 0.27},
    }
    note = tg.utias_note(sel)
    assert "over 3 candidates the rank correlation of their robot-4 and robot-5 mean ATE is +0.27" in note
    assert (
        "B (robot 4 0.205 m against the selection's 0.165 m) reads robot 5 0.480 m (NEES 10.0, outside "
        "[0.22, 9.35]) over its 2 seeds" in note
    )
    assert "C (" not in note and "A (" not in note
    assert "Not chosen" not in tg.utias_note(dict(sel, runs={"A": sel["runs"]["A"]}))
    # missing numbers are skipped: no NEES, no selection score, an unfinished run
    b = {"0": {"r4": {"ate_rmse_m": 0.2}, "r5": {"ate_rmse_m": 0.4, "nees_mean": None}}, "1": None}
    note = tg.utias_note({"selected": None, "runs": {"B": b}})
    assert "B (robot 4 0.200 m) reads robot 5 0.400 m over its 1 seed." in note and "NEES" not in note


def test_the_map_protocol_row_lists_the_later_seeds_and_the_fused_maps(tg, tmp_path):
    """Seeds run after the config's (the GPS pick's, then the ensembles') are summarised after
    seeds 0-3, and the ensembles' prospective groups are given with how many meet the target;
    the row's verdict stays the config seed's (0.2 m: not met)."""
    root = _tree(tmp_path / "a")
    f = root / "studies/carpark_map/carpark_map.json"
    d = json.loads(f.read_text())
    d["prospective_runs"] = [{"seed": 9, "landmark_rmse_m": 0.1}, {"seed": 10, "landmark_rmse_m": 0.3}]
    d["ensemble_runs"] = [{"seed": 11 + k, "landmark_rmse_m": 0.05} for k in range(6)]
    d["ensembles"] = {
        "prospective": [
            {"seeds": [11, 12, 13], "missing": [], "landmark_rmse_m": 0.05, "met": True},
            {"seeds": [14, 15, 16], "missing": [], "landmark_rmse_m": 0.13, "met": False},
            {"seeds": [20, 21, 22], "missing": [], "landmark_rmse_m": None, "met": False},
            {"seeds": [17, 18, 19], "missing": [18, 19], "landmark_rmse_m": None, "met": False},
        ]
    }
    f.write_text(json.dumps(d))
    row = tg.rows(tg.load(root))[1]
    assert row["met"] is False
    assert row["reached"].endswith(
        "seeds 0-3: 0.300 ± 0.200 m; seeds 9-16, run later: 0.087 ± 0.082 m; 3 seeds' maps fused (a procedure "
        "of its own, tested on seeds 11, 12, 13, 14, 15, 16, 20, 21, 22; not this row's verdict): 0.050 m / 0.130 m / none matched, "
        "1 of 3 groups meet it"
    )


def test_the_split_row_gives_the_fused_test_groups_and_not_the_ones_seen_before(tg, tmp_path):
    root = _tree(tmp_path / "a")
    f = root / "studies/carpark_replicate/carpark_replicate.json"
    d = json.loads(f.read_text())
    d["variants"][0]["fused"] = [
        {"seeds": [0, 1, 2], "prospective": False, "missing": [], "fused": {"landmark_rmse_m": 0.01, "met": True}},
        {"seeds": [18, 19, 20], "prospective": True, "missing": [], "fused": {"landmark_rmse_m": 0.2, "met": False}},
        {"seeds": [21, 22, 23], "prospective": True, "missing": [22], "fused": None},
    ]
    f.write_text(json.dumps(d))
    row = tg.rows(tg.load(root))[0]
    assert row["reached"].endswith(
        "the procedure over 2 groups of seeds: 0.150 ± 0.050 m; 3 seeds' maps fused (a "
        "procedure of its own, tested on seeds 18-20; not this row's verdict): "
        "0.200 m, 0 of 1 groups meet it"
    )
