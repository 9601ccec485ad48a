"""scripts/studies/utias_cv.py: the learned UTIAS recipe with each Dataset1 robot as the test robot."""

from __future__ import annotations

import pytest
from conftest import load_script

from dslam.config import load_config


@pytest.fixture(scope="module")
def cv():
    return load_script("utias_cv")


def test_folds_rotate_test_and_selection_robots_and_fold_5_is_the_config(cv):
    assert cv.fold(5) == {"test": 5, "val": 4, "train": [1, 2, 3]}
    assert cv.fold(1) == {"test": 1, "val": 5, "train": [2, 3, 4]}
    assert cv.fold(3) == {"test": 3, "val": 2, "train": [1, 4, 5]}
    tests = [cv.fold(t)["test"] for t in cv.ROBOTS]
    vals = [cv.fold(t)["val"] for t in cv.ROBOTS]
    assert sorted(tests) == sorted(vals) == [1, 2, 3, 4, 5]  # each robot tests once and selects once
    with pytest.raises(ValueError, match="fold 6"):
        cv.fold(6)
    base = load_config(cv.CONFIG)
    five = load_config(cv.CONFIG, cv.overrides(5, base.train.seed)[:-1])  # all but output.plots
    assert five == base  # fold 5 is the config
    one = load_config(cv.CONFIG, cv.overrides(1, 0))
    assert one.train.train_data == tuple(f"utias/MRCLAM_Dataset1/Robot{r}" for r in (2, 3, 4))
    assert one.train.val_data == ("utias/MRCLAM_Dataset1/Robot5",) and one.train.seed == 0
    cmds = cv.commands(1, 0, cv.Path("x"))
    assert cmds[1][cmds[1].index("--data") + 1] == "utias/MRCLAM_Dataset1/Robot1"


def test_report_compares_with_the_hand_tuned_run_and_checks_fold_5(cv):
    r = {
        "ate_rmse_m": 0.4,
        "ate_aligned_rmse_m": 0.2,
        "landmark_rmse_m": 0.3,
        "landmarks_matched": 15,
        "nees_mean": 3.0,
        "nees_inside": True,
    }
    baseline = {"robots": {str(t): {"ate_rmse_m": 0.8} for t in cv.ROBOTS}}
    results = {(t, 2): dict(r, ate_rmse_m=0.4 + 0.1 * t) for t in cv.ROBOTS}
    good = {"seed": 2, "summary": {"ate_rmse_m": 0.9, "ate_aligned_rmse_m": 0.2}}
    lines, data = cv.report(results, baseline, good, [2], "cmd")
    text = "\n".join(lines)
    assert "| 5 | 4 | 1, 2, 3 | 2 | 0.900 | 0.200 | 0.800 | +12 % |" in text
    assert "| 1 | 5 | 2, 3, 4 | 2 | 0.500 | 0.200 | 0.800 | -38 % |" in text
    assert "ATE 0.700 ± 0.141 m" in text and "1 of 5 at or under 0.5 m" in text
    assert data["check"]["ok"] and "the same run" in text
    bad = {"seed": 2, "summary": {"ate_rmse_m": 0.91, "ate_aligned_rmse_m": 0.2}}
    lines, data = cv.report(results, baseline, bad, [2], "cmd")
    assert not data["check"]["ok"] and "MISMATCH" in "\n".join(lines)
    del results[(3, 2)]
    lines, _ = cv.report(results, baseline, good, [2], "cmd")
    assert any(line.startswith("| 3 | 2 |") and "failed" in line for line in lines)


def test_run_pool_returns_results_in_job_order_and_logs_each_job(cv):
    sel = cv.sel
    said = []
    got = sel.run_pool(list(range(6)), 2, lambda job, cpu: job % 3 != 1, lambda job: f"job {job}", say=said.append)
    assert got == [True, False, True, True, False, True]
    assert sum("start on CPU" in m for m in said) == 6 and sum("FAILED" in m for m in said) == 2
    one = []
    sel.run_pool([0], 1, lambda job, cpu: one.append(cpu) or True, str, say=lambda m: None)
    assert one == [None]  # one thread: not pinned


def test_a_variant_runs_every_fold_with_its_overrides_and_is_shown_beside_the_recipe(cv):
    extra = ("data.camera_time_offset_s=-0.28",)
    ov = cv.overrides(5, 1, extra)
    assert ov[-1] == "output.plots=false" and ov[:-1] == cv.overrides(5, 1)[:-1] + list(extra)
    assert load_config(cv.CONFIG, ov).data.camera_time_offset_s == -0.28
    cmds = cv.commands(2, 1, cv.Path("x"), extra)
    assert all("data.camera_time_offset_s=-0.28" in c for c in cmds)
    r = {
        "ate_rmse_m": 0.4,
        "ate_aligned_rmse_m": 0.2,
        "landmark_rmse_m": 0.3,
        "landmarks_matched": 15,
        "nees_mean": 3.0,
        "nees_inside": True,
    }
    baseline = {"robots": {str(t): {"ate_rmse_m": 0.8} for t in cv.ROBOTS}}
    results = {(t, 1): dict(r, ate_rmse_m=0.4 + 0.1 * t) for t in cv.ROBOTS}
    recipe = {(t, 1): dict(r, ate_rmse_m=0.6, ate_aligned_rmse_m=0.25, nees_mean=7.0) for t in (1, 2, 3, 4)}
    lines, data = cv.report(results, baseline, None, [1], "cmd", extra, recipe)
    text = "\n".join(lines)
    assert "(a variant)" in text and "with `data.camera_time_offset_s=-0.28` on top" in text
    assert "fold 5 is not the config here" in text and "Fold 5 is the config." not in text
    assert (
        "| 1 | 5 | 2, 3, 4 | 1 | 0.500 | 0.200 | 0.800 | -38 % | 0.300 | 15/15 | 3.0 (yes) | 0.600 / 0.250 | 7.0 |"
        in text
    )
    assert any(line.startswith("| 5 | 4 |") and line.endswith(" – | – |") for line in lines)  # no recipe fold 5
    assert "lower ATE in 1 of 4; mean 0.650 m against 0.600 m" in text  # 0.5 < 0.6 only
    assert data["check"] is None and data["overrides"] == list(extra) and "the same run" not in text
    # the recipe's own report has none of it
    plain = "\n".join(cv.report(results, baseline, None, [1], "cmd")[0])
    assert "recipe ATE" not in plain and "Fold 5 is the config." in plain


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--set", "data.camera_time_offset_s=-0.28"], "--set and --tag go together"),
        (["--tag", "cam"], "--set and --tag go together"),
        (["--set", "data.camera_time_offset_s=-0.28", "--tag", "a/b"], "--set and --tag go together"),
        (["--set", "train.val_data=[utias/MRCLAM_Dataset1/Robot5]", "--tag", "v"], "changes train.val_data: the folds"),
        (
            ["--set", "train={val_data: [utias/MRCLAM_Dataset1/Robot5]}", "--tag", "v"],
            "changes train.val_data: the folds",
        ),
        (["--set", "train={seed: 0}", "--tag", "v"], "changes train.seed: the folds"),
        (["--set", "data.no_such_key=1", "--tag", "v"], "no_such_key"),
    ],
)
def test_a_variant_needs_a_name_and_may_not_move_the_folds(cv, argv, says, capsys):
    with pytest.raises(SystemExit):
        cv.main(argv)
    assert says in capsys.readouterr().err
