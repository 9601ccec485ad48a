"""scripts/sweep_select.py: a training sweep's choice by mean validation loss over seeds."""

from __future__ import annotations

import csv

import pytest
from conftest import load_script



@pytest.fixture(scope="module")
def sel():
    return load_script("sweep_select")


def _row(lr, seed, val, status="ok", ate="9.9"):
    return {"point": "0", "group": "", "status": status, "train.lr": lr, "train.seed": seed,
            "train_best_loss": val, "ate_rmse_m": ate}


def test_mean_over_seeds_decides_and_a_failed_seed_disqualifies(sel):
    rows = [_row("0.01", "0", "-0.10"), _row("0.01", "1", "0.20"),          # mean 0.05
            _row("0.003", "0", "-0.02"), _row("0.003", "1", "-0.01"),       # mean -0.015: selected
            _row("0.001", "0", "-0.50"), _row("0.001", "1", "", status="nonfinite at step 3")]
    ranked = sel.rank(rows, ["train.lr", "train.seed"], "train.seed", "train_best_loss")
    assert [g["values"]["train.lr"] for g in ranked] == ["0.003", "0.01", "0.001"]
    assert ranked[0]["eligible"] and not ranked[-1]["eligible"]
    assert ranked[0]["mean"] == pytest.approx(-0.015) and ranked[0]["best_seed"] == "0"


def test_report_never_shows_the_test_columns(sel, tmp_path):
    d = tmp_path / "sw"
    d.mkdir()
    rows = [_row("0.01", "0", "-0.1", ate="0.123456"), _row("0.01", "1", "-0.2", ate="0.654321")]
    with open(d / "points.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (d / "sweep.yaml").write_text("params:\n  train.lr: [0.01]\n  train.seed: [0, 1]\n")
    out = tmp_path / "sel.md"
    assert sel.main([str(d), "--out", str(out)]) == 0
    text = out.read_text()
    assert "Selected: `train.lr=0.01`; within it, the seed with the lowest `train_best_loss`: `train.seed=1`" in text
    assert "-0.1500" in text
    assert "0.1234" not in text and "0.6543" not in text and "ate_rmse_m" not in text
    with pytest.raises(SystemExit, match="not a swept key"):
        sel.main([str(d), "--seed-key", "sim.seed"])
