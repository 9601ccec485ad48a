"""``SlamModel``: everything the filter needs, as one pytree.

Static structure (motion model, measurement model, association settings,
capacity) sits in static fields; learnable arrays (noise parameters, an
optional neural correction) are leaves, so ``eqx.filter_jit``/``filter_grad``
and ``jax.vmap`` over a batch of parameters work on the whole model.
"""

from __future__ import annotations

from typing import Optional

import equinox as eqx
import jax.numpy as jnp

from dslam.filter.recover import RecoverySettings
from dslam.models.base import (
    AbstractCorrection,
    AbstractMeasurementModel,
    AbstractMotionModel,
    NoCorrection,
    as_correction,
)
from dslam.models.noise import NoiseParams


class AssocSettings(eqx.Module):
    """Data association structure (static): ``mode`` is "known", "nn" or "jcbb"; ``defer_new``:
    the deferred-initialisation factor (``assoc.defer_new``, see
    :func:`dslam.filter.observe.poorly_linearised`), None = off."""

    mode: str = eqx.field(static=True, default="nn")
    defer_new: Optional[float] = eqx.field(static=True, default=None)
    #: (range variance [m^2], bearing variance [rad^2]) added to R in the association tests only
    #: (``assoc.gate_inflation_*``; None = off; never with the known association)
    gate_inflation: Optional[tuple] = eqx.field(static=True, default=None)
    jcbb_candidates: int = eqx.field(static=True, default=4)  # assoc.jcbb_candidates
    jcbb_max_nodes: int = eqx.field(static=True, default=2000)  # assoc.jcbb_max_nodes


def make_gates(gate=5.99, new_gate=40.0, outlier_gate=None, dtype=jnp.float64):
    """(3,) array [update gate, new-landmark gate, known-mode outlier gate (None = off)].

    Gates are array leaves (not static) so that a sweep can vmap over them; they
    only enter comparisons, so they carry no gradient.
    """
    return jnp.asarray([gate, new_gate, GATE_OFF if outlier_gate is None else outlier_gate], dtype)


GATE_OFF = 1e30


class SlamModel(eqx.Module):
    """The filter's models and parameters.

    ``motion`` and ``meas`` are the plug-in models (:class:`~dslam.models.base.AbstractMotionModel`,
    :class:`~dslam.models.base.AbstractMeasurementModel`); ``correction`` an
    :class:`~dslam.models.base.AbstractCorrection` (e.g. :class:`dslam.learn.correction.Correction`):
    ``init_aux(dtype) -> aux`` (a pytree of recurrent state carried through the scan, e.g. a
    control lag filter), ``controls(u, dt, aux) -> (u', aux')``, ``observations(z) -> z'`` and the
    noise std multipliers. :class:`~dslam.models.base.NoCorrection` (the default; ``None`` is
    turned into it) = the plain EKF.
    """

    noise: NoiseParams
    gates: jnp.ndarray
    motion: AbstractMotionModel = eqx.field(static=True)
    meas: AbstractMeasurementModel = eqx.field(static=True)
    assoc: AssocSettings = eqx.field(static=True)
    capacity: int = eqx.field(static=True)
    correction: AbstractCorrection = eqx.field(default_factory=NoCorrection, converter=as_correction)
    fej: bool = eqx.field(static=True, default=False)  # first-estimates Jacobian EKF (filter.fej)
    iterations: int = eqx.field(static=True, default=1)  # linearisations per update (filter.iterations)
    iterate_when: Optional[float] = eqx.field(static=True, default=None)  # filter.iterate_when
    recovery: Optional[RecoverySettings] = eqx.field(static=True, default=None)  # recover.*, None = off

    def init_aux(self, dtype):
        return self.correction.init_aux(dtype)

    def controls(self, u, dt, aux):
        return self.correction.controls(u, dt, aux)

    def observations(self, z):
        return self.correction.observations(z)

    def control_cov(self, u, dt, u_cov=None):
        return self.correction.scale_control_cov(self.noise.control_cov(u_cov), u, dt)

    def meas_cov(self, z, z_cov=None):
        return self.correction.scale_meas_cov(self.noise.meas_cov(z_cov), z)

    def astype(self, dtype) -> "SlamModel":
        """Cast every floating leaf to ``dtype``."""

        def cast(x):
            if eqx.is_array(x) and jnp.issubdtype(x.dtype, jnp.floating):
                return x.astype(dtype)
            return x

        import jax

        return jax.tree_util.tree_map(cast, self)
