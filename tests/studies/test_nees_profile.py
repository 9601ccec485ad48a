"""scripts/studies/nees_profile.py: the summary's pose NEES, located in time."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import load_script

from dslam.io import write_npz


@pytest.fixture(scope="module")
def npf():
    return load_script("nees_profile")


def _traj(path, nees_of_t, heading=True, T=100, dt=0.1, drop=()):
    """A trajectory.npz whose per-step 3-dof NEES is ``nees_of_t(t)`` (identity covariance, the
    error along x), or 2-dof (position only) with ``heading`` False."""
    t = 10.0 + dt * np.arange(T)
    e = np.sqrt(nees_of_t(t - t[0]))
    pose = np.zeros((T, 3))
    pose[:, 0] = e
    m = np.ones(T, bool)
    m[list(drop)] = False
    write_npz(
        path,
        t=t,
        pose=pose,
        pose_cov=np.broadcast_to(np.eye(3), (T, 3, 3)).copy(),
        true_pose=np.zeros((T, 3)),
        true_pose_mask=m,
        true_heading_mask=m & heading,
    )
    return path


def test_profile_splits_the_summary_nees_by_time(npf, tmp_path):
    p = _traj(tmp_path / "a.npz", lambda t: np.where(t < 1.0, 1000.0, 2.0), drop=(50,))
    t, n, dof = npf.per_step(p)
    assert dof == 3 and np.isnan(n[50]) and n[0] == pytest.approx(1000.0) and n[-1] == pytest.approx(2.0)
    pr = npf.profile(t, n, dof, bins=5, skip_s=1.0)
    assert pr["first"] == pytest.approx(1000.0) and pr["after"] == pytest.approx(2.0)
    assert pr["whole"] == pytest.approx((10 * 1000.0 + 89 * 2.0) / 99)  # step 50 has no truth
    assert pr["bins"][0] == pytest.approx((10 * 1000.0 + 10 * 2.0) / 20) and pr["bins"][1:] == [pytest.approx(2.0)] * 4
    assert (pr["lo"], pr["hi"]) == pytest.approx((0.2158, 9.3484), abs=1e-4)
    _, _, dof2 = npf.per_step(_traj(tmp_path / "b.npz", lambda t: 1.0 + 0 * t, heading=False))
    assert dof2 == 2  # GPS-like truth


def test_main_writes_the_table_and_figure_and_refuses_old_trajectories(npf, tmp_path):
    a = _traj(tmp_path / "r1" / "trajectory.npz", lambda t: 3.0 + 0 * t)
    b = _traj(tmp_path / "r2.npz", lambda t: np.where(t < 1.0, 50.0, 5.0))
    out = tmp_path / "o" / "n.md"
    assert npf.main([str(a.parent), str(b), "--labels", "A", "B", "--bins", "2", "--out", str(out)]) == 0
    text = out.read_text()
    assert "| A | 3.00 | 3.00 | 3.00 | 3.00 | 3.00 |" in text and "| B |" in text
    assert json.loads(out.with_suffix(".json").read_text())["runs"]["B"]["first"] == pytest.approx(50.0)
    assert out.with_suffix(".png").stat().st_size > 1000
    old = tmp_path / "old.npz"
    write_npz(
        old,
        t=np.zeros(3),
        pose=np.zeros((3, 3)),
        pose_cov=np.zeros((3, 3, 3)),
        true_pose=np.zeros((3, 3)),
        true_pose_mask=np.ones(3, bool),
    )
    with pytest.raises(SystemExit, match="true_heading_mask.*run its dslam eval again"):
        npf.per_step(old)
    with pytest.raises(SystemExit, match="not found"):
        npf.per_step(tmp_path / "nowhere")
