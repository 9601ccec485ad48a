"""Range-bearing measurement model with a configurable sensor mounting."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp

from dslam.models import fastmath
from dslam.models.base import AbstractMeasurementModel, innovation  # noqa: F401  (innovation: re-exported)
from dslam.models.geometry import wrap_angle


def _range_and_jacobians(dx, dy, jx, jy):
    """(r, Hx (..., 2, 3), Hl (..., 2, 2)) for landmark offsets (dx, dy) (...) from the sensor,
    whose derivative by the heading is (jx, jy)."""
    q = dx * dx + dy * dy
    r = jnp.sqrt(q)
    h00, h01, h10, h11 = dx / r, dy / r, -dy / q, dx / q
    Hl = jnp.stack([jnp.stack([h00, h01], -1), jnp.stack([h10, h11], -1)], -2)
    Hx = jnp.stack(
        [
            jnp.stack([-h00, -h01, -(h00 * jx + h01 * jy)], -1),
            jnp.stack([-h10, -h11, -(h10 * jx + h11 * jy) - 1.0], -1),
        ],
        -2,
    )
    return r, Hx, Hl


class RangeBearing(AbstractMeasurementModel):
    """z = (range, bearing) of landmark l (2,) seen from pose (3,).

    The sensor sits at ``offset`` (forward, left) [m] in the pose frame; the
    expected bearing is atan2(l - p_s) - phi + ``bearing_offset`` (car park: +pi/2,
    the scan's 90-degree beam looks forward), wrapped to [-pi, pi).
    """

    offset_x: float = eqx.field(static=True, default=0.0)
    offset_y: float = eqx.field(static=True, default=0.0)
    bearing_offset: float = eqx.field(static=True, default=0.0)

    def _sensor(self, pose):
        """Sensor position (sx, sy) in the world and its derivative (jx, jy) by the heading."""
        c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
        return (
            pose[0] + c * self.offset_x - s * self.offset_y,
            pose[1] + s * self.offset_x + c * self.offset_y,
            -s * self.offset_x - c * self.offset_y,
            c * self.offset_x - s * self.offset_y,
        )

    def sensor_xy(self, pose):
        """(2,) sensor position in the world."""
        return jnp.stack(self._sensor(pose)[:2])

    def predict(self, pose, lm):
        """Expected (range, bearing) (2,) of landmark ``lm`` (2,)."""
        d = lm - self.sensor_xy(pose)
        r = jnp.sqrt(d[0] ** 2 + d[1] ** 2)
        b = wrap_angle(jnp.arctan2(d[1], d[0]) - pose[2] + self.bearing_offset)
        return jnp.stack([r, b])

    def predict_and_jacobians(self, pose, lm):
        """(zhat (2,), Hx (2, 3), Hl (2, 2)) with closed-form Jacobians.

        Cheaper than ``jax.jacfwd`` inside the association loop; a test checks
        them against autodiff.
        """
        sx, sy, jx, jy = self._sensor(pose)  # (jx, jy) = d(sensor)/d(phi)
        dx, dy = lm[0] - sx, lm[1] - sy
        r, Hx, Hl = _range_and_jacobians(dx, dy, jx, jy)
        zhat = jnp.stack([r, wrap_angle(jnp.arctan2(dy, dx) - pose[2] + self.bearing_offset)])
        return zhat, Hx, Hl

    def innovations_and_jacobians(self, pose, lms, z):
        """(nu (N, 2), Hx (N, 2, 3), Hl (N, 2, 2)) of observation z (2,) against landmarks lms (N, 2).

        The association's statistics for every slot, vectorisable: the bearing
        innovation is the angle from the landmark direction d to the measured beam
        u = (cos, sin)(phi + z_b - bearing_offset), ``atan2(d x u, d . u)``, already in
        [-pi, pi] (no wraps), with :func:`dslam.models.fastmath.atan2`. Equals
        ``innovation(z, predict_and_jacobians(pose, l)[0])`` to a few ulp (tested).
        """
        sx, sy, jx, jy = self._sensor(pose)
        dx, dy = lms[:, 0] - sx, lms[:, 1] - sy
        r, Hx, Hl = _range_and_jacobians(dx, dy, jx, jy)
        su, cu = fastmath.sincos(pose[2] + z[1] - self.bearing_offset)
        nu = jnp.stack([z[0] - r, fastmath.atan2(dx * su - dy * cu, dx * cu + dy * su)], -1)
        return nu, Hx, Hl

    def inverse(self, pose, z):
        """Landmark position (2,) from pose (3,) and observation z (2,)."""
        ang = pose[2] + z[1] - self.bearing_offset
        return self.sensor_xy(pose) + z[0] * jnp.stack([jnp.cos(ang), jnp.sin(ang)])

    def inverse_and_jacobians(self, pose, z):
        """(l (2,), Gx (2, 3), Gz (2, 2)): ``inverse`` and its closed-form Jacobians."""
        sx, sy, jx, jy = self._sensor(pose)
        ang = pose[2] + z[1] - self.bearing_offset
        ca, sa = jnp.cos(ang), jnp.sin(ang)
        lm = jnp.stack([sx + z[0] * ca, sy + z[0] * sa])
        one, zero = jnp.ones_like(ca), jnp.zeros_like(ca)
        Gx = jnp.stack([jnp.stack([one, zero, jx - z[0] * sa]), jnp.stack([zero, one, jy + z[0] * ca])])
        Gz = jnp.stack([jnp.stack([ca, -z[0] * sa]), jnp.stack([sa, z[0] * ca])])
        return lm, Gx, Gz

    def safe_landmark(self, pose):
        """A landmark position 1 m from the sensor: stands in for inactive slots (no 0/0)."""
        return self.sensor_xy(pose) + jnp.array([1.0, 0.0], dtype=pose.dtype)


def make_measurement(cfg) -> RangeBearing:
    """Measurement model from a :class:`dslam.config.schema.SensorConfig`."""
    return RangeBearing(
        offset_x=cfg.offset_x_m, offset_y=cfg.offset_y_m, bearing_offset=math.radians(cfg.bearing_offset_deg)
    )
