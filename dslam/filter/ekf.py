"""EKF-SLAM building blocks on a fixed-capacity state (pure JAX functions).

All functions exploit the sparsity of the models: prediction touches only the
pose rows/columns (O(D)); an update is a rank-2 Joseph-form correction (O(D^2));
an initialisation writes one block row/column (O(D)). No (D, D) matrix product
is ever formed.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from dslam.filter.state import SlamState
from dslam.models.geometry import wrap_angle
from dslam.models.measurement import innovation

BIG = 1e30  # stands for "no landmark" in distance comparisons (finite: no inf * 0 in gradients)


def _sym(a):
    return 0.5 * (a + a.T)


def inv2(S):
    """Closed-form inverse of symmetric 2x2 matrices (..., 2, 2) (no LAPACK call)."""
    a, b, d = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
    det = a * d - b * b
    row0 = jnp.stack([d, -b], -1)
    row1 = jnp.stack([-b, a], -1)
    return jnp.stack([row0, row1], -2) / det[..., None, None]


def logdet2(S):
    """log det of symmetric positive definite 2x2 matrices (...,)."""
    return jnp.log(S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] ** 2)


def predict(state: SlamState, motion, u, dt, control_cov, pose_cov_rate) -> SlamState:
    """Propagate the pose through ``motion`` for ``dt`` with control ``u`` (U,).

    P_xx <- F P_xx F^T + G Sigma_u G^T + Q_pose dt;  P_xl <- F P_xl.
    ``control_cov`` (U, U); ``pose_cov_rate`` (3, 3) per second.
    """
    pose = state.mean[:3]
    F, G = jax.jacfwd(motion.step, argnums=(0, 1))(pose, u, dt)
    new_pose = motion.step(pose, u, dt)
    P = state.cov
    P = P.at[:3, :].set(F @ P[:3, :])
    P = P.at[:, :3].set(P[:, :3] @ F.T)
    Q = G @ control_cov @ G.T + pose_cov_rate * dt
    P = P.at[:3, :3].set(_sym(P[:3, :3] + Q))
    return state._replace(mean=state.mean.at[:3].set(new_pose), cov=P)


class AssocStats(NamedTuple):
    """Innovation statistics of one observation against every slot (N leading).

    nu (N, 2), S (N, 2, 2), d (N,) Mahalanobis distance, Hx (N, 2, 3), Hl (N, 2, 2).
    Inactive slots are evaluated at a safe stand-in landmark; mask them with ``active``.
    """

    nu: jnp.ndarray
    S: jnp.ndarray
    d: jnp.ndarray
    Hx: jnp.ndarray
    Hl: jnp.ndarray


def assoc_stats(state: SlamState, meas, z, R) -> AssocStats:
    """Innovation, its covariance and Mahalanobis distance for every slot."""
    N = state.capacity
    pose = state.mean[:3]
    lms = state.mean[3:].reshape(N, 2)
    lms = jnp.where(state.active[:, None], lms, meas.safe_landmark(pose)[None, :])
    zhat = jax.vmap(meas.predict, in_axes=(None, 0))(pose, lms)
    Hx, Hl = jax.vmap(jax.jacfwd(meas.predict, argnums=(0, 1)), in_axes=(None, 0))(pose, lms)
    P = state.cov
    Pxx = P[:3, :3]
    Pxl = P[:3, 3:].reshape(3, N, 2).transpose(1, 0, 2)            # (N, 3, 2)
    Pll = jnp.diagonal(P[3:, 3:].reshape(N, 2, N, 2), axis1=0, axis2=2).transpose(2, 0, 1)  # (N, 2, 2)
    HxPxl = Hx @ Pxl @ jnp.swapaxes(Hl, 1, 2)
    S = Hx @ Pxx @ jnp.swapaxes(Hx, 1, 2) + HxPxl + jnp.swapaxes(HxPxl, 1, 2) \
        + Hl @ Pll @ jnp.swapaxes(Hl, 1, 2) + R
    S = 0.5 * (S + jnp.swapaxes(S, 1, 2))
    nu = innovation(z[None, :], zhat)
    d = jnp.einsum("ni,nij,nj->n", nu, inv2(S), nu)
    return AssocStats(nu, S, d, Hx, Hl)


def _slot_cols(M, j):
    """Columns 3+2j, 3+2j+1 of ``M`` (D, D) -> (D, 2)."""
    return lax.dynamic_slice_in_dim(M, 3 + 2 * j, 2, axis=1)


def update(state: SlamState, j, nu, S, Hx, Hl, R) -> SlamState:
    """Joseph-form EKF update of slot ``j`` with innovation ``nu`` (2,), S (2, 2).

    H = [Hx (2,3) at the pose, Hl (2,2) at slot j]; K = P H^T S^-1;
    P <- (I - K H) P (I - K H)^T + K R K^T (evaluated in O(D^2)), symmetrised.
    """
    P = state.cov
    PHt = P[:, :3] @ Hx.T + _slot_cols(P, j) @ Hl.T                 # (D, 2)
    K = PHt @ inv2(S)
    mean = state.mean + K @ nu
    mean = mean.at[2].set(wrap_angle(mean[2]))
    M1 = P - K @ PHt.T                                                # (I - K H) P
    MHt = M1[:, :3] @ Hx.T + _slot_cols(M1, j) @ Hl.T                 # M1 H^T
    P = M1 - MHt @ K.T + K @ R @ K.T
    return state._replace(mean=mean, cov=_sym(P))


def initialise(state: SlamState, meas, j, z, R, lm_id) -> SlamState:
    """Put a new landmark from observation ``z`` (2,) into the empty slot ``j``.

    l = g(pose, z) (inverse observation model); P_ll = Gx P_xx Gx^T + Gz R Gz^T;
    P_l,* = Gx P_x,* (cross-covariances with the pose and every landmark).
    """
    pose = state.mean[:3]
    lm = meas.inverse(pose, z)
    Gx, Gz = jax.jacfwd(meas.inverse, argnums=(0, 1))(pose, z)
    P = state.cov
    rows = Gx @ P[:3, :]                                              # (2, D), zero at slot j
    Pll = Gx @ P[:3, :3] @ Gx.T + Gz @ R @ Gz.T
    i0 = (3 + 2 * j).astype(jnp.int32)
    zero = jnp.zeros((), jnp.int32)
    P = lax.dynamic_update_slice(P, rows, (i0, zero))
    P = lax.dynamic_update_slice(P, rows.T, (zero, i0))
    P = lax.dynamic_update_slice(P, _sym(Pll), (i0, i0))
    mean = lax.dynamic_update_slice(state.mean, lm, (i0,))
    return SlamState(mean, P, state.active.at[j].set(True), state.ids.at[j].set(lm_id))
