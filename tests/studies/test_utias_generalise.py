"""scripts/studies/utias_generalise.py: the committed report is what its committed rows render to."""

from __future__ import annotations

import json
from pathlib import Path

from conftest import load_script

ROOT = Path(__file__).resolve().parents[2]


def _seed(gen, rows, work: Path) -> Path:
    """A work folder holding ``rows`` as the script's runs would have left them."""
    for r in rows:
        p = work / r["method"] / gen._safe(r["robot"]) / "result.json"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(r))
    return work


def test_the_committed_report_renders_from_its_rows(tmp_path):
    """results/utias_generalise.md is rebuilt from results/utias_generalise.json's rows, as the script
    does from its work folder: a hand edit of either, or rows rerun without the report, shows here."""
    gen = load_script("utias_generalise")
    committed = json.loads((ROOT / "results/utias_generalise.json").read_text())
    _seed(gen, committed["rows"], tmp_path / "work")
    out = tmp_path / "report.md"
    gen.report(tmp_path / "work", out, out.with_suffix(".json"))
    strip = lambda t: [line.rstrip() for line in t.splitlines()]  # noqa: E731
    assert strip(out.read_text()) == strip((ROOT / "results/utias_generalise.md").read_text())
    assert json.loads(out.with_suffix(".json").read_text())["summary"] == committed["summary"]


def test_a_changed_row_changes_the_targets(tmp_path):
    """The summary is computed from the rows (not carried over): one calibrated test run made worse
    moves the calibrated mean ATE by its share."""
    gen = load_script("utias_generalise")
    rows = json.loads((ROOT / "results/utias_generalise.json").read_text())["rows"]
    i = next(
        k for k, r in enumerate(rows) if r["method"] == "calibrated" and r["role"] == "test" and r["has_robot_truth"]
    )
    before = gen.report(_seed(gen, rows, tmp_path / "a"), tmp_path / "a.md", tmp_path / "a.json")["summary"]
    rows[i] = dict(rows[i], ate_rmse_m=rows[i]["ate_rmse_m"] + 11.0)
    after = gen.report(_seed(gen, rows, tmp_path / "b"), tmp_path / "b.md", tmp_path / "b.json")["summary"]
    n = before["calibrated"]["runs"]
    assert abs(after["calibrated"]["mean_ate_m"] - before["calibrated"]["mean_ate_m"] - 11.0 / n) < 1e-9
