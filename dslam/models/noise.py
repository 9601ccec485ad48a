"""Filter noise parameters, kept positive by a log-std parametrisation.

``NoiseParams`` is a pytree of arrays: differentiate through it, ``vmap`` over a
batch of them, train it with optax. Zero standard deviations in a config map to
a floor of 1e-12 (log-std cannot hold 0); that floor is numerically invisible.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from dslam.errors import ConfigError

STD_FLOOR = 1e-12


class NoiseParams(eqx.Module):
    """Log standard deviations of every noise source.

    Attributes:
        log_control_std: (U,) control noise [control units].
        log_pose_std: (3,) additive pose noise density [m/sqrt(s), m/sqrt(s), rad/sqrt(s)].
        log_meas_std: (2,) range [m] and bearing [rad] noise.
        log_init_std: (3,) initial pose std [m, m, rad].
        log_control_scale: (U,) scale of a stream-supplied control covariance.
        log_meas_scale: (2,) scale of a stream-supplied measurement covariance.
    """

    log_control_std: jnp.ndarray
    log_pose_std: jnp.ndarray
    log_meas_std: jnp.ndarray
    log_init_std: jnp.ndarray
    log_control_scale: jnp.ndarray
    log_meas_scale: jnp.ndarray

    def control_cov(self, u_cov=None):
        """(U, U) control covariance; ``u_cov`` (U, U) from the stream is scaled if given."""
        if u_cov is None:
            return jnp.diag(jnp.exp(2.0 * self.log_control_std))
        s = jnp.exp(self.log_control_scale)
        return s[:, None] * u_cov * s[None, :]

    def pose_cov_rate(self):
        """(3, 3) additive pose noise covariance per second."""
        return jnp.diag(jnp.exp(2.0 * self.log_pose_std))

    def meas_cov(self, z_cov=None):
        """(2, 2) measurement covariance; ``z_cov`` (2, 2) from the stream is scaled if given."""
        if z_cov is None:
            return jnp.diag(jnp.exp(2.0 * self.log_meas_std))
        s = jnp.exp(self.log_meas_scale)
        return s[:, None] * z_cov * s[None, :]

    def init_cov(self):
        """(3, 3) initial pose covariance."""
        return jnp.diag(jnp.exp(2.0 * self.log_init_std))

    def stds(self) -> dict:
        """Natural-unit standard deviations (angles in degrees), for reports."""
        deg = 180.0 / math.pi
        return {
            "control_std": np.exp(np.asarray(self.log_control_std)).tolist(),
            "pose_std": np.exp(np.asarray(self.log_pose_std)).tolist(),
            "range_std_m": float(np.exp(self.log_meas_std[0])),
            "bearing_std_deg": float(np.exp(self.log_meas_std[1]) * deg),
            "init_std": (np.exp(np.asarray(self.log_init_std)) * np.array([1, 1, deg])).tolist(),
            "control_scale": np.exp(np.asarray(self.log_control_scale)).tolist(),
            "meas_scale": np.exp(np.asarray(self.log_meas_scale)).tolist(),
        }


def _log(x):
    return np.log(np.maximum(np.asarray(x, dtype=np.float64), STD_FLOOR))


def noise_from_config(noise_cfg, motion_model, dtype=jnp.float64) -> NoiseParams:
    """``NoiseParams`` from a :class:`NoiseConfig` (degrees converted to radians).

    ``motion_model`` supplies ``control_dim`` and ``angular_controls``; the
    config's ``control_std`` must have ``control_dim`` entries.
    """
    U = motion_model.control_dim
    cs = np.asarray(noise_cfg.control_std, dtype=np.float64)
    if cs.shape != (U,):
        raise ConfigError(
            f"noise.control_std has {cs.size} entries; the motion model needs {U} "
            f"(motion.model ackermann / unicycle: 2, se2: 3)"
        )
    cs = cs.copy()
    for i in motion_model.angular_controls:
        cs[i] = math.radians(cs[i])
    ps = np.array(noise_cfg.pose_std, dtype=np.float64)
    ps[2] = math.radians(ps[2])
    ms = np.array([noise_cfg.range_std_m, math.radians(noise_cfg.bearing_std_deg)])
    ini = np.array(noise_cfg.init_std, dtype=np.float64)
    ini[2] = math.radians(ini[2])
    scale_u = np.ones(U)
    scale_z = np.ones(2)
    arr = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return NoiseParams(
        arr(_log(cs)), arr(_log(ps)), arr(_log(ms)), arr(_log(ini)), arr(np.log(scale_u)), arr(np.log(scale_z))
    )
