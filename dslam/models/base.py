"""The plug-in interfaces of the filter: motion model, measurement model, correction.

Each is an abstract ``eqx.Module``; the filter (:class:`dslam.filter.model.SlamModel`) holds
one of each and calls only the methods below. A new model is one subclass: define the abstract
methods, and the others have defaults (Jacobians by ``jax.jacfwd``; the shipped models override
them in closed form because that is cheaper inside the scan). See ``docs/extending.md``.

Shapes: pose (3,) = (x, y, heading); control u (U,); observation z (2,) = (range, bearing);
landmark (2,). Geometry that does not change during a run is static
(``eqx.field(static=True)``), learnable arrays are leaves.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax

from dslam.models.geometry import wrap_angle


class AbstractMotionModel(eqx.Module):
    """pose (3,) x control (U,) x dt () -> next pose (3,).

    Subclasses define :meth:`step` and the two (static) fields ``control_dim`` (U) and
    ``angular_controls`` (indices of the controls given in degrees in a config, converted to
    radians by :func:`dslam.models.noise.noise_from_config`). Control noise enters the filter
    through the Jacobian G = d step / d u.
    """

    control_dim: eqx.AbstractVar[int]
    angular_controls: eqx.AbstractVar[tuple]
    #: True if ``step(T x, u, dt) == T step(x, u, dt)`` for every rigid motion T of the plane
    #: (the model moves by a body-frame displacement that depends on u and dt only). The filter
    #: then integrates the predictions between frames once per group
    #: (:mod:`dslam.filter.preint`); False (the safe default) keeps the step-by-step loop.
    se2_equivariant: ClassVar[bool] = False

    @abc.abstractmethod
    def step(self, pose, u, dt):
        """The pose (3,) after ``dt`` seconds with control ``u`` (U,), heading wrapped to [-pi, pi)."""

    def step_and_jacobians(self, pose, u, dt):
        """(next pose (3,), F = d/dpose (3, 3), G = d/du (3, U)); by default ``jax.jacfwd`` of :meth:`step`."""
        F, G = jax.jacfwd(self.step, argnums=(0, 1))(pose, u, dt)
        return self.step(pose, u, dt), F, G


class AbstractMeasurementModel(eqx.Module):
    """Landmark (2,) seen from pose (3,) -> observation z (2,) = (range, bearing).

    Subclasses define :meth:`predict` and :meth:`inverse`; the Jacobians default to
    ``jax.jacfwd``. The filter compares observations with :func:`innovation` (bearing wrapped).
    """

    @abc.abstractmethod
    def predict(self, pose, lm):
        """Expected observation (2,) of landmark ``lm`` (2,) from ``pose`` (3,)."""

    @abc.abstractmethod
    def inverse(self, pose, z):
        """Landmark position (2,) from ``pose`` (3,) and observation ``z`` (2,)."""

    def predict_and_jacobians(self, pose, lm):
        """(zhat (2,), Hx = d/dpose (2, 3), Hl = d/dlm (2, 2))."""
        Hx, Hl = jax.jacfwd(self.predict, argnums=(0, 1))(pose, lm)
        return self.predict(pose, lm), Hx, Hl

    def innovations_and_jacobians(self, pose, lms, z):
        """(nu (N, 2), Hx (N, 2, 3), Hl (N, 2, 2)) of observation ``z`` (2,) against landmarks ``lms`` (N, 2)."""
        zhat, Hx, Hl = jax.vmap(self.predict_and_jacobians, in_axes=(None, 0))(pose, lms)
        return innovation(z, zhat), Hx, Hl

    def inverse_and_jacobians(self, pose, z):
        """(lm (2,), Gx = d/dpose (2, 3), Gz = d/dz (2, 2))."""
        Gx, Gz = jax.jacfwd(self.inverse, argnums=(0, 1))(pose, z)
        return self.inverse(pose, z), Gx, Gz

    def safe_landmark(self, pose):
        """A landmark (2,) that stands in for an inactive slot: 1 m ahead of the pose (no 0/0)."""
        return pose[:2] + jnp.array([1.0, 0.0], dtype=pose.dtype)


def innovation(z, zhat):
    """z - zhat with the bearing wrapped; (..., 2)."""
    nu = z - zhat
    return nu.at[..., 1].set(wrap_angle(nu[..., 1]))


class AbstractCorrection(eqx.Module):
    """A learned correction of the filter's inputs and noise (see :mod:`dslam.learn.correction`).

    ``init_aux(dtype) -> aux`` is recurrent state carried through the scan (e.g. a control lag
    filter's); ``controls(u, dt, aux) -> (u', aux')`` and ``observations(z (M, 2)) -> z'``
    correct the inputs; ``control_scales(u, dt) -> (U,)`` and ``meas_scales(z) -> (2,)``
    multiply the noise standard deviations, which :meth:`scale_control_cov` /
    :meth:`scale_meas_cov` apply to a covariance.
    """

    @abc.abstractmethod
    def init_aux(self, dtype):
        """The recurrent state at the start of a run (a pytree; ``()`` for none)."""

    @abc.abstractmethod
    def controls(self, u, dt, aux):
        """(corrected control (U,), next aux)."""

    @abc.abstractmethod
    def observations(self, z):
        """Corrected observations (M, 2) of one frame."""

    @abc.abstractmethod
    def control_scales(self, u, dt):
        """(U,) multipliers of the control noise standard deviations."""

    @abc.abstractmethod
    def meas_scales(self, z):
        """(2,) multipliers of the measurement noise standard deviations of observation ``z`` (2,)."""

    def scale_control_cov(self, Q, u, dt):
        """Q (U, U) with its standard deviations multiplied by :meth:`control_scales`."""
        q = self.control_scales(u, dt)
        return q[:, None] * Q * q[None, :]

    def controls_sequence(self, u, dt, valid, aux):
        """:meth:`controls` over a whole sequence: u (N, U), dt (N,), valid (N,) bool (an invalid
        step leaves aux as it is) -> (corrected controls (N, U), final aux). By default a scan of
        :meth:`controls`; a correction whose recurrence has a closed form may override it."""

        def step(a, x):
            u2, a2 = self.controls(x[0], x[1], a)
            return jax.tree_util.tree_map(lambda n, o: jnp.where(x[2], n, o), a2, a), u2

        aux, u2 = lax.scan(step, aux, (u, dt, valid))
        return u2, aux

    def scale_meas_cov(self, R, z):
        """R (2, 2) with its standard deviations multiplied by :meth:`meas_scales`."""
        r = self.meas_scales(z)
        return r[:, None] * R * r[None, :]


class NoCorrection(AbstractCorrection):
    """The plain EKF: inputs and noise as they are (no leaves, nothing to train)."""

    def init_aux(self, dtype):
        return ()

    def controls(self, u, dt, aux):
        return u, aux

    def controls_sequence(self, u, dt, valid, aux):
        return u, aux

    def observations(self, z):
        return z

    def control_scales(self, u, dt):
        return jnp.ones_like(u)

    def meas_scales(self, z):
        return jnp.ones_like(z)

    def scale_control_cov(self, Q, u, dt):
        return Q

    def scale_meas_cov(self, R, z):
        return R


def as_correction(c) -> AbstractCorrection:
    """``None`` -> :class:`NoCorrection` (the old way to say "no correction" keeps working)."""
    return NoCorrection() if c is None else c


def has_correction(model) -> bool:
    """True if ``model`` (a SlamModel) carries a correction other than :class:`NoCorrection`."""
    return not isinstance(model.correction, NoCorrection)
