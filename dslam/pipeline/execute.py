"""Compile and run the filter of a config on a sequence (the NumPy stream put on the device)."""

from __future__ import annotations

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from dslam.data.stream import Sequence, Steps, validate_steps
from dslam.device import enable_x64, to_device
from dslam.filter.build import build_model, dtype_of, fit_known_capacity
from dslam.filter.groups import group_steps
from dslam.filter.scan import run_filter
from dslam.filter.state import FilterResult
from dslam.pipeline.health import FIX_HINT, DivergedError, check_covariance


def enable_x64_if_needed(cfg) -> None:
    """float64 runs need JAX's x64 mode: ``import dslam`` switches it on
    (:func:`dslam.device.enable_x64`); this asks for it again, for a caller that switched it off."""
    enable_x64()


def prepare_stream(steps: Steps, dtype, use_stream_cov: bool = True, grouped: bool = True, whole_frames: bool = False):
    """NumPy steps -> what ``run_filter`` scans: grouped (fast, identical results) or flat, on device.
    ``whole_frames``: groups hold a whole frame (never split over groups), as ``assoc.mode: jcbb`` needs."""
    if not use_stream_cov:
        steps = steps._replace(u_cov=None, z_cov=None)
    if not grouped:
        return to_jax_steps(steps, dtype)
    group_obs = max(1, int(steps.z_mask.shape[1])) if whole_frames else None
    return to_device(group_steps(steps, group_obs=group_obs), dtype)


def to_jax_steps(steps: Steps, dtype, use_stream_cov: bool = True) -> Steps:
    """NumPy steps -> JAX arrays (floats in ``dtype``); drops stream covariances if not used."""
    if not use_stream_cov:
        steps = steps._replace(u_cov=None, z_cov=None)
    return to_device(steps, dtype)


def compile_filter(model, steps: Steps, pose0, **kwargs):
    """Ahead-of-time compile ``run_filter`` for these shapes.

    Returns (fn(model, steps, pose0) -> FilterResult, compile_seconds).
    """
    params, static = eqx.partition(model, eqx.is_array)
    jitted = jax.jit(lambda p, s, p0: run_filter(eqx.combine(p, static), s, p0, **kwargs))
    t0 = time.perf_counter()
    compiled = jitted.lower(params, steps, pose0).compile()
    compile_s = time.perf_counter() - t0

    def fn(m, s, p0):
        return compiled(eqx.filter(m, eqx.is_array), s, p0)

    return fn, compile_s


def check_finite(result: FilterResult, steps: Steps, where: str) -> None:
    """Raise naming the first step whose pose or covariance is not finite."""
    pose = np.asarray(result.out.pose)
    cov = np.asarray(result.out.pose_cov).reshape(pose.shape[0], -1)
    bad = ~(np.isfinite(pose).all(1) & np.isfinite(cov).all(1))
    if bad.any():
        k = int(np.argmax(bad))
        raise DivergedError(
            f"{where}: the filter produced NaN/inf at step {k} (t={float(steps.t[k]):.3f} s). Fix: {FIX_HINT}"
        )


def execute(cfg, seq: Sequence, model=None, state0=None, repeats: int = 1):
    """Compile and run the filter of ``cfg`` (or ``model``) on ``seq``.

    ``repeats``: run the compiled filter that many times and report the median wall time
    (benchmarks; the result is the last run's, every run being the same computation).
    Returns (result, runtime_s, compile_s) with NumPy-convertible JAX outputs.
    """
    enable_x64_if_needed(cfg)
    validate_steps(seq.steps, where=f"dataset '{seq.name}'")
    dtype = dtype_of(cfg)
    if model is None:
        model = build_model(cfg)
    if state0 is None:  # known association: no slot beyond the stream's landmark ids
        model = fit_known_capacity(model, seq.steps.z_id, seq.steps.z_mask)
    model = model.astype(dtype)
    steps = prepare_stream(
        seq.steps,
        dtype,
        cfg.noise.use_stream_cov,
        grouped=not cfg.filter.full_cov,
        whole_frames=cfg.assoc.mode == "jcbb",
    )
    pose0 = jnp.asarray(seq.pose0, dtype)
    fn, compile_s = compile_filter(model, steps, pose0, full_cov=cfg.filter.full_cov)
    times = []
    for _ in range(max(1, int(repeats))):
        t0 = time.perf_counter()
        result = jax.block_until_ready(fn(model, steps, pose0))
        times.append(time.perf_counter() - t0)
    runtime_s = float(np.median(times))
    check_finite(result, seq.steps, f"dataset '{seq.name}' ({cfg.filter.dtype})")
    check_covariance(result, seq.steps.t, f"dataset '{seq.name}' ({cfg.filter.dtype})", dtype)
    return result, runtime_s, compile_s
