"""Every shipped config and sweep file loads, validates and builds its filter (no data is read):
a key renamed in the schema, or a combination that build_model refuses, fails here first."""

from __future__ import annotations

from pathlib import Path

import pytest

from dslam.config import load_config
from dslam.experiments import sweep as sw
from dslam.filter.build import build_model

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))
SWEEPS = sorted((ROOT / "configs" / "sweeps").glob("*.yaml")) + sorted((ROOT / "configs" / "studies").glob("*/*.yaml"))


def test_there_are_shipped_files():
    assert len(CONFIGS) >= 6 and len(SWEEPS) >= 5


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_config_loads_and_builds(path):
    cfg = load_config(str(path))
    model = build_model(cfg)
    assert model.capacity == cfg.filter.capacity and model.fej == cfg.filter.fej


@pytest.mark.parametrize("path", SWEEPS, ids=lambda p: p.name)
def test_sweep_expands_and_every_point_builds(path):
    points = sw.expand(sw.load_sweep(str(path)))
    assert points
    for p in points:
        build_model(p.cfg)
