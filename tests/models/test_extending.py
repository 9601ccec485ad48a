"""docs/extending.md's worked example: a new motion model is one subclass in one file
(tests/extending_example.py), and the filter runs it (issue 27)."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dslam
from dslam.data.sim import simulate
from dslam.models.base import AbstractMeasurementModel, AbstractMotionModel, NoCorrection
from dslam.models.motion import Unicycle
from extending_example import DiffDrive
from helpers_sim import sim_config

ROOT = Path(__file__).resolve().parents[2]


def test_the_doc_shows_the_example_file_verbatim():
    doc = (ROOT / "docs" / "extending.md").read_text(encoding="utf-8")
    block = re.search(r"^```python\n(.*?)^```$", doc, flags=re.S | re.M).group(1)
    assert block == (ROOT / "tests" / "extending_example.py").read_text(encoding="utf-8")


def test_a_subclass_missing_an_abstract_method_is_refused():
    class NoStep(AbstractMotionModel):
        control_dim: int = eqx.field(static=True, default=2)
        angular_controls: tuple = eqx.field(static=True, default=())

    class NoInverse(AbstractMeasurementModel):
        def predict(self, pose, lm):
            return lm - pose[:2]

    with pytest.raises(TypeError):
        NoStep()
    with pytest.raises(TypeError):
        NoInverse()


def _wheel_stream(steps, track):
    """The unicycle stream (v, omega) as wheel speeds, with the control covariance carried along:
    u_lr = A u_vw, cov_lr = A cov_vw A^T (so both filters see the same noise)."""
    A = np.array([[1.0, -0.5 * track], [1.0, 0.5 * track]])
    return steps._replace(u=steps.u @ A.T, u_cov=A @ steps.u_cov @ A.T)


def test_the_filter_runs_a_new_motion_model_like_the_shipped_one():
    """DiffDrive (Jacobians by jax.jacfwd) on wheel speeds == Unicycle (closed form) on (v, omega)."""
    cfg = sim_config("unicycle", mode="known", duration=10.0, capacity=16)
    seq = simulate(cfg)
    s = seq.steps
    # the stream carries the control covariance of the config's control noise (rad for omega)
    std = np.array([cfg.noise.control_std[0], np.radians(cfg.noise.control_std[1])])
    steps_vw = s._replace(u_cov=np.broadcast_to(np.diag(std**2), (s.num_steps, 2, 2)).copy())
    track = 0.5
    steps_lr = _wheel_stream(steps_vw, track)

    base = dslam.build_model(cfg)
    assert isinstance(base.motion, Unicycle) and isinstance(base.correction, NoCorrection)
    model_dd = dataclasses.replace(base, motion=DiffDrive(track=track))
    pose0 = jnp.asarray(seq.pose0)
    run = jax.jit(dslam.run_filter)
    ref = run(base, dslam.prepare_stream(steps_vw, jnp.float64), pose0)
    new = run(model_dd, dslam.prepare_stream(steps_lr, jnp.float64), pose0)

    np.testing.assert_array_equal(np.asarray(new.out.decision), np.asarray(ref.out.decision))
    assert int((np.asarray(ref.out.decision) == dslam.filter.state.Decision.UPDATE).sum()) > 20
    for a, b in [
        (new.out.pose, ref.out.pose),
        (new.out.pose_cov, ref.out.pose_cov),
        (new.final.mean, ref.final.mean),
        (new.final.cov, ref.final.cov),
    ]:
        a, b = np.asarray(a), np.asarray(b)
        assert np.max(np.abs(a - b)) <= 1e-9 * max(1.0, np.max(np.abs(b)))
    ate = dslam.summarize(seq, new, 0.0)["ate_rmse_m"]
    assert ate is not None and ate < 0.5


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
def test_a_gradient_flows_through_the_new_motion_model():
    cfg = sim_config("unicycle", mode="known", duration=3.0, capacity=8)
    seq = simulate(cfg)
    s = seq.steps
    std = np.array([cfg.noise.control_std[0], np.radians(cfg.noise.control_std[1])])
    steps = _wheel_stream(s._replace(u_cov=np.broadcast_to(np.diag(std**2), (s.num_steps, 2, 2)).copy()), 0.5)
    model = dataclasses.replace(dslam.build_model(cfg), motion=DiffDrive(track=0.5))
    dev = dslam.prepare_stream(steps, jnp.float64)
    truth = jnp.asarray(seq.truth.pose[:, :2])

    def loss(log_pose_std):
        m = eqx.tree_at(lambda m: m.noise.log_pose_std, model, log_pose_std)
        pose = dslam.run_filter(m, dev, jnp.asarray(seq.pose0)).out.pose
        return jnp.mean(jnp.sum((pose[:, :2] - truth) ** 2, axis=-1))

    g = jax.grad(loss)(model.noise.log_pose_std)
    assert g.shape == (3,) and np.all(np.isfinite(np.asarray(g)))
