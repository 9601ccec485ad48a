"""Build the filter's pieces from a :class:`dslam.config.schema.Config`."""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import jax.numpy as jnp
import numpy as np

from dslam.config import ConfigError
from dslam.filter.model import AssocSettings, SlamModel, make_gates
from dslam.filter.recover import RecoverySettings
from dslam.models.measurement import make_measurement
from dslam.models.motion import make_motion
from dslam.models.noise import noise_from_config


def dtype_of(cfg):
    return jnp.float64 if cfg.filter.dtype == "float64" else jnp.float32


def gates_from_config(cfg):
    a = cfg.assoc
    if a.new_gate < a.gate:
        raise ConfigError(f"assoc.new_gate = {a.new_gate}: must be >= assoc.gate ({a.gate})")
    return make_gates(a.gate, a.new_gate, a.outlier_gate, dtype_of(cfg))


def effective_defer_new(assoc) -> Optional[float]:
    """``assoc.defer_new`` where it acts (``AssocConfig``): None with ``assoc.mode`` known and
    ``assoc.defer_new_known`` false (deferral only without the known association), else as set."""
    if assoc.mode == "known" and not assoc.defer_new_known:
        return None
    return assoc.defer_new


def gate_inflation_of(assoc) -> Optional[tuple]:
    """(range variance, bearing variance [rad^2]) of ``assoc.gate_inflation_*`` for the
    association tests, or None: both 0, or ``assoc.mode`` known (which gates by id)."""
    r, b = float(assoc.gate_inflation_range_m), math.radians(float(assoc.gate_inflation_bearing_deg))
    if assoc.mode == "known" or (r == 0.0 and b == 0.0):
        return None
    return (r * r, b * b)


def build_model(cfg, correction=None) -> SlamModel:
    """SlamModel (noise in the config's dtype) for ``cfg``; ``correction`` optional."""
    f = cfg.filter
    if f.fej and f.iterations > 1 and f.iterate_when is None:
        raise ConfigError(
            f"filter.iterations = {f.iterations} with filter.fej = true: the iterated EKF "
            f"relinearises at the updated estimate, FEJ keeps the first estimates; choose one "
            f"(filter.iterations: 1 or filter.fej: false), or iterate only the poorly "
            f"linearised updates (filter.iterate_when)"
        )
    if f.iterate_when is not None and f.iterations < 2:
        raise ConfigError(
            f"filter.iterate_when = {f.iterate_when} with filter.iterations = {f.iterations}: "
            f"there is nothing to iterate; set filter.iterations >= 2 (or iterate_when: null)"
        )
    motion = make_motion(cfg.motion)
    noise = noise_from_config(cfg.noise, motion, dtype_of(cfg))
    assoc = AssocSettings(
        mode=cfg.assoc.mode,
        defer_new=effective_defer_new(cfg.assoc),
        gate_inflation=gate_inflation_of(cfg.assoc),
        jcbb_candidates=cfg.assoc.jcbb_candidates,
        jcbb_max_nodes=cfg.assoc.jcbb_max_nodes,
    )
    return SlamModel(
        noise=noise,
        gates=gates_from_config(cfg),
        motion=motion,
        meas=make_measurement(cfg.sensor),
        assoc=assoc,
        capacity=f.capacity,
        correction=correction,
        fej=f.fej,
        iterations=f.iterations,
        iterate_when=f.iterate_when,
        recovery=recovery_from_config(cfg),
    )


def recovery_from_config(cfg):
    """:class:`~dslam.filter.recover.RecoverySettings` of ``cfg.recover`` (None if off)."""
    r = cfg.recover
    if not r.enable:
        return None
    if cfg.assoc.mode != "known" or cfg.assoc.outlier_gate is None:
        raise ConfigError(
            f"recover.enable = true needs assoc.mode = known and an assoc.outlier_gate (it watches "
            f"the sightings of mapped landmarks that the gate rejects); this config has "
            f"assoc.mode = {cfg.assoc.mode}, assoc.outlier_gate = {cfg.assoc.outlier_gate}: set "
            f"them, or recover.enable: false"
        )
    sx, sy, sh = r.pose_std
    return RecoverySettings(
        frames=r.frames,
        min_rejected=r.min_rejected,
        reject_frac=float(r.reject_frac),
        pose_std=(float(sx), float(sy), math.radians(sh)),
    )


def fit_known_capacity(model: SlamModel, z_id, z_mask) -> SlamModel:
    """``model`` with its capacity cut to the landmark ids of the stream, with known association.

    A known-association filter takes one slot per distinct id and never frees it, so slots
    beyond the ids in z_id (T, M) (where z_mask) stay empty: they only carry zeros through
    every O(D^2) pass. The results are the same (to rounding); other modes, and streams with
    observations that have no id, are unchanged.
    """
    if model.assoc.mode != "known":
        return model
    z_id, z_mask = np.asarray(z_id), np.asarray(z_mask, bool)
    if np.any(z_mask & (z_id < 0)):  # an observation without an id is associated by nearest
        return model  # neighbour and may take a slot of its own: nothing to cut
    n = max(1, int(np.unique(z_id[z_mask & (z_id >= 0)]).size))
    return dataclasses.replace(model, capacity=n) if n < model.capacity else model
