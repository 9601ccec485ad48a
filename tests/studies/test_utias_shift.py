"""scripts/studies/utias_shift.py: the learned UTIAS model on commands with other gains / delay."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import load_script, require_dataset

from dslam.data.stream import Sequence, Steps

pytestmark = pytest.mark.slow  # the learned UTIAS model on shifted real robots


@pytest.fixture(scope="module")
def shift():
    return load_script("utias_shift")


def _seq(T=20, dt=0.02):
    t = dt * np.arange(1, T + 1)
    u = np.stack([np.arange(T, dtype=float), -np.arange(T, dtype=float)], axis=1)
    steps = Steps(
        t=t,
        dt=np.full(T, dt),
        u=u,
        z=np.ones((T, 1, 2)),
        z_mask=np.zeros((T, 1), bool),
        z_id=np.full((T, 1), -1, np.int32),
    )
    return Sequence(name="toy", steps=steps, pose0=np.zeros(3), control="unicycle")


def test_shift_controls_scales_and_delays_only_the_commands(shift):
    seq = _seq()
    out = shift.shift_controls(seq, 0.9, 1.1, 0.0)
    np.testing.assert_allclose(out.steps.u, seq.steps.u * [0.9, 1.1])
    later = shift.shift_controls(seq, 1.0, 1.0, 0.1)  # 5 steps of 0.02 s
    np.testing.assert_array_equal(later.steps.u[5:], seq.steps.u[:-5])
    np.testing.assert_array_equal(later.steps.u[:5], np.repeat(seq.steps.u[:1], 5, axis=0))
    earlier = shift.shift_controls(seq, 1.0, 1.0, -0.1)
    np.testing.assert_array_equal(earlier.steps.u[:-5], seq.steps.u[5:])
    for o in (out, later, earlier):  # nothing else moves
        for f in ("t", "dt", "z", "z_mask", "z_id"):
            np.testing.assert_array_equal(getattr(o.steps, f), getattr(seq.steps, f))
    np.testing.assert_array_equal(seq.steps.u[:, 0], np.arange(20.0))  # the input is not modified


def test_shift_script_on_a_cut_of_robot_4(shift, tmp_path):
    """On a 2-minute cut: the unshifted row is the committed model's own evaluation, and a
    shift changes the numbers of both filters."""
    from dslam.config import load_config
    from dslam.learn.train import evaluate

    require_dataset("utias")
    sets = ["data.max_time_s=120"]
    out = tmp_path / "shift.md"
    assert (
        shift.main(["--robots", "4", "--shifts", "0", "1", "--out", str(out)] + [x for s in sets for x in ("--set", s)])
        == 0
    )
    rows = json.loads(out.with_suffix(".json").read_text())
    assert [r["shift"] for r in rows] == ["as recorded", "v x 0.95"]
    want = evaluate(
        load_config("configs/utias_learned.yaml", sets + ["output.plots=false"]),
        "results/utias_learned/checkpoint.eqx",
        spec="utias/MRCLAM_Dataset1/Robot4",
        out_dir=tmp_path / "eval",
        log=lambda m: None,
    )
    assert rows[0]["learned"]["ate_rmse_m"] == pytest.approx(want["ate_rmse_m"], rel=1e-12)
    assert rows[0]["learned"]["nees_mean"] == pytest.approx(want["nees_mean"], rel=1e-12)
    for who in ("learned", "hand_tuned"):
        assert rows[1][who]["ate_rmse_m"] != rows[0][who]["ate_rmse_m"]
    md = out.read_text()
    assert "| 4 | v x 0.95 |" in md and "--set data.max_time_s=120" in md
