"""scripts/studies/sim_recovery.py: bias recovery over several injected errors."""

from __future__ import annotations

import json

import pytest
from conftest import load_script


@pytest.fixture(scope="module")
def rec():
    return load_script("sim_recovery")


def test_draws_are_fixed_by_the_rng_seed_and_in_range(rec):
    a, b = rec.draws(6, 0), rec.draws(6, 0)
    assert a == b and a != rec.draws(6, 1)
    assert [d[0] for d in a] == list(range(1000, 1006))
    assert [d[0] for d in rec.draws(2, 1)] == [11000, 11001]  # other drives too
    for _, bias, scale in a:
        assert 1.0 <= abs(bias) <= 5.0 and 0.02 <= abs(scale) <= 0.10


@pytest.mark.slow
def test_script_trains_each_draw_and_reports_what_it_learned(rec, tmp_path):
    out, runs = tmp_path / "rec.md", tmp_path / "runs"
    sets = ["train.epochs=1", "sim.duration_s=8.0"]
    assert (
        rec.main(
            ["--draws", "2", "--out", str(out), "--runs", str(runs), "--set", 'train.val_data=["sim:1"]']
            + [x for s in sets for x in ("--set", s)]
        )
        == 0
    )
    rows = json.loads(out.with_suffix(".json").read_text())
    want = rec.draws(2, 0)
    assert [(r["sim_seed"], r["bias_deg"], r["scale"]) for r in rows] == want
    for r in rows:
        summ = json.loads((runs / f"sim{r['sim_seed']}" / "train_summary.json").read_text())
        assert (r["recovered_bias_deg"], r["recovered_scale"]) == rec.recovered(summ)
        cfg = summ["config"]
        assert cfg["sim"]["steer_bias_deg"] == r["bias_deg"] and cfg["sim"]["speed_scale_error"] == r["scale"]
        assert cfg["train"]["val_data"] == [f"sim:{r['sim_seed'] + 1000}"]  # each draw's own validation drive
        assert r["bias_rel_err"] == pytest.approx(abs(r["recovered_bias_deg"] - r["bias_deg"]) / abs(r["bias_deg"]))
    md = out.read_text()
    assert "Both within 10 %" in md and f"| {want[0][0]} |" in md
    # the config has no validation drive: none is added
    assert (
        rec.main(
            ["--draws", "1", "--out", str(out), "--runs", str(runs / "noval")] + [x for s in sets for x in ("--set", s)]
        )
        == 0
    )
    summ = json.loads((runs / "noval" / "sim1000" / "train_summary.json").read_text())
    assert summ["config"]["train"]["val_data"] == []
