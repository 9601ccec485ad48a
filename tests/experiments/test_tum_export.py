"""TUM export: every run writes ``trajectory.tum`` (and ``groundtruth.tum`` where there is
truth) that evo reads, and evo's APE equals the run's own ATE (raw and aligned).

evo is in the ``test`` extra (``pip install -e '.[test]'``); nothing is installed here. The
tests skip, saying so, only where evo is not importable."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import require_dataset
from dslam.cli import main
from dslam.io import write_tum

needs_evo = pytest.mark.skipif(
    importlib.util.find_spec("evo") is None,
    reason="evo is not importable (it is in the test extra: pip install -e '.[test]')",
)


def _evo_ape(folder: Path, *extra: str) -> float:
    """The ``rmse`` line of ``evo_ape tum groundtruth.tum trajectory.tum [extra]`` run in ``folder``."""
    exe = Path(sys.executable).with_name("evo_ape")
    cmd = [
        str(exe) if exe.is_file() else (shutil.which("evo_ape") or "evo_ape"),
        "tum",
        "groundtruth.tum",
        "trajectory.tum",
        *extra,
    ]
    p = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    m = re.search(r"^\s*rmse\s+([0-9.eE+-]+)\s*$", p.stdout, re.M)
    assert m, p.stdout
    return float(m.group(1))


def test_write_tum_rows_are_planar_yaw_quaternions(tmp_path):
    t = np.array([0.0, 0.5, 1.25])
    pose = np.array([[1.0, 2.0, 0.0], [-3.0, 4.5, np.pi / 2], [0.25, -1.0, -3.0]])
    write_tum(tmp_path / "a.tum", t, pose, mask=np.array([True, False, True]))
    rows = np.loadtxt(tmp_path / "a.tum")
    assert rows.shape == (2, 8)
    np.testing.assert_allclose(rows[:, 0], [0.0, 1.25])
    np.testing.assert_allclose(rows[:, 1:3], pose[[0, 2], :2])
    np.testing.assert_array_equal(rows[:, 3:6], 0.0)  # z, qx, qy
    yaw = 2 * np.arctan2(rows[:, 6], rows[:, 7])
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - pose[[0, 2], 2]))), 0.0, atol=1e-11)
    np.testing.assert_allclose(np.hypot(rows[:, 6], rows[:, 7]), 1.0, atol=1e-11)
    with pytest.raises(ValueError, match="must be"):
        write_tum(tmp_path / "b.tum", t, pose[:2])


def _check_against_evo(out: Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    tr = np.load(out / "trajectory.npz")
    est, gt = np.loadtxt(out / "trajectory.tum"), np.loadtxt(out / "groundtruth.tum")
    assert est.shape == (tr["t"].shape[0], 8)
    assert gt.shape == (int(tr["true_pose_mask"].sum()), 8) == (s["ate_n"], 8)
    np.testing.assert_allclose(gt[:, 0], tr["t"][tr["true_pose_mask"]], atol=1e-9)  # the truth's own steps
    assert _evo_ape(out) == pytest.approx(s["ate_rmse_m"], abs=2e-6)  # evo prints 6 decimals
    assert _evo_ape(out, "-a") == pytest.approx(s["ate_aligned_rmse_m"], abs=2e-6)  # SE(3) Umeyama on z = 0
    return s


@needs_evo
def test_sim_run_tum_files_give_evos_ape_equal_to_the_summary(tmp_path):
    out = tmp_path / "run"
    assert (
        main(
            ["run", "configs/sim.yaml", "--set", "sim.duration_s=30", "--set", "output.plots=false", "--out", str(out)]
        )
        == 0
    )
    s = _check_against_evo(out)
    assert s["ate_n"] == s["steps"]  # the simulator has truth at every step


@needs_evo
@pytest.mark.slow
def test_carpark_tum_truth_holds_only_the_gps_steps(tmp_path):
    """The car park has GPS at about one step in ten: ``groundtruth.tum`` holds just those
    steps, and evo (matching them by timestamp in the full trajectory) agrees with the ATE."""
    require_dataset("carpark")
    out = tmp_path / "cp"
    assert main(["run", "configs/carpark_thesis.yaml", "--set", "output.plots=false", "--out", str(out)]) == 0
    s = _check_against_evo(out)
    assert 0 < s["ate_n"] < s["steps"]
