"""The O(D^2) part of one observation, as one low-rank step, and its VJP.

An update and an initialisation are both ``mean' = mean + W^T a`` and
``P' = P + W^T Q + Q^T W`` with (2, D) factors W, Q and a (2,):

* update: W = K^T, Q = S K^T / 2 - H P, a = nu. This is the Joseph form
  (I - K H) P (I - K H)^T + K R K^T, expanded (for any gain K it equals
  P - K (H P) - (H P)^T K^T + K S K^T);
* initialisation: W = E (the one-hot rows of the free slot), Q = P_ll E / 2 +
  Gx P_x,*, a = lm. It writes the landmark's covariance block P_ll = Gx P_xx Gx^T +
  Gz R Gz^T and its cross-covariances Gx P_x,* into the slot's rows and columns,
  which are zero while the slot is inactive (as is its mean);
* neither: W = Q = 0, a = 0.

The result is exactly symmetric by construction. Choosing O(D) factors instead of
branching on the O(D^2) result means that under ``vmap`` (a sweep, where the
decision differs across the batch) one O(D^2) pass runs instead of two branches
and a select over P; its VJP (``lowrank_bwd``) is one (4, D) x (D, D) product.
:mod:`dslam.filter.observe` assembles the observation step from these pieces.

``update`` and ``initialise`` at the end are the textbook dense formulas (O(D^3),
explicit H, (I - K H)), kept as the independent reference that tests compare
the observation step and its custom VJP with.

Shapes: mean (D,), P (D, D), rows (5, D) (the pose rows and slot j's rows of P),
nu (2,), S (2, 2), Hx (2, 3), Hl (2, 2), lm (2,), Gx (2, 3), Gz (2, 2), R (2, 2).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from dslam.filter.ekf import _sym, inv2, mm
from dslam.filter.state import SlamState
from dslam.models.geometry import wrap_angle


def _rows(M, i0, n=2):
    return lax.dynamic_slice_in_dim(M, i0, n, axis=0)


def _outer2(a, b):
    """a^T b for (2, D) factors, as two fused rank-1 terms (D, D)."""
    return a[0][:, None] * b[0][None, :] + a[1][:, None] * b[1][None, :]


def _index(slot):
    return (3 + 2 * slot).astype(jnp.int32)


def update_rows(P, j):
    """(5, D): the pose rows and slot ``j``'s rows of P, all that an update reads."""
    return jnp.concatenate([P[:3, :], _rows(P, _index(j))])


def one_hot_rows(i0, D, dtype):
    """(2, D) rows of the identity at indices i0, i0 + 1."""
    r = jnp.arange(D)
    return jnp.stack([r == i0, r == i0 + 1]).astype(dtype)


def update_factors(rows, nu, S, Hx, Hl):
    """(W, Q, a) of the Joseph update of the slot whose rows are ``rows[3:]``."""
    Gt = mm(Hx, rows[:3]) + mm(Hl, rows[3:])  # (2, D) = H P
    Kt = mm(inv2(S), Gt)  # (2, D) = K^T
    return Kt, 0.5 * mm(S, Kt) - Gt, nu


def init_factors(rows, i0, lm, Gx, Gz, R):
    """(W, Q, a) of putting ``lm`` (covariance from Gx, Gz, R) into the empty slot at ``i0``.

    The slot's own (zero) columns of the pose rows are masked, so that the
    derivative is that of writing the block (nothing flows to the old zeros).
    """
    E = one_hot_rows(i0, rows.shape[1], rows.dtype)
    Px = jnp.where(E[0] + E[1] > 0, 0.0, rows[:3])  # (3, D)
    Pll = _sym(mm(mm(Gx, Px[:, :3]), Gx.T) + mm(mm(Gz, R), Gz.T))
    return E, 0.5 * mm(Pll, E) + mm(Gx, Px), lm


def lowrank_apply(mean, P, W, Q, a, wrap):
    """mean + W^T a (heading wrapped where ``wrap``), P + W^T Q + Q^T W (exactly symmetric)."""
    new_mean = mean + a[0] * W[0] + a[1] * W[1]
    new_mean = new_mean.at[2].set(jnp.where(wrap, wrap_angle(new_mean[2]), new_mean[2]))
    return new_mean, P + (_outer2(W, Q) + _outer2(Q, W))


def lowrank_bwd(g_mean, g_P, W, Q, a):
    """Cotangents (W, Q, a) of ``lowrank_apply``; those of mean and P are g_mean, g_P."""
    X = jnp.concatenate([W, Q])  # (4, D)
    Y = X @ g_P + (g_P @ X.T).T  # (4, D) = X (gP + gP^T)
    return Y[2:] + a[:, None] * g_mean[None, :], Y[:2], W @ g_mean


# --- Dense textbook reference (tests only) -------------------------------------------


def _dense_H(D, j, Hx, Hl, dtype):
    H = jnp.zeros((2, D), dtype).at[:, :3].set(Hx)
    return lax.dynamic_update_slice(H, Hl.astype(dtype), (jnp.zeros((), jnp.int32), _index(j)))


def update(state: SlamState, j, nu, S, Hx, Hl, R) -> SlamState:
    """Joseph update of slot ``j``: K = P H^T S^-1, (I - K H) P (I - K H)^T + K R K^T."""
    P = state.cov
    D = P.shape[0]
    H = _dense_H(D, j, Hx, Hl, P.dtype)
    K = P @ H.T @ jnp.linalg.inv(S)
    A = jnp.eye(D, dtype=P.dtype) - K @ H
    mean = state.mean + K @ nu
    mean = mean.at[2].set(wrap_angle(mean[2]))
    return state._replace(mean=mean, cov=_sym(A @ P @ A.T + K @ R @ K.T))


def initialise(state: SlamState, meas, j, z, R, lm_id) -> SlamState:
    """Put a new landmark g(pose, z) into the empty slot ``j``: its block Gx P_xx Gx^T +
    Gz R Gz^T and cross-covariances Gx P_x,* written into P (Jacobians by ``jax.jacfwd``)."""
    pose, P = state.mean[:3], state.cov
    Gx, Gz = jax.jacfwd(meas.inverse, argnums=(0, 1))(pose, z)
    i0, zero = _index(j), jnp.zeros((), jnp.int32)
    cross = Gx @ P[:3, :]  # (2, D)
    Pll = _sym(Gx @ P[:3, :3] @ Gx.T + Gz @ R @ Gz.T)
    P = lax.dynamic_update_slice(P, cross, (i0, zero))
    P = lax.dynamic_update_slice(P, cross.T, (zero, i0))
    P = lax.dynamic_update_slice(P, Pll, (i0, i0))
    mean = lax.dynamic_update_slice(state.mean, meas.inverse(pose, z), (i0,))
    return SlamState(mean, P, state.active.at[j].set(True), state.ids.at[j].set(lm_id))
