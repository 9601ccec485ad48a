"""Build the filter's pieces from a :class:`dslam.config.schema.Config`."""

from __future__ import annotations

import jax.numpy as jnp

from dslam.filter.model import AssocSettings, SlamModel
from dslam.models.measurement import make_measurement
from dslam.models.motion import make_motion
from dslam.models.noise import noise_from_config


def dtype_of(cfg):
    return jnp.float64 if cfg.filter.dtype == "float64" else jnp.float32


def assoc_from_config(cfg) -> AssocSettings:
    a = cfg.assoc
    if a.new_gate < a.gate:
        raise ValueError(f"assoc.new_gate ({a.new_gate}) must be >= assoc.gate ({a.gate})")
    return AssocSettings(mode=a.mode, gate=a.gate, new_gate=a.new_gate, outlier_gate=a.outlier_gate)


def build_model(cfg, correction=None) -> SlamModel:
    """SlamModel (noise in the config's dtype) for ``cfg``; ``correction`` optional."""
    motion = make_motion(cfg.motion)
    noise = noise_from_config(cfg.noise, motion, dtype_of(cfg))
    return SlamModel(noise=noise, motion=motion, meas=make_measurement(cfg.sensor),
                     assoc=assoc_from_config(cfg), capacity=cfg.filter.capacity, correction=correction)
