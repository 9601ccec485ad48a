"""scripts/studies/carpark_latency_scan.py: the untrained filter against the laser's time stamps."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import load_script, require_dataset

pytestmark = pytest.mark.slow  # real-data scans over many time offsets


def test_the_scan_reproduces_its_committed_rows(tmp_path):
    """Two offsets of the committed scan, re-run: the same numbers (the 0 row is the whole-log
    untrained filter of the ablation's baseline), and the report names the lowest NIS."""
    require_dataset("carpark")
    sc = load_script("carpark_latency_scan")
    want = {
        r["offset_s"]: r
        for r in json.loads(Path("results/studies/carpark_latency_select/carpark_latency_scan.json").read_text())[
            "rows"
        ]
    }
    out = tmp_path / "scan.md"
    assert sc.main(["--offsets", "0", "-0.025", "--out", str(out)]) == 0
    got = json.loads(out.with_suffix(".json").read_text())["rows"]
    for r in got:
        for k in sc.KEYS:
            # 1e-6 (NIS 1e-5): equal to the last bit here; the margin is for another CPU's rounding
            rel = 1e-5 if k.startswith("nis") else 1e-6
            assert r[k] == pytest.approx(want[r["offset_s"]][k], rel=rel), (r["offset_s"], k)
    base = json.loads(Path("results/ablation/carpark.json").read_text())["thesis baseline (EKF)"][0]
    assert want[0.0]["landmark_rmse_m"] == base["landmark_rmse_m"]  # the committed 0 ms row is the baseline run
    low = min(got, key=lambda r: r["nis_mean"])
    assert f"Lowest NIS mean: {1000 * low['offset_s']:+g} ms" in out.read_text()
