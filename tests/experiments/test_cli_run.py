"""`dslam run` end to end on the simulator."""

import json

import numpy as np
import yaml

from dslam.cli import main


def test_dslam_run_writes_all_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "configs/sim.yaml", "--set", "sim.duration_s=30", "--set", "name=cli_test", "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "landmark RMSE" in printed and "ATE RMSE" in printed
    s = json.loads((out / "summary.json").read_text())
    for key in [
        "ate_rmse_m",
        "landmark_rmse_m",
        "landmarks_true",
        "landmarks_matched",
        "landmarks_spurious",
        "nees_mean",
        "nis_mean",
        "steps",
        "runtime_s",
        "ate_aligned_rmse_m",
        "config_hash",
    ]:
        assert key in s, key
    assert s["steps"] == 1200 and s["landmarks_true"] == 15
    assert s["landmarks_matched"] >= 10 and s["landmark_rmse_m"] < 0.3 and s["ate_rmse_m"] < 0.3
    tr = np.load(out / "trajectory.npz")
    assert tr["t"].shape == (1200,) and tr["pose"].shape == (1200, 3) and tr["pose_cov_diag"].shape == (1200, 3)
    K = tr["landmarks"].shape[0]
    assert tr["landmarks"].shape == (K, 2) and tr["landmark_ids"].shape == (K,) and K == s["landmarks_estimated"]
    assert tr["true_pose_mask"].all() and tr["true_heading_mask"].all()  # the simulator knows the heading
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["sim"]["duration_s"] == 30.0 and cfg["name"] == "cli_test"
    assert (out / "map.png").stat().st_size > 10_000


def test_float32_runs_without_nan(tmp_path):
    out = tmp_path / "f32"
    rc = main(
        ["run", "configs/sim.yaml", "--set", "sim.duration_s=30", "--set", "filter.dtype=float32", "--out", str(out)]
    )
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["landmark_rmse_m"] < 0.3
    assert np.isfinite(np.load(out / "trajectory.npz")["pose"]).all()
