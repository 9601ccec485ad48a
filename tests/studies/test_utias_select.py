"""scripts/studies/utias_select.py: the selection uses robot 4 only; the report shows every run."""

from __future__ import annotations

import json

import pytest
from conftest import load_script


@pytest.fixture(scope="module")
def sel():
    return load_script("utias_select")


def _run(r4, r5):
    s = lambda ate: {
        "ate_rmse_m": ate,
        "ate_aligned_rmse_m": ate / 2,
        "landmark_rmse_m": 0.5,  # noqa: E731
        "landmarks_matched": 15,
        "landmarks_spurious": 0,
        "nees_mean": 3.0,
        "nees_inside": True,
    }
    return {"r4": s(r4), "r5": s(r5)}


def test_selection_uses_robot4_only_and_reports_every_run(sel, tmp_path):
    # "nll0.5" is better on robot 5, "nll0.05" on robot 4: robot 4 decides, robot 5 is only shown
    results = {
        "nll0.05": {0: _run(0.30, 2.0), 1: _run(0.20, 1.9), 2: _run(0.25, 1.8)},
        "nll0.5": {0: _run(0.40, 0.3), 1: _run(0.35, 0.2), 2: None},
    }
    best, seed = sel.write_report(tmp_path, results, [0, 1, 2], "python scripts/studies/utias_select.py")
    assert (best, seed) == ("nll0.05", 1)
    md = (tmp_path / "utias_select.md").read_text()
    assert "nll0.05 **(selected)**" in md and "not run (failed twice)" in md and "| 2/3 |" in md
    assert "0.250 ± 0.041" in md  # robot-4 mean ± std of the selected candidate
    js = json.loads((tmp_path / "utias_select.json").read_text())
    assert js["selected"] == "nll0.05" and js["selected_seed"] == 1
    assert set(js["runs"]["nll0.5"]) == {"0", "1"}


def test_run_commands_train_then_evaluate_robots_4_and_5_with_the_same_overrides(sel, tmp_path):
    cmds = sel.run_commands("nll0.5", 2, ["loss.nll=0.5"], tmp_path)
    assert [c[3] for c in cmds] == ["train", "eval", "eval"]
    for c in cmds:
        i = [k for k, a in enumerate(c) if a == "--set"]
        assert [c[k + 1] for k in i] == ["loss.nll=0.5", "train.seed=2", "output.plots=false"]
    assert cmds[1][cmds[1].index("--data") + 1] == sel.SELECT and cmds[2][cmds[2].index("--data") + 1] == sel.TEST
    assert all(n in sel.CANDIDATES for n in ("nll0.05", "nll0.05+val_windows", "no_range_bearing"))


def test_a_finished_run_is_reused_only_with_the_candidates_config(sel, tmp_path):
    from dslam.config import dump_config, load_config

    run = tmp_path / "run"
    run.mkdir()
    dump_config(load_config(sel.CONFIG, ["loss.nll=0.5", "train.seed=2", "output.plots=false"]), run / "config.yaml")
    assert sel.stale_config(run, 2, ["loss.nll=0.5"]) == []
    assert sel.stale_config(run, 2, ["loss.nll=0.5", "filter.fej=false"]) == ["filter.fej"]
    assert sel.stale_config(run, 1, ["loss.nll=0.5"]) == ["train.seed"]


@pytest.mark.slow
def test_utias_adapt_script_trains_without_truth_and_reports(tmp_path):
    """scripts/studies/utias_adapt.py on a 120 s cut of robot 4, one epoch for each of the two extreme
    variants (everything adapts; the motion correction only): its 'not adapted' row is the
    committed model's own evaluation, every variant run trains on the innovation NLL alone
    (the supervised terms weigh 0), the others are not run, and the decision line is written."""
    from conftest import require_dataset

    from dslam.config import load_config
    from dslam.learn.train import evaluate

    require_dataset("utias")
    mod = load_script("utias_adapt")
    out = tmp_path / "adapt.md"
    sets = ["data.max_time_s=120", "output.plots=false"]
    ran = [0, len(mod.VARIANTS) - 1]
    assert (
        mod.main(
            [
                "--epochs",
                "1",
                "--work",
                str(tmp_path / "w"),
                "--out",
                str(out),
                "--variants",
                *map(str, ran),
                *[x for s in sets for x in ("--set", s)],
            ]
        )
        == 0
    )
    md = out.read_text()
    want = evaluate(
        load_config("configs/utias_learned.yaml", sets),
        "results/utias_learned/checkpoint.eqx",
        spec="utias/MRCLAM_Dataset1/Robot4",
        out_dir=tmp_path / "e",
        log=lambda m: None,
    )
    assert f"| not adapted (the committed checkpoint) | – | – | {want['ate_rmse_m']:.3f} |" in md
    for i, (label, _) in enumerate(mod.VARIANTS):
        run = mod.run_dir(tmp_path / "w", label)
        if i not in ran:
            assert f"| {label} |" not in md and not run.exists()
            continue
        assert f"| {label} |" in md
        hist = json.loads((run / "train_summary.json").read_text())["history"]
        assert len(hist) == 1 and hist[0]["train_innovation_nll"] < 0
        terms = {k for k in hist[0] if k.startswith("train_") and k != "train_loss"}
        assert terms == {"train_innovation_nll"}, terms  # no supervised term
    assert "Decision rule:" in md and "--set data.max_time_s=120" in md and f"--variants 0 {ran[1]}" in md


def test_report_keeps_the_candidates_not_run_this_time(sel, tmp_path):
    """collect(): a run of a few --candidates reports every other candidate's finished runs
    too (made with its current config), and leaves out candidates with none."""
    from dslam.config import dump_config, load_config

    def fake_run(name, seed, ate4):
        d = tmp_path / "utias_select" / name / f"seed{seed}"
        for r, ate in ((4, ate4), (5, 1.0)):
            (d / f"eval{r}").mkdir(parents=True)
            (d / f"eval{r}" / "summary.json").write_text(json.dumps({"ate_rmse_m": ate}))
        dump_config(
            load_config(sel.CONFIG, sel.CANDIDATES[name] + [f"train.seed={seed}", "output.plots=false"]),
            d / "config.yaml",
        )
        return d

    fake_run("nll0.05", 0, 0.2)
    fake_run("nll0.05", 1, 0.3)
    stale = fake_run("nll0.5", 0, 0.1)
    dump_config(
        load_config(sel.CONFIG, ["train.seed=0", "output.plots=false", "loss.nll=0.7"]), stale / "config.yaml"
    )  # made with another config
    fake_run("nll1", 0, 0.4)
    res = sel.collect(tmp_path, [0, 1], {("nll1", 0): True, ("nll1", 1): False})
    assert set(res) == {"nll0.05", "nll1"}
    assert res["nll0.05"][1]["r4"]["ate_rmse_m"] == 0.3 and res["nll1"][1] is None


def test_a_fresh_clone_reports_the_committed_runs_made_with_the_same_config(sel, tmp_path):
    """collect(): the run folders are not committed. A run without one comes from the earlier
    utias_select.json only if the config stored there for its candidate is the one it asks for
    now; a run folder that exists (finished or not) is never overridden by the json; every
    committed run left out is logged with its reason."""
    from dslam.config.loader import config_to_dict

    cfg = lambda n: config_to_dict(sel.run_config(0, sel.CANDIDATES[n]))  # noqa: E731
    row = lambda ate: {"r4": {"ate_rmse_m": ate}, "r5": {"ate_rmse_m": 1.0}}  # noqa: E731
    (tmp_path / "utias_select.json").write_text(
        json.dumps(
            {
                "runs": {
                    "nll0.05": {"0": row(0.2), "1": row(0.3)},
                    "nll0.5": {"0": row(0.1)},
                    "nll1": {"0": row(0.4)},
                    "nll0.05+fej": {"0": row(0.5)},
                },
                "configs": {"nll0.05": cfg("nll0.05"), "nll0.5": cfg("nll0.5"), "nll0.05+fej": cfg("nll0.05")},
            }
        )
    )  # stored with another config
    (tmp_path / "utias_select" / "nll0.5" / "seed0").mkdir(parents=True)  # begun again, not finished
    said = []
    res = sel.collect(tmp_path, [0, 1], {}, say=said.append)
    assert res["nll0.05"][0]["r4"]["ate_rmse_m"] == 0.2 and res["nll0.05"][1]["r4"]["ate_rmse_m"] == 0.3
    assert set(res) == {"nll0.05"}
    assert any("nll0.5 seed 0" in m and "exists" in m for m in said)
    assert any("nll1 seed 0" in m and "no stored config" in m for m in said)
    assert any("nll0.05+fej seed 0" in m and "filter.fej" in m for m in said)
    # a config that no longer loads (a key the schema has dropped) is named, not a crash
    bad = dict(cfg("nll0.05"), filter=dict(cfg("nll0.05")["filter"], gone_key=1))
    assert "unreadable" in sel.committed_config_differs(bad, 0, sel.CANDIDATES["nll0.05"])[0]


def test_the_report_round_trips_through_the_committed_json(sel, tmp_path):
    """write_report stores each reported candidate's config, so that a fresh clone (no run
    folders) collects exactly the runs that were reported."""
    import shutil

    from dslam.config import dump_config

    for name, seed, ate in (("nll0.05", 0, 0.2), ("nll0.05", 1, 0.3), ("nll0.5", 0, 0.1)):
        d = tmp_path / "utias_select" / name / f"seed{seed}"
        for r in (4, 5):
            (d / f"eval{r}").mkdir(parents=True)
            (d / f"eval{r}" / "summary.json").write_text(
                json.dumps({"ate_rmse_m": ate, "ate_aligned_rmse_m": ate / 2, "landmark_rmse_m": 0.5, "nees_mean": 3.0})
            )
        dump_config(sel.run_config(seed, sel.CANDIDATES[name]), d / "config.yaml")
    first = sel.collect(tmp_path, [0, 1], {}, say=lambda m: None)
    sel.write_report(tmp_path, first, [0, 1], "python scripts/studies/utias_select.py")
    shutil.rmtree(tmp_path / "utias_select")
    said = []
    again = sel.collect(tmp_path, [0, 1], {}, say=said.append)
    assert again == first and not said  # the same runs, none dropped
    assert "| robot 4 pose NEES |" in (tmp_path / "utias_select.md").read_text()


def test_the_start_candidates_differ_from_the_config_only_in_the_start_noise(sel):
    from dslam.learn.train import config_diff

    a = sel.run_config(2, sel.CANDIDATES["nll0.05+fej+defer+hetero"])
    b = sel.run_config(2, sel.CANDIDATES["nll0.05+fej+defer+hetero+start"])
    assert sorted(config_diff(a, b)) == ["noise.init_std", "noise.pose_std"]
    c = sel.run_config(2, sel.CANDIDATES["nll0.05+fej+defer+hetero+init"])
    assert config_diff(a, c) == ["noise.init_std"] and c.noise.init_std == b.noise.init_std
    assert config_diff(c, sel.run_config(2, [])) == []  # the selected candidate is the config


def test_the_start_candidates_rule_replaces_the_lowest_ate_only_within_10_percent_and_inside_the_nees_bounds(
    sel, tmp_path
):
    """HONEST_RULE: '+init' takes the place of the lowest-ATE candidate only if its robot-4 ATE is
    within 10 % of it AND its robot-4 NEES is inside [0.22, 9.35]; a candidate outside the rule
    ('nll0.5', with an honest NEES and a close ATE) never does."""

    def runs(ates, nees):
        return {
            s: {"r4": dict(_run(a, 1.0)["r4"], nees_mean=e), "r5": _run(a, 1.0)["r5"]}
            for s, (a, e) in enumerate(zip(ates, nees))
        }

    base = {
        "nll0.05+fej+defer+hetero": runs([0.16, 0.15, 0.17], [70.0, 2.7, 7.8]),
        "nll0.5": runs([0.161, 0.161, 0.161], [3.0, 3.0, 3.0]),
    }
    init = "nll0.05+fej+defer+hetero+init"
    old = "nll0.05+fej+defer+hetero"  # mean robot-4 ATE 0.16
    for ates, nees, want in (
        ([0.1744] * 3, [1.8] * 3, init),  # 1.09 x 0.16, NEES inside
        ([0.1776] * 3, [1.8] * 3, old),  # 1.11 x 0.16
        ([0.17, 0.14, 0.19], [9.0] * 3, init),  # NEES 9.0 <= 9.35
        ([0.17, 0.14, 0.19], [9.4] * 3, old),  # NEES 9.4 > 9.35 (3-dof bound)
        ([0.17, 0.14, 0.19], [0.20] * 3, old),  # NEES 0.20 < 0.22
        ([0.10, 0.10, 0.10], [30.0] * 3, old),
    ):  # lowest ATE, NEES outside: not chosen
        best, seed = sel.write_report(tmp_path, dict(base, **{init: runs(ates, nees)}), [0, 1, 2], "x")
        assert best == want, (ates, nees)
        md = (tmp_path / "utias_select.md").read_text()
        assert ("in place of nll0.05+fej+defer+hetero" in md) == (want == init)
        if want == init:
            assert (
                seed == ates.index(min(ates))
                and json.loads((tmp_path / "utias_select.json").read_text())["lowest_robot4_ate"]
                == "nll0.05+fej+defer+hetero"
            )


def test_the_challengers_rule_replaces_the_selection_only_with_a_lower_ate_and_an_honest_nees(sel, tmp_path):
    """CHALLENGERS: '+cam' takes the place of the selection made by the rules before it ('+init',
    put there by the start candidates' rule) only if its mean robot-4 ATE is lower than '+init''s
    AND its robot-4 NEES is inside the bounds; it is never the lowest-ATE candidate by itself, and
    the report says which rule put what in place of what."""

    def runs(ates, nees):
        return {
            s: {"r4": dict(_run(a, 1.0)["r4"], nees_mean=e), "r5": _run(a, 1.0)["r5"]}
            for s, (a, e) in enumerate(zip(ates, nees))
        }

    old, init, cam = ("nll0.05+fej+defer+hetero", "nll0.05+fej+defer+hetero+init", "nll0.05+fej+defer+hetero+init+cam")
    base = {old: runs([0.16, 0.15, 0.17], [70.0, 2.7, 7.8]), init: runs([0.17, 0.16, 0.18], [1.8] * 3)}
    for ates, nees, want in (
        ([0.169, 0.15, 0.18], [2.0] * 3, cam),  # 0.1663 < 0.17, NEES inside
        ([0.171, 0.16, 0.18], [2.0] * 3, init),  # 0.1703 > 0.17
        ([0.155] * 3, [2.0] * 3, cam),  # below the lowest ATE too
        ([0.10] * 3, [9.4] * 3, init),  # NEES outside: not chosen
        ([0.10] * 3, [0.2] * 3, init),
        ([0.17] * 3, [2.0] * 3, init),  # a tie is not lower
        ([0.10] * 3, [9.3] * 3, cam),
        ([0.10] * 3, [0.23] * 3, cam),
    ):  # just inside
        best, seed = sel.write_report(tmp_path, dict(base, **{cam: runs(ates, nees)}), [0, 1, 2], "x")
        assert best == want, (ates, nees)
        md = (tmp_path / "utias_select.md").read_text()
        js = json.loads((tmp_path / "utias_select.json").read_text())
        assert js["lowest_robot4_ate"] == old and js["before_challengers"] == init
        assert (f"the challengers' rule, in place of {init} (the start candidates' rule, in place of {old}" in md) == (
            want == cam
        )
        assert seed == (ates.index(min(ates)) if want == cam else 1)
    # with fewer than all the seeds, no challenger is taken
    two = runs([0.10, 0.10], [2.0, 2.0])
    assert sel.write_report(tmp_path, dict(base, **{cam: two}), [0, 1, 2], "x")[0] == init


def test_the_rule_applied_to_every_committed_candidate_picks_only_the_adopted_one(sel, monkeypatch):
    """HONEST_RULE's comment says that the start candidates' rule, applied to every candidate of
    the committed selection (not only the two it was written for), picks the same one. Read from
    results/studies/utias_select/utias_select.json and put to the script's own rule (honest_override, with each
    candidate in turn as the rule's only one): of all candidates, only '+init' has a mean robot-4
    ATE within 1.10 x the lowest and a mean robot-4 NEES inside the 3-dof bounds; and it is the
    selection."""
    from pathlib import Path

    import numpy as np

    d = json.loads(Path("results/studies/utias_select/utias_select.json").read_text())
    runs = {n: [v for v in r.values() if v is not None] for n, r in d["runs"].items()}
    assert len(runs) >= 20 and all(len(rs) == 3 for rs in runs.values())
    ate = {n: float(np.mean([v["r4"]["ate_rmse_m"] for v in rs])) for n, rs in runs.items()}
    lowest = min((n for n in ate if n not in sel.HONEST_RULE + sel.CHALLENGERS), key=ate.get)
    done = {n: dict(enumerate(rs)) for n, rs in runs.items()}
    meets = set()
    for n in ate:
        monkeypatch.setattr(sel, "HONEST_RULE", (n,))
        if n != lowest and sel.honest_override(done, ate, lowest, 3) == n:  # `lowest` itself when n fails
            meets.add(n)
    assert meets == {"nll0.05+fej+defer+hetero+init"} and d.get("before_challengers", d["selected"]) in meets


def test_the_report_says_how_well_robot_4_stands_for_robot_5(sel, tmp_path):
    """proxy_correlation: robot 5 ordered as robot 4 gives +1, reversed -1 (per candidate and per
    run); a candidate without all its seeds is left out; fewer than 3 candidates give none."""
    names = ["nll0.05", "nll0.5", "nll1", "no_range_bearing"]
    same = {n: {s: _run(0.1 * (i + 1) + 0.01 * s, 1.0 + i + 0.1 * s) for s in range(3)} for i, n in enumerate(names)}
    rev = {n: {s: _run(0.1 * (i + 1) + 0.01 * s, 9.0 - i - 0.1 * s) for s in range(3)} for i, n in enumerate(names)}
    assert sel.proxy_correlation(same, 3) == {"candidates": 4, "runs": 12, "ate": 1.0, "aligned": 1.0, "per_run": 1.0}
    r = sel.proxy_correlation(rev, 3)
    assert r["ate"] == r["aligned"] == r["per_run"] == -1.0
    part = dict(same, nll1={0: same["nll1"][0]})
    assert sel.proxy_correlation(part, 3)["candidates"] == 3
    assert sel.proxy_correlation({n: same[n] for n in names[:2]}, 3) is None
    flat = {n: {s: _run(0.2, 1.0 + i) for s in range(3)} for i, n in enumerate(names)}  # robot 4 all alike
    assert sel.proxy_correlation(flat, 3) == {
        "candidates": 4,
        "runs": 12,
        "ate": None,
        "aligned": None,
        "per_run": None,
    }
    sel.write_report(tmp_path, same, [0, 1, 2], "x")
    md = (tmp_path / "utias_select.md").read_text()
    assert (
        "over the 4 candidates with all their runs, the rank correlation (Spearman) of the mean robot-4 ATE "
        "with the mean robot-5 ATE is +1.00" in md
    )
    assert json.loads((tmp_path / "utias_select.json").read_text())["robot4_robot5_rank_correlation"]["ate"] == 1.0
