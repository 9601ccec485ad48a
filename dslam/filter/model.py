"""``SlamModel``: everything the filter needs, as one pytree.

Static structure (motion model, measurement model, association settings,
capacity) sits in static fields; learnable arrays (noise parameters, an
optional neural correction) are leaves, so ``eqx.filter_jit``/``filter_grad``
and ``jax.vmap`` over a batch of parameters work on the whole model.
"""

from __future__ import annotations

from typing import Any, Optional

import equinox as eqx
import jax.numpy as jnp

from dslam.models.noise import NoiseParams


class AssocSettings(eqx.Module):
    """Data association settings (static)."""

    mode: str = eqx.field(static=True, default="nn")          # "known" or "nn"
    gate: float = eqx.field(static=True, default=5.99)
    new_gate: float = eqx.field(static=True, default=40.0)
    outlier_gate: Optional[float] = eqx.field(static=True, default=None)


class SlamModel(eqx.Module):
    """The filter's models and parameters.

    ``correction`` is an optional module with methods ``controls(u, dt) -> u'``,
    ``observations(z) -> z'`` and ``noise_scales(u, dt) -> (q (U,), r (2,))``
    (see ``dslam.learn.correction``); None means the plain EKF.
    """

    noise: NoiseParams
    motion: Any = eqx.field(static=True)
    meas: Any = eqx.field(static=True)
    assoc: AssocSettings = eqx.field(static=True)
    capacity: int = eqx.field(static=True)
    correction: Any = None

    def controls(self, u, dt):
        return u if self.correction is None else self.correction.controls(u, dt)

    def observations(self, z):
        return z if self.correction is None else self.correction.observations(z)

    def control_cov(self, u, dt, u_cov=None):
        Q = self.noise.control_cov(u_cov)
        if self.correction is None:
            return Q
        q, _ = self.correction.noise_scales(u, dt)
        return q[:, None] * Q * q[None, :]

    def meas_cov(self, z, z_cov=None):
        R = self.noise.meas_cov(z_cov)
        if self.correction is None:
            return R
        r = self.correction.meas_scales(z)
        return r[:, None] * R * r[None, :]

    def astype(self, dtype) -> "SlamModel":
        """Cast every floating leaf to ``dtype``."""
        def cast(x):
            if eqx.is_array(x) and jnp.issubdtype(x.dtype, jnp.floating):
                return x.astype(dtype)
            return x
        import jax
        return jax.tree_util.tree_map(cast, self)
