"""EKF-SLAM building blocks on a fixed-capacity state (pure JAX functions).

All functions exploit the sparsity of the models: prediction touches only the
pose rows/columns (O(D)); an update or an initialisation is one low-rank
correction of P (O(D^2), :mod:`dslam.filter.core`). No (D, D) matrix product is
ever formed.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

from dslam.filter.state import SlamState
from dslam.models.measurement import innovation

BIG = 1e30  # stands for "no landmark" in distance comparisons (finite: no inf * 0 in gradients)


def _sym(a):
    return 0.5 * (a + a.T)


def mm(a, b):
    """Matrix product of small matrices (..., n, k) @ (..., k, m) as a broadcast
    multiply-sum: XLA fuses it into one loop instead of many tiny dot calls."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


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


def predict_pose(x, Pxx, motion, u, dt, control_cov, pose_cov_rate, fej_shift=None):
    """Prediction of the pose block; the landmark blocks are unchanged by it.

    x (3,) pose, Pxx (3, 3) -> (x', F Pxx F^T + G Sigma_u G^T + Q dt, F (3, 3)).
    The pose-landmark cross-covariance becomes F Pxl: the caller multiplies the
    Jacobians of a run of predictions together and applies them to Pxl once.
    ``control_cov`` (U, U); ``pose_cov_rate`` (3, 3) per second.

    ``fej_shift`` (2,): the position correction that the updates since the last
    propagation made (first-estimates Jacobian EKF). Every motion model here moves
    by a body-frame displacement rotated by the heading, so the heading column of F
    is J (x' - x)[:2] with J a 90 deg rotation; FEJ evaluates it at the propagated
    positions instead, J (x' - x_propagated)[:2] = F[:2, 2] + J fej_shift.
    """
    new, F, G = motion.step_and_jacobians(x, u, dt)  # closed form, or jacfwd (AbstractMotionModel)
    if fej_shift is not None:
        F = F.at[:2, 2].add(jnp.stack([-fej_shift[1], fej_shift[0]]))
    Q = mm(mm(G, control_cov), G.T) + pose_cov_rate * dt
    return new, _sym(mm(mm(F, Pxx), F.T) + Q), F


def with_pose_blocks(state: SlamState, x, Pxx, Pxl) -> SlamState:
    """Write pose mean and pose rows/columns back into the joint state (P stays symmetric)."""
    rows = jnp.concatenate([Pxx, Pxl], axis=1)  # (3, D)
    P = state.cov.at[:3, :].set(rows).at[:, :3].set(rows.T)
    return state._replace(mean=state.mean.at[:3].set(x), cov=P)


class AssocStats(NamedTuple):
    """Innovation statistics of one observation against every slot (N leading).

    nu (N, 2), S (N, 2, 2), d (N,) Mahalanobis distance.
    Inactive slots are evaluated at a safe stand-in landmark; mask them with ``active``.
    """

    nu: jnp.ndarray
    S: jnp.ndarray
    d: jnp.ndarray


def innovation_cov(Hx, Hl, Pxx, Pxl, Pll, R):
    """S = H P_sub H^T + R with H = [Hx, Hl] and P_sub = [[Pxx, Pxl], [Pxl^T, Pll]].

    Hx (..., 2, 3), Hl (..., 2, 2), Pxx (3, 3), Pxl (..., 3, 2), Pll (..., 2, 2),
    R (2, 2) -> S (..., 2, 2), exactly symmetric. Written as explicit scalar
    multiply-adds over the leading dimensions (no reductions), so that XLA fuses
    the whole expression into one loop.
    """
    h = [[Hx[..., a, c] for c in range(3)] + [Hl[..., a, e] for e in range(2)] for a in range(2)]

    def q(m, k):  # entry (m, k) of P_sub
        if m < 3 and k < 3:
            return Pxx[m, k]
        if m < 3:
            return Pxl[..., m, k - 3]
        if k < 3:
            return Pxl[..., k, m - 3]
        return Pll[..., m - 3, k - 3]

    u = [[sum(h[a][m] * q(m, k) for m in range(5)) for k in range(5)] for a in range(2)]  # H P_sub
    s00 = sum(u[0][k] * h[0][k] for k in range(5)) + R[0, 0]
    s11 = sum(u[1][k] * h[1][k] for k in range(5)) + R[1, 1]
    s01 = 0.5 * (
        sum(u[0][k] * h[1][k] for k in range(5)) + sum(u[1][k] * h[0][k] for k in range(5)) + R[0, 1] + R[1, 0]
    )
    return jnp.stack([jnp.stack([s00, s01], -1), jnp.stack([s01, s11], -1)], -2)


def mahalanobis2(nu, S):
    """nu^T S^-1 nu for nu (..., 2), S (..., 2, 2) symmetric, in closed form."""
    a, b, d = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
    return (d * nu[..., 0] ** 2 - 2.0 * b * nu[..., 0] * nu[..., 1] + a * nu[..., 1] ** 2) / (a * d - b * b)


def assoc_stats(state: SlamState, meas, z, R) -> AssocStats:
    """Innovation, its covariance and Mahalanobis distance for every slot."""
    N = state.capacity
    pose = state.mean[:3]
    lms = state.mean[3:].reshape(N, 2)
    lms = jnp.where(state.active[:, None], lms, meas.safe_landmark(pose)[None, :])
    nu, Hx, Hl = meas.innovations_and_jacobians(pose, lms, z)
    P = state.cov
    Pxl = P[:3, 3:].reshape(3, N, 2).transpose(1, 0, 2)  # (N, 3, 2)
    dg, off = jnp.diagonal(P)[3:], jnp.diagonal(P, offset=1)[3:]
    a, b, d = dg[0::2], off[0::2], dg[1::2]  # the (2, 2) diagonal blocks
    Pll = jnp.stack([jnp.stack([a, b], -1), jnp.stack([b, d], -1)], -2)  # (N, 2, 2)
    S = innovation_cov(Hx, Hl, P[:3, :3], Pxl, Pll, R)
    return AssocStats(nu, S, mahalanobis2(nu, S))


def slot_stats(state: SlamState, meas, z, R, j, fe=None):
    """``assoc_stats`` of slot ``j`` only: (nu (2,), S (2, 2), d (), Hx (2, 3), Hl (2, 2)).

    Plain matrix products; with :func:`dslam.filter.core.update` and
    :func:`dslam.filter.core.initialise` it is the autodiff reference that the
    custom VJP of :mod:`dslam.filter.observe` is tested against. ``fe`` (D,): FEJ,
    the Jacobians (and so S) at the first estimates, the innovation at the mean.
    """
    pose = state.mean[:3]
    i0 = (3 + 2 * j).astype(jnp.int32)
    lm = jnp.where(state.active[j], lax.dynamic_slice(state.mean, (i0,), (2,)), meas.safe_landmark(pose))
    zhat, Hx, Hl = meas.predict_and_jacobians(pose, lm)
    if fe is not None:
        lm_fe = jnp.where(state.active[j], lax.dynamic_slice(fe, (i0,), (2,)), meas.safe_landmark(fe[:3]))
        _, Hx, Hl = meas.predict_and_jacobians(fe[:3], lm_fe)
    P = state.cov
    Pxl = lax.dynamic_slice(P, (jnp.zeros((), jnp.int32), i0), (3, 2))
    Pll = lax.dynamic_slice(P, (i0, i0), (2, 2))
    HxPxl = mm(mm(Hx, Pxl), Hl.T)
    S = mm(mm(Hx, P[:3, :3]), Hx.T) + HxPxl + HxPxl.T + mm(mm(Hl, Pll), Hl.T) + R
    S = 0.5 * (S + S.T)
    nu = innovation(z, zhat)
    d = nu @ (inv2(S) @ nu)
    return nu, S, d, Hx, Hl
