"""A new motion model in one file: a differential-drive robot driven by its wheel speeds."""

import equinox as eqx
import jax.numpy as jnp

from dslam.models.base import AbstractMotionModel
from dslam.models.geometry import wrap_angle


class DiffDrive(AbstractMotionModel):
    """u = (v_left, v_right) wheel speeds [m/s]; ``track`` the distance between the wheels [m]."""

    track: float = eqx.field(static=True, default=0.5)
    control_dim: int = eqx.field(static=True, default=2)
    angular_controls: tuple = eqx.field(static=True, default=())   # no control is an angle

    def step(self, pose, u, dt):
        v, w = 0.5 * (u[0] + u[1]), (u[1] - u[0]) / self.track
        heading = pose[2] + 0.5 * w * dt                               # midpoint heading
        return jnp.stack([pose[0] + v * dt * jnp.cos(heading), pose[1] + v * dt * jnp.sin(heading),
                          wrap_angle(pose[2] + w * dt)])
