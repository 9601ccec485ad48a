"""The O(D^2) part of one observation: forward functions and their hand-written VJPs.

``_update_fwd`` is the Joseph update, ``_init_fwd`` the initialisation of a new
landmark (``update`` / ``initialise`` wrap them for a SlamState); the
``*_bwd`` functions are their vector-Jacobian products, written out so that the
backward pass of an update is two (6, D) x (D, D) products and a few O(D) row
updates (autodiff of the same code emits several hundred small XLA operations
per observation, and on a CPU their dispatch, not arithmetic, dominates).
:mod:`dslam.filter.observe` assembles them into the observation step.

Shapes: mean (D,), P (D, D), rows (5, D), nu (2,), S (2, 2), Hx (2, 3),
Hl (2, 2), lm (2,), Gx (2, 3), Gz (2, 2), R (2, 2); j, free int32 slots.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from dslam.filter.ekf import _sym, chol2, inv2, mm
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


def _update_fwd(mean, P, rows, nu, S, Hx, Hl):
    """Joseph-form EKF update given ``rows = update_rows(P, j)`` and innovation ``nu``, S.

    H = [Hx (2,3) at the pose, Hl (2,2) at slot j], S = H P H^T + R, K = P H^T S^-1.
    The Joseph form (I - K H) P (I - K H)^T + K R K^T equals, for any gain K,
    P - K (P H^T)^T - (P H^T) K^T + K S K^T; with S = C C^T and W = K C that is
    P - K G - G^T K^T + W W^T (G = H P), which is evaluated in one O(D^2) pass and
    is exactly symmetric by construction (no explicit symmetrisation needed).
    """
    Gt = mm(Hx, rows[:3]) + mm(Hl, rows[3:])                          # (2, D) = H P
    Kt = mm(inv2(S), Gt)                                              # (2, D) = K^T
    C = chol2(S)
    Wt = mm(C.T, Kt)                                                  # (2, D) = (K C)^T
    new_mean = mean + nu[0] * Kt[0] + nu[1] * Kt[1]
    new_mean = new_mean.at[2].set(wrap_angle(new_mean[2]))
    new_P = P - (_outer2(Kt, Gt) + _outer2(Gt, Kt)) + _outer2(Wt, Wt)
    return new_mean, new_P


def _init_fwd(mean, P, free, lm, Gx, Gz, R):
    """Put landmark ``lm`` = g(pose, z) into the empty slot ``free``, given the Jacobians of g.

    P_ll = Gx P_xx Gx^T + Gz R Gz^T; P_l,* = Gx P_x,* (cross-covariances with the
    pose and every landmark).
    """
    i0 = _index(free)
    zero = jnp.zeros((), jnp.int32)
    Px = P[:3, :]
    new_rows = mm(Gx, Px)                                             # (2, D), zero at the new slot
    Pll = _sym(mm(mm(Gx, Px[:, :3]), Gx.T) + mm(mm(Gz, R), Gz.T))
    P = lax.dynamic_update_slice(P, new_rows, (i0, zero))
    P = lax.dynamic_update_slice(P, new_rows.T, (zero, i0))
    P = lax.dynamic_update_slice(P, Pll, (i0, i0))
    return lax.dynamic_update_slice(mean, lm, (i0,)), P


def update(state: SlamState, j, nu, S, Hx, Hl, R) -> SlamState:
    """Joseph update of slot ``j`` of ``state`` (plain JAX; ``R`` is already in S)."""
    mean, P = _update_fwd(state.mean, state.cov, update_rows(state.cov, j), nu, S, Hx, Hl)
    return state._replace(mean=mean, cov=P)


def initialise(state: SlamState, meas, j, z, R, lm_id) -> SlamState:
    """Put a new landmark from observation ``z`` (2,) into the empty slot ``j`` (plain JAX;
    the inverse model's Jacobians by ``jax.jacfwd``)."""
    pose = state.mean[:3]
    Gx, Gz = jax.jacfwd(meas.inverse, argnums=(0, 1))(pose, z)
    mean, P = _init_fwd(state.mean, state.cov, j, meas.inverse(pose, z), Gx, Gz, R)
    return SlamState(mean, P, state.active.at[j].set(True), state.ids.at[j].set(lm_id))


def _update_bwd(g_mean, g_P, j, nu, S, Hx, Hl, rows):
    """VJP of ``_update_fwd`` from its (5, D) input rows (Gt, Kt, Wt are recomputed, O(D)).

    Returns the cotangents of (mean, P, nu, S, Hx, Hl).
    """
    i0 = _index(j)
    Gt = mm(Hx, rows[:3]) + mm(Hl, rows[3:])
    Si = inv2(S)
    Kt = mm(Si, Gt)
    C = chol2(S)
    Wt = mm(C.T, Kt)
    X = jnp.concatenate([Gt, Kt, Wt])                                 # (6, D)
    Y = X @ g_P + (g_P @ X.T).T                                       # (6, D) = X (gP + gP^T)
    gK = -Y[0:2] + nu[:, None] * g_mean[None, :]                      # d/dKt (P terms, mean)
    gG = -Y[2:4]                                                      # d/dGt from the P terms
    gW = Y[4:6]
    gK = gK + mm(C, gW)                                               # Wt = C^T Kt
    gC = Kt @ gW.T                                                    # (2, 2)
    _, chol_vjp = jax.vjp(chol2, S)
    gS = chol_vjp(gC)[0]
    gG = gG + mm(Si, gK)                                              # Kt = S^-1 Gt
    gS = gS - mm(mm(Si, gK @ Gt.T), Si)
    g_nu = Kt @ g_mean
    g_H = gG @ rows.T                                                 # (2, 5) = [dHx, dHl]
    g_rows = jnp.concatenate([mm(Hx.T, gG), mm(Hl.T, gG)])            # (5, D)
    gP = g_P.at[:3, :].add(g_rows[:3])
    gP = lax.dynamic_update_slice_in_dim(gP, _rows(gP, i0) + g_rows[3:], i0, axis=0)
    return g_mean, gP, g_nu, gS, g_H[:, :3], g_H[:, 3:]


def _init_bwd(g_mean, g_P, free, Gx, Gz, R, Px):
    """VJP of ``_init_fwd`` given the pose rows ``Px = P[:3, :]`` (3, D).

    Returns the cotangents of (mean, P, lm, Gx, Gz, R).
    """
    D = g_P.shape[0]
    i0 = _index(free)
    g_lm = lax.dynamic_slice(g_mean, (i0,), (2,))
    g_mean = lax.dynamic_update_slice(g_mean, jnp.zeros((2,), g_mean.dtype), (i0,))
    g_Pll = lax.dynamic_slice(g_P, (i0, i0), (2, 2))
    g_Pll = 0.5 * (g_Pll + g_Pll.T)
    in_slot = (jnp.arange(D) >= i0) & (jnp.arange(D) < i0 + 2)         # (D,)
    g_rows = _rows(g_P, i0) + lax.dynamic_slice_in_dim(g_P, i0, 2, axis=1).T
    g_rows = jnp.where(in_slot[None, :], 0.0, g_rows)                 # (2, D); the block is Pll's
    gP = jnp.where(in_slot[:, None] | in_slot[None, :], 0.0, g_P)     # overwritten rows/columns
    Pxx = Px[:, :3]
    g_Gx = g_rows @ Px.T + mm(mm(g_Pll, Gx), Pxx + Pxx.T)
    g_Gz = mm(mm(g_Pll, Gz), R + R.T)
    g_R = mm(mm(Gz.T, g_Pll), Gz)
    g_Px = mm(Gx.T, g_rows)                                           # (3, D)
    g_Px = g_Px.at[:, :3].add(mm(mm(Gx.T, g_Pll), Gx))
    gP = gP.at[:3, :].add(g_Px)
    return g_mean, gP, g_lm, g_Gx, g_Gz, g_R
