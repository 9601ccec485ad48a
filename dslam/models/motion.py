"""Pluggable motion models: pose (3,) x control (U,) x dt -> next pose (3,).

Each model is a small ``eqx.Module`` with static (non-learnable) geometry and a
``step`` method; the filter takes Jacobians with ``jax.jacfwd`` (the NumPy
reference in ``dslam.reference`` uses hand-derived ones, so the two check each
other). Control noise enters through the Jacobian with respect to the controls.

Discretisation: Ackermann is Euler-integrated over each step (as in the
reference EKF published with the car-park dataset); the unicycle uses the
midpoint heading; SE(2) increments compose exactly.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from dslam.models.geometry import wrap_angle


class Ackermann(eqx.Module):
    """ACFR utility car (Guivant & Nebot); the pose is the laser-carrying frame.

    Control u = (v_e, alpha): speed measured at the rear-left encoder [m/s] and
    steering angle [rad]. Axle-centre speed v_c = v_e / (1 - tan(alpha) H / L);
    xdot = v_c cos(phi) - (v_c/L) tan(alpha) (a sin(phi) + b cos(phi)),
    ydot = v_c sin(phi) + (v_c/L) tan(alpha) (a cos(phi) - b sin(phi)),
    phidot = (v_c/L) tan(alpha).
    """

    wheelbase: float = eqx.field(static=True, default=2.83)   # L
    encoder_offset: float = eqx.field(static=True, default=0.76)  # H
    laser_forward: float = eqx.field(static=True, default=3.78)   # a
    laser_side: float = eqx.field(static=True, default=0.50)      # b
    control_dim: int = eqx.field(static=True, default=2)
    angular_controls: tuple = eqx.field(static=True, default=(1,))

    def rates(self, pose, u):
        """(3,) pose rates for pose (3,) and control (2,)."""
        L, H, a, b = self.wheelbase, self.encoder_offset, self.laser_forward, self.laser_side
        phi = pose[2]
        v_e, alpha = u[0], u[1]
        k = jnp.tan(alpha)
        v_c = v_e / (1.0 - k * H / L)
        s, c = jnp.sin(phi), jnp.cos(phi)
        w = v_c * k / L
        return jnp.stack([v_c * c - w * (a * s + b * c), v_c * s + w * (a * c - b * s), w])

    def step(self, pose, u, dt):
        """Next pose (3,) after ``dt`` seconds with control ``u`` (2,)."""
        new = pose + dt * self.rates(pose, u)
        return new.at[2].set(wrap_angle(new[2]))


class Unicycle(eqx.Module):
    """Differential-drive robot: u = (v [m/s], omega [rad/s]), midpoint heading."""

    control_dim: int = eqx.field(static=True, default=2)
    angular_controls: tuple = eqx.field(static=True, default=(1,))

    def step(self, pose, u, dt):
        v, w = u[0], u[1]
        m = pose[2] + 0.5 * w * dt
        new = jnp.stack([pose[0] + v * dt * jnp.cos(m), pose[1] + v * dt * jnp.sin(m), pose[2] + w * dt])
        return new.at[2].set(wrap_angle(new[2]))


class SE2Odometry(eqx.Module):
    """Relative-pose increments u = (dx, dy, dtheta) in the body frame; dt is unused."""

    control_dim: int = eqx.field(static=True, default=3)
    angular_controls: tuple = eqx.field(static=True, default=(2,))

    def step(self, pose, u, dt):
        c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
        new = jnp.stack([pose[0] + c * u[0] - s * u[1], pose[1] + s * u[0] + c * u[1], pose[2] + u[2]])
        return new.at[2].set(wrap_angle(new[2]))


def make_motion(cfg) -> eqx.Module:
    """Motion model from a :class:`dslam.config.schema.MotionConfig`."""
    if cfg.model == "ackermann":
        return Ackermann(wheelbase=cfg.wheelbase_m, encoder_offset=cfg.encoder_offset_m,
                         laser_forward=cfg.laser_forward_m, laser_side=cfg.laser_side_m)
    if cfg.model == "unicycle":
        return Unicycle()
    if cfg.model == "se2":
        return SE2Odometry()
    raise ValueError(f"motion.model: unknown model {cfg.model!r} (ackermann, unicycle, se2)")
