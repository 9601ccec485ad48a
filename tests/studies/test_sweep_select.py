"""scripts/studies/sweep_select.py: a training sweep's choice by mean validation loss over seeds."""

from __future__ import annotations

import csv

import pytest
from conftest import load_script


@pytest.fixture(scope="module")
def sel():
    return load_script("sweep_select")


def _row(lr, seed, val, status="ok", ate="9.9"):
    return {
        "point": "0",
        "group": "",
        "status": status,
        "train.lr": lr,
        "train.seed": seed,
        "train_best_loss": val,
        "ate_rmse_m": ate,
    }


def _write_sweep(d, rows, sweep_yaml):
    """A sweep folder's points.csv (``rows``) and sweep.yaml."""
    d.mkdir(parents=True, exist_ok=True)
    with open(d / "points.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (d / "sweep.yaml").write_text(sweep_yaml)


def test_mean_over_seeds_decides_and_a_failed_seed_disqualifies(sel):
    rows = [
        _row("0.01", "0", "-0.10"),
        _row("0.01", "1", "0.20"),  # mean 0.05
        _row("0.003", "0", "-0.02"),
        _row("0.003", "1", "-0.01"),  # mean -0.015: selected
        _row("0.001", "0", "-0.50"),
        _row("0.001", "1", "", status="nonfinite at step 3"),
    ]
    ranked = sel.rank(rows, ["train.lr", "train.seed"], "train.seed", "train_best_loss")
    assert [g["values"]["train.lr"] for g in ranked] == ["0.003", "0.01", "0.001"]
    assert ranked[0]["eligible"] and not ranked[-1]["eligible"]
    assert ranked[0]["mean"] == pytest.approx(-0.015) and ranked[0]["best_seed"] == "0"


def _report(sel, tmp_path, rows, spec):
    """(sweep folder, report text) of sweep_select run on a sweep of ``rows``."""
    d = tmp_path / "sw"
    _write_sweep(d, rows, spec)
    out = tmp_path / "sel.md"
    assert sel.main([str(d), "--out", str(out)]) == 0
    return d, out.read_text()


def test_report_never_shows_the_test_columns(sel, tmp_path):
    rows = [_row("0.01", "0", "-0.1", ate="777.125"), _row("0.01", "1", "-0.2", ate="888.375")]
    d, text = _report(sel, tmp_path, rows, "params:\n  train.lr: [0.01]\n  train.seed: [0, 1]\n")
    assert "Selected: `train.lr=0.01`; within it, the seed with the lowest `train_best_loss`: `train.seed=1`" in text
    assert "-0.1500" in text
    bare = text.replace(str(tmp_path), "")  # the test folder's name may hold digits
    assert "777" not in bare and "888" not in bare and "ate_rmse_m" not in text  # in no format
    with pytest.raises(SystemExit, match="not a swept key"):
        sel.main([str(d), "--seed-key", "sim.seed"])


def test_a_sweep_over_seeds_only_reports_its_one_arm_in_a_whole_table(sel, tmp_path):
    rows = [{k: v for k, v in _row("0.01", s, v).items() if k != "train.lr"} for s, v in (("0", "-0.1"), ("1", "-0.3"))]
    _, text = _report(sel, tmp_path, rows, "params:\n  train.seed: [0, 1]\n")
    assert "| arm | train_best_loss (mean ± std) | per seed |\n|---|---|---|\n" in text
    assert "| the only arm (only the seed varies) **(selected)** | -0.2000 ± 0.1000 | -0.1000 / -0.3000 |" in text
    assert (
        "Selected: the only arm (only the seed varies); within it, the seed with the lowest `train_best_loss`: "
        "`train.seed=1`"
    ) in text


def test_terms_rescore_every_run_with_the_same_weights_at_its_kept_epoch(sel, tmp_path):
    """--terms: runs trained with other loss weights are scored by sum w * val_term at the epoch
    each kept (best_epoch), not by their own (incomparable) validation losses."""
    import json

    d = tmp_path / "sw"
    rows = [
        dict(_row(w, s, own), point=str(i))
        for i, (w, s, own) in enumerate(
            [("0.0", "0", "-0.1"), ("0.0", "1", "-0.1"), ("1.0", "0", "-9"), ("1.0", "1", "-9")]
        )
    ]
    # (val_pose, val_nll) per epoch; best_epoch picks one of them
    hist = {
        0: ([(0.5, 0.0), (0.02, -1.0)], 2),
        1: ([(0.04, -1.0), (0.9, 0.0)], 1),  # 0.0 group: -0.03, -0.01
        2: ([(0.03, 0.0), (0.01, 0.0)], 1),
        3: ([(0.01, 2.0), (0.5, 0.0)], 1),
    }  # 1.0 group: 0.03, 0.11
    for i, (h, best) in hist.items():
        run = d / "runs" / f"p{i:05d}"
        run.mkdir(parents=True)
        (run / "train_summary.json").write_text(
            json.dumps(
                {
                    "best_epoch": best,
                    "history": [
                        {"epoch": e + 1, "val_pose": p, "val_nll": n, "val_loss": -9.0} for e, (p, n) in enumerate(h)
                    ],
                }
            )
        )
    rows = [dict(r, **{"loss.innovation_nll": r.pop("train.lr")}) for r in rows]
    _write_sweep(d, rows, "params:\n  loss.innovation_nll: [0.0, 1.0]\n  train.seed: [0, 1]\n")
    out = tmp_path / "sel.md"
    assert sel.main([str(d), "--terms", "pose=1,nll=0.05", "--out", str(out)]) == 0
    text = out.read_text()
    # by their own losses the 1.0 group (-9) would win; rescored, 0.0 does (-0.02 against 0.07)
    assert "| 0.0 **(selected)** | -0.0200 ± 0.0100 | -0.0300 / -0.0100 |" in text, text
    assert "| 1.0 | 0.0700 ± 0.0400 | 0.0300 / 0.1100 |" in text, text
    assert "`train.seed=0`" in text.splitlines()[-1]
    with pytest.raises(SystemExit, match="val_heading"):
        sel.main([str(d), "--terms", "pose=1,heading=1"])
    with pytest.raises(SystemExit, match="NAME=WEIGHT"):
        sel.main([str(d), "--terms", "pose"])
