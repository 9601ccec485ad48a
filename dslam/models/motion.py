"""Pluggable motion models: pose (3,) x control (U,) x dt -> next pose (3,).

Each model is a small :class:`~dslam.models.base.AbstractMotionModel` with static
(non-learnable) geometry, a ``step`` method and a closed-form ``step_and_jacobians`` (cheaper inside the scan;
tests check it against ``jax.jacfwd`` of ``step`` and against the independent
NumPy reference in ``dslam.reference``). Control noise enters through the Jacobian with respect to the controls.

Discretisation: Ackermann is Euler-integrated over each step (as in the
reference EKF published with the car-park dataset); the unicycle uses the
midpoint heading; SE(2) increments compose exactly. Trigonometry goes through
:mod:`dslam.models.fastmath` (vectorisable; a few ulp from libm), because a
vmap-batched sweep evaluates it for every point at every prediction.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from dslam.models import fastmath
from dslam.models.base import AbstractMotionModel
from dslam.models.geometry import wrap_angle


class Ackermann(AbstractMotionModel):
    """ACFR utility car (Guivant & Nebot); the pose is the laser-carrying frame.

    Control u = (v_e, alpha): speed measured at the rear-left encoder [m/s] and
    steering angle [rad]. Axle-centre speed v_c = v_e / (1 - tan(alpha) H / L);
    xdot = v_c cos(phi) - (v_c/L) tan(alpha) (a sin(phi) + b cos(phi)),
    ydot = v_c sin(phi) + (v_c/L) tan(alpha) (a cos(phi) - b sin(phi)),
    phidot = (v_c/L) tan(alpha).
    """

    wheelbase: float = eqx.field(static=True, default=2.83)  # L
    encoder_offset: float = eqx.field(static=True, default=0.76)  # H
    laser_forward: float = eqx.field(static=True, default=3.78)  # a
    laser_side: float = eqx.field(static=True, default=0.50)  # b
    control_dim: int = eqx.field(static=True, default=2)
    angular_controls: tuple = eqx.field(static=True, default=(1,))
    se2_equivariant = True  # a body-frame displacement rotated by the heading

    def rates(self, pose, u):
        """(3,) pose rates for pose (3,) and control (2,)."""
        L, H, a, b = self.wheelbase, self.encoder_offset, self.laser_forward, self.laser_side
        phi = pose[2]
        v_e, alpha = u[0], u[1]
        k = fastmath.tan(alpha)
        v_c = v_e / (1.0 - k * H / L)
        s, c = fastmath.sincos(phi)
        w = v_c * k / L
        return jnp.stack([v_c * c - w * (a * s + b * c), v_c * s + w * (a * c - b * s), w])

    def step(self, pose, u, dt):
        """Next pose (3,) after ``dt`` seconds with control ``u`` (2,)."""
        new = pose + dt * self.rates(pose, u)
        return new.at[2].set(wrap_angle(new[2]))

    def step_and_jacobians(self, pose, u, dt):
        """(next pose (3,), F = d/dpose (3,3), G = d/du (3,2)) in closed form
        (a test checks them against ``jax.jacfwd``)."""
        L, H, a, b = self.wheelbase, self.encoder_offset, self.laser_forward, self.laser_side
        s, c = fastmath.sincos(pose[2])
        ve, al = u[0], u[1]
        k = fastmath.tan(al)
        den = 1.0 - k * H / L
        vc = ve / den
        A = c - (k / L) * (a * s + b * c)
        B = s + (k / L) * (a * c - b * s)
        new = jnp.stack([pose[0] + dt * vc * A, pose[1] + dt * vc * B, wrap_angle(pose[2] + dt * vc * k / L)])
        zero, one = jnp.zeros_like(vc), jnp.ones_like(vc)
        F = jnp.stack(
            [
                jnp.stack([one, zero, dt * vc * (-s - (k / L) * (a * c - b * s))]),
                jnp.stack([zero, one, dt * vc * (c - (k / L) * (a * s + b * c))]),
                jnp.stack([zero, zero, one]),
            ]
        )
        sec2 = 1.0 + k * k
        dvc_dal = ve * (H / L) * sec2 / den**2
        G = jnp.stack(
            [
                jnp.stack([dt * A / den, dt * (dvc_dal * A - vc * (sec2 / L) * (a * s + b * c))]),
                jnp.stack([dt * B / den, dt * (dvc_dal * B + vc * (sec2 / L) * (a * c - b * s))]),
                jnp.stack([dt * k / (L * den), dt * (dvc_dal * k / L + vc * sec2 / L)]),
            ]
        )
        return new, F, G


class Unicycle(AbstractMotionModel):
    """Differential-drive robot: u = (v [m/s], omega [rad/s]), midpoint heading."""

    control_dim: int = eqx.field(static=True, default=2)
    angular_controls: tuple = eqx.field(static=True, default=(1,))
    se2_equivariant = True

    def step(self, pose, u, dt):
        v, w = u[0], u[1]
        m = pose[2] + 0.5 * w * dt
        sm, cm = fastmath.sincos(m)
        new = jnp.stack([pose[0] + v * dt * cm, pose[1] + v * dt * sm, pose[2] + w * dt])
        return new.at[2].set(wrap_angle(new[2]))

    def step_and_jacobians(self, pose, u, dt):
        """(next pose, F (3,3), G (3,2)) in closed form."""
        v, w = u[0], u[1]
        m = pose[2] + 0.5 * w * dt
        sm, cm = fastmath.sincos(m)
        new = jnp.stack([pose[0] + v * dt * cm, pose[1] + v * dt * sm, wrap_angle(pose[2] + w * dt)])
        zero, one = jnp.zeros_like(v), jnp.ones_like(v)
        F = jnp.stack(
            [jnp.stack([one, zero, -v * dt * sm]), jnp.stack([zero, one, v * dt * cm]), jnp.stack([zero, zero, one])]
        )
        G = jnp.stack(
            [
                jnp.stack([dt * cm, -0.5 * v * dt * dt * sm]),
                jnp.stack([dt * sm, 0.5 * v * dt * dt * cm]),
                jnp.stack([zero, dt * one]),
            ]
        )
        return new, F, G


class SE2Odometry(AbstractMotionModel):
    """Relative-pose increments u = (dx, dy, dtheta) in the body frame; dt is unused."""

    control_dim: int = eqx.field(static=True, default=3)
    angular_controls: tuple = eqx.field(static=True, default=(2,))
    se2_equivariant = True

    def step(self, pose, u, dt):
        s, c = fastmath.sincos(pose[2])
        new = jnp.stack([pose[0] + c * u[0] - s * u[1], pose[1] + s * u[0] + c * u[1], pose[2] + u[2]])
        return new.at[2].set(wrap_angle(new[2]))

    def step_and_jacobians(self, pose, u, dt):
        """(next pose, F (3,3), G (3,3)) in closed form."""
        s, c = fastmath.sincos(pose[2])
        new = jnp.stack([pose[0] + c * u[0] - s * u[1], pose[1] + s * u[0] + c * u[1], wrap_angle(pose[2] + u[2])])
        zero, one = jnp.zeros_like(c), jnp.ones_like(c)
        F = jnp.stack(
            [
                jnp.stack([one, zero, -s * u[0] - c * u[1]]),
                jnp.stack([zero, one, c * u[0] - s * u[1]]),
                jnp.stack([zero, zero, one]),
            ]
        )
        G = jnp.stack([jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])])
        return new, F, G


def make_motion(cfg) -> AbstractMotionModel:
    """Motion model from a :class:`dslam.config.schema.MotionConfig`."""
    if cfg.model == "ackermann":
        return Ackermann(
            wheelbase=cfg.wheelbase_m,
            encoder_offset=cfg.encoder_offset_m,
            laser_forward=cfg.laser_forward_m,
            laser_side=cfg.laser_side_m,
        )
    if cfg.model == "unicycle":
        return Unicycle()
    if cfg.model == "se2":
        return SE2Odometry()
    raise ValueError(f"motion.model: unknown model {cfg.model!r} (ackermann, unicycle, se2)")
