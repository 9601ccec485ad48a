"""Float64 NumPy motion and measurement models with hand-derived Jacobians.

Independent of the JAX models (which use autodiff Jacobians), so that tests of
one against the other check both the maths and the derivatives. Also used by
the simulator to generate ground truth.
"""

from __future__ import annotations

import math

import numpy as np


def wrap(a):
    """Wrap to [-pi, pi) (same convention as the JAX code)."""
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


class AckermannNP:
    """See :class:`dslam.models.motion.Ackermann` for the equations."""

    control_dim = 2

    def __init__(self, L=2.83, H=0.76, a=3.78, b=0.50):
        self.L, self.H, self.a, self.b = float(L), float(H), float(a), float(b)

    def step(self, pose, u, dt):
        """Return (new pose (3,), F = d/dpose (3,3), G = d/du (3,2))."""
        L, H, a, b = self.L, self.H, self.a, self.b
        x, y, phi = pose
        ve, al = u
        k = math.tan(al)
        den = 1.0 - k * H / L
        vc = ve / den
        s, c = math.sin(phi), math.cos(phi)
        A = c - (k / L) * (a * s + b * c)
        B = s + (k / L) * (a * c - b * s)
        new = np.array([x + dt * vc * A, y + dt * vc * B, wrap(phi + dt * vc * k / L)])
        F = np.eye(3)
        F[0, 2] = dt * vc * (-s - (k / L) * (a * c - b * s))
        F[1, 2] = dt * vc * (c - (k / L) * (a * s + b * c))
        sec2 = 1.0 + k * k
        dvc_dve = 1.0 / den
        dvc_dal = ve * (H / L) * sec2 / den**2
        dA_dal = -(sec2 / L) * (a * s + b * c)
        dB_dal = (sec2 / L) * (a * c - b * s)
        G = np.array(
            [
                [dt * dvc_dve * A, dt * (dvc_dal * A + vc * dA_dal)],
                [dt * dvc_dve * B, dt * (dvc_dal * B + vc * dB_dal)],
                [dt * dvc_dve * k / L, dt * (dvc_dal * k / L + vc * sec2 / L)],
            ]
        )
        return new, F, G


class UnicycleNP:
    control_dim = 2

    def step(self, pose, u, dt):
        x, y, phi = pose
        v, w = u
        m = phi + 0.5 * w * dt
        sm, cm = math.sin(m), math.cos(m)
        new = np.array([x + v * dt * cm, y + v * dt * sm, wrap(phi + w * dt)])
        F = np.eye(3)
        F[0, 2] = -v * dt * sm
        F[1, 2] = v * dt * cm
        G = np.array([[dt * cm, -v * dt * sm * 0.5 * dt], [dt * sm, v * dt * cm * 0.5 * dt], [0.0, dt]])
        return new, F, G


class SE2NP:
    control_dim = 3

    def step(self, pose, u, dt):
        x, y, phi = pose
        dx, dy, dth = u
        s, c = math.sin(phi), math.cos(phi)
        new = np.array([x + c * dx - s * dy, y + s * dx + c * dy, wrap(phi + dth)])
        F = np.eye(3)
        F[0, 2] = -s * dx - c * dy
        F[1, 2] = c * dx - s * dy
        G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return new, F, G


class RangeBearingNP:
    """See :class:`dslam.models.measurement.RangeBearing`."""

    def __init__(self, offset_x=0.0, offset_y=0.0, bearing_offset=0.0):
        self.ox, self.oy, self.boff = float(offset_x), float(offset_y), float(bearing_offset)

    def sensor(self, pose):
        """Sensor position (2,) and its Jacobian wrt the pose (2, 3)."""
        s, c = math.sin(pose[2]), math.cos(pose[2])
        p = np.array([pose[0] + c * self.ox - s * self.oy, pose[1] + s * self.ox + c * self.oy])
        J = np.array([[1.0, 0.0, -s * self.ox - c * self.oy], [0.0, 1.0, c * self.ox - s * self.oy]])
        return p, J

    def predict(self, pose, lm):
        """Return (zhat (2,), Hx (2,3), Hl (2,2))."""
        p, Jp = self.sensor(pose)
        dx, dy = lm[0] - p[0], lm[1] - p[1]
        q = dx * dx + dy * dy
        r = math.sqrt(q)
        zhat = np.array([r, wrap(math.atan2(dy, dx) - pose[2] + self.boff)])
        Hl = np.array([[dx / r, dy / r], [-dy / q, dx / q]])
        Hx = -Hl @ Jp
        Hx[1, 2] -= 1.0
        return zhat, Hx, Hl

    def inverse(self, pose, z):
        """Return (landmark (2,), Gx (2,3), Gz (2,2))."""
        p, Jp = self.sensor(pose)
        r, b = z
        ang = pose[2] + b - self.boff
        ca, sa = math.cos(ang), math.sin(ang)
        lm = p + r * np.array([ca, sa])
        Gx = Jp.copy()
        Gx[0, 2] += -r * sa
        Gx[1, 2] += r * ca
        Gz = np.array([[ca, -r * sa], [sa, r * ca]])
        return lm, Gx, Gz


def motion_np_from_config(cfg):
    """NumPy motion model matching :func:`dslam.models.motion.make_motion`."""
    if cfg.model == "ackermann":
        return AckermannNP(cfg.wheelbase_m, cfg.encoder_offset_m, cfg.laser_forward_m, cfg.laser_side_m)
    if cfg.model == "unicycle":
        return UnicycleNP()
    if cfg.model == "se2":
        return SE2NP()
    raise ValueError(f"motion.model: unknown model {cfg.model!r}")


def meas_np_from_config(cfg):
    return RangeBearingNP(cfg.offset_x_m, cfg.offset_y_m, math.radians(cfg.bearing_offset_deg))
