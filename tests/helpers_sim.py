"""Small builders shared by the engine tests (not a test module)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from dslam.config import Config, config_from_dict, config_to_dict
from dslam.data.sim import simulate
from dslam.experiments.run import to_jax_steps
from dslam.filter.build import build_model, effective_defer_new
from dslam.filter.groups import group_steps, to_device
from dslam.reference.models_np import meas_np_from_config, motion_np_from_config
from dslam.reference.numpy_ekf import NumpyNoise, numpy_ekf_slam


CONTROL_STD = {"ackermann": (0.1, 1.0), "unicycle": (0.1, 2.0), "se2": (0.003, 0.003, 0.05)}


def sim_config(model="ackermann", mode="nn", duration=20.0, capacity=20, **overrides) -> Config:
    """A short simulator config; ``overrides`` are dotted keys (``"sim.seed": 3``)."""
    d = config_to_dict(Config())
    cs = list(CONTROL_STD[model])
    d["motion"]["model"] = model
    d["sim"].update(duration_s=duration, control_std=cs)
    d["noise"].update(control_std=cs, init_std=[0.05, 0.05, 1.0])
    d["sim"]["init_std"] = [0.05, 0.05, 1.0]
    d["assoc"]["mode"] = mode
    d["filter"]["capacity"] = capacity
    for k, v in overrides.items():
        sec, key = k.split(".")
        d[sec][key] = v
    return config_from_dict(d)


def run_both(cfg, grouped=True, seq=None, model=None):
    """(jax FilterResult, numpy reference dict, sequence) for ``cfg``; ``model`` (default
    ``build_model(cfg)``) lets a test set parameters the config has no key for."""
    from dslam.filter.scan import run_filter

    seq = simulate(cfg) if seq is None else seq
    model = build_model(cfg) if model is None else model
    g_obs = seq.steps.z_mask.shape[1] if cfg.assoc.mode == "jcbb" else None  # jcbb: whole frames per group
    steps = (
        to_device(group_steps(seq.steps, group_obs=g_obs), jnp.float64)
        if grouped
        else to_jax_steps(seq.steps, jnp.float64)
    )
    res = jax.jit(lambda m, s, p: run_filter(m, s, p))(model, steps, jnp.asarray(seq.pose0))
    a = cfg.assoc
    ref = numpy_ekf_slam(
        seq.steps,
        seq.pose0,
        NumpyNoise.from_params(model.noise),
        motion_np_from_config(cfg.motion),
        meas_np_from_config(cfg.sensor),
        cfg.filter.capacity,
        assoc_mode=a.mode,
        gate=a.gate,
        new_gate=a.new_gate,
        outlier_gate=a.outlier_gate,
        fej=cfg.filter.fej,
        iterations=cfg.filter.iterations,
        defer_new=effective_defer_new(a),
        iterate_when=cfg.filter.iterate_when,
        jcbb_candidates=a.jcbb_candidates,
        jcbb_max_nodes=a.jcbb_max_nodes,
        recover=model.recovery,
        gate_inflation=model.assoc.gate_inflation,
    )
    return res, ref, seq


def rel_err(a, b):
    """The largest difference relative to the largest ``|b|`` (one number for a whole array:
    it says two runs differ, not that they agree entry by entry; see :func:`assert_close`)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def assert_close(a, b, what: str, rtol: float = 1e-9, atol_frac: float = 1e-11) -> None:
    """Every entry: ``|a - b| <= rtol |b| + atol_frac max|b|``. The absolute part only
    covers entries that are zero up to rounding (off-diagonal covariances, innovations
    near 0); measured on the simulator runs: at most 2e-13 of max|b| off and 1.2e-9
    relative on entries above 1e-6 of max|b|."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    err = np.abs(a - b)
    bound = rtol * np.abs(b) + atol_frac * max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
    bad = err > bound
    if bad.any():
        i = np.unravel_index(int(np.argmax(np.where(bad, err - bound, -np.inf))), a.shape)
        raise AssertionError(
            f"{what}: {int(bad.sum())} of {a.size} entries differ; worst at {i}: "
            f"{a[i]!r} against {b[i]!r} (bound {bound[i]:.3g})"
        )


def replace(cfg, **sections):
    return dataclasses.replace(cfg, **sections)


#: A short simulator training config (20 s, injected steering bias and speed scale error):
#: ``learn_config_text(name, epochs)`` is its YAML, based on configs/sim.yaml.
LEARN_CONFIG = """
base: BASE
name: NAME
sim: {seed: 0, duration_s: 20.0, steer_bias_deg: 2.0, speed_scale_error: 0.05}
assoc: {mode: known}
filter: {capacity: 16, dtype: float64}
net: {motion: true, affine: physical, residual: false, learn_noise: false}
loss: {pose: 1.0, heading: 10.0}
train: {seed: 0, epochs: EPOCHS, lr: 0.02, lr_schedule: cosine, window: 200, batch_size: 2,
        patience: 100, val_fraction: 0.25}
output: {plots: false}
"""


def learn_config_text(name: str, epochs: int) -> str:
    import os

    return (
        LEARN_CONFIG.replace("BASE", os.path.abspath("configs/sim.yaml"))
        .replace("NAME", name)
        .replace("EPOCHS", str(int(epochs)))
    )
