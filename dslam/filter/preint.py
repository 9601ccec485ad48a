"""Preintegration of the predictions between frames, for all groups at once.

For a motion model that commutes with rigid motions of the plane (``se2_equivariant``:
``step(T x, u, dt) = T step(x, u, dt)``), a prediction is a body-frame increment
``delta = step(0, u, dt)`` composed onto the pose, its Jacobian is
``F = I + J (p' - p) e3^T`` (J the 90 degree rotation, e3 the heading axis: translating
the pose translates the result; turning it turns the result about the new position),
and its control Jacobian is the one at the identity pose, rotated by the heading. So a
group's whole run of predictions is fixed by its controls, up to the pose it starts
from: it is integrated once, from the identity pose, outside the filter's sequential
scan, by a scan over the K sub-steps whose body works on every group at once (one (G,)
array per component: XLA:CPU vectorises those loops, batched 3x3 products it does not).
The filter's scan then applies each group's totals to its actual start pose with one
rotation (:func:`apply`), and the per-step poses and covariances that the filter reports
are rebuilt afterwards from each group's start state, again for all groups at once
(:func:`replay`).

This is the step-by-step recursion of :func:`dslam.filter.ekf.predict_pose` rearranged
(same model, same discretisation), so results agree with it to float64 rounding; tests
compare the two paths. The world-frame additive pose noise ``pose_cov_rate`` is not
rotation invariant (its x and y variances may differ), so a group's totals keep it on
four basis matrices whose coefficients depend on the start heading only.

Shapes: G groups of K sub-steps, U controls; components are (K, G) or (G,) arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from dslam.filter.ekf import _sym, mm
from dslam.models import fastmath
from dslam.models.geometry import wrap_angle


class Preintegrated(NamedTuple):
    """A group's predictions integrated from the identity pose (leading G axis when stacked)."""

    delta: jnp.ndarray  # (3,) the relative pose after the group's valid sub-steps
    phi: jnp.ndarray  # (3, 3) product of the motion Jacobians F_K ... F_1 (local frame)
    sigma_u: jnp.ndarray  # (3, 3) accumulated control noise (local frame)
    basis: jnp.ndarray  # (4, 3, 3) accumulated additive-noise basis (see :func:`apply`)
    any_valid: jnp.ndarray  # () bool: the group has a valid sub-step


def _increments(motion, u, dt, u_cov, valid):
    """Each sub-step at the identity pose, as (K, G) component arrays (groups contiguous).

    Returns (d0, d1, d2) the body-frame increment, the six entries (xx, xy, xt, yy, yt, tt)
    of the control noise G0 Sigma_u G0^T in the body frame, and dt (0 on padding)."""
    e = jnp.zeros(3, dt.dtype)
    T = lambda a: jnp.swapaxes(a, 0, 1)  # noqa: E731  (G, K, ...) -> (K, G, ...): small inputs
    v, dtk, u_cov = T(valid), T(dt), T(u_cov)
    d, _, G0 = jax.vmap(jax.vmap(lambda a, b: motion.step_and_jacobians(e, a, b)))(T(u), dtk)
    U = G0.shape[-1]
    Gc = [[G0[..., a, i] for i in range(U)] for a in range(3)]  # (K, G) each
    Qc = [[u_cov[..., i, j] for j in range(U)] for i in range(U)]
    GQ = [[sum(Gc[a][i] * Qc[i][j] for i in range(U)) for j in range(U)] for a in range(3)]

    def m(a, b):
        return jnp.where(v, sum(GQ[a][j] * Gc[b][j] for j in range(U)), 0.0)

    M = (m(0, 0), m(0, 1), m(0, 2), m(1, 1), m(1, 2), m(2, 2))
    inc = tuple(jnp.where(v, d[..., i], 0.0) for i in range(3))
    return inc, M, jnp.where(v, dtk, 0.0)


def _propagate(P, rx, ry):
    """F P F^T with F = I + (rx, ry, 0) e3^T; P and the result as (xx, xy, xt, yy, yt, tt)."""
    xx, xy, xt, yy, yt, tt = P
    return (
        xx + 2.0 * rx * xt + rx * rx * tt,
        xy + rx * yt + ry * xt + rx * ry * tt,
        xt + rx * tt,
        yy + 2.0 * ry * yt + ry * ry * tt,
        yt + ry * tt,
        tt,
    )


def _rotated(M, c, s):
    """J M J^T with J = diag(R(c, s), 1), in components."""
    mxx, mxy, mxt, myy, myt, mtt = M
    return (
        c * c * mxx - 2.0 * c * s * mxy + s * s * myy,
        c * s * (mxx - myy) + (c * c - s * s) * mxy,
        c * mxt - s * myt,
        s * s * mxx + 2.0 * c * s * mxy + c * c * myy,
        s * mxt + c * myt,
        mtt,
    )


def _add(P, N):
    return tuple(a + b for a, b in zip(P, N))


def _full(P):
    """(..., 3, 3) from the six components."""
    xx, xy, xt, yy, yt, tt = P
    return jnp.stack([jnp.stack([xx, xy, xt], -1), jnp.stack([xy, yy, yt], -1), jnp.stack([xt, yt, tt], -1)], -2)


def _comps(P):
    """The six components of (..., 3, 3) P."""
    return (P[..., 0, 0], P[..., 0, 1], P[..., 0, 2], P[..., 1, 1], P[..., 1, 2], P[..., 2, 2])


def _basis(dtype):
    """(4, 3, 3): diag(1, 1, 0), diag(1, -1, 0), the xy swap, diag(0, 0, 1)."""
    B = jnp.zeros((4, 3, 3), dtype)
    B = B.at[0, 0, 0].set(1.0).at[0, 1, 1].set(1.0)
    B = B.at[1, 0, 0].set(1.0).at[1, 1, 1].set(-1.0)
    B = B.at[2, 0, 1].set(1.0).at[2, 1, 0].set(1.0)
    return B.at[3, 2, 2].set(1.0)


def increments(motion, u, dt, u_cov, valid):
    """The sub-steps at the identity pose, for :func:`preintegrate` and :func:`replay`:
    u (G, K, U) corrected controls, dt (G, K), u_cov (G, K, U, U) their covariances,
    valid (G, K) bool. Returns an opaque tuple of (K, G) component arrays."""
    return _increments(motion, u, dt, u_cov, valid) + (valid.T,)


def preintegrate(incs) -> Preintegrated:
    """Every group's totals from :func:`increments`; a stacked :class:`Preintegrated`.

    A scan over the K sub-steps whose body works on all G groups at once, one (G,) array
    per component (XLA:CPU vectorises those loops; batched 3x3 products it does not)."""
    inc, M, dts, v = incs
    dt = dts.T
    G = dt.shape[0]
    z = jnp.zeros((G,), dt.dtype)

    def step(c, x):
        th, px, py, Su, S4 = c
        (d0, d1, d2), Mk, dk = x
        s, co = fastmath.sincos(th)
        dx, dy = co * d0 - s * d1, s * d0 + co * d1
        Su = _add(_propagate(Su, -dy, dx), _rotated(Mk, co, s))
        S4 = _propagate(S4, -dy, dx)
        S4 = S4[:5] + (S4[5] + dk,)
        return (th + d2, px + dx, py + dy, Su, S4), None

    zeros6 = (z,) * 6
    (th, px, py, Su, S4), _ = lax.scan(step, (z, z, z, zeros6, zeros6), (inc, M, dts))
    T = jnp.sum(dts, axis=0)[:, None, None, None]
    basis = jnp.concatenate([_basis(dt.dtype)[None, :3] * T, _full(S4)[:, None]], axis=1)
    o = jnp.ones_like(z)
    phi = jnp.stack([jnp.stack([o, z, -py], -1), jnp.stack([z, o, px], -1), jnp.stack([z, z, o], -1)], -2)
    return Preintegrated(jnp.stack([px, py, th], -1), phi, _full(Su), basis, jnp.any(v, axis=0))


def apply(pre: Preintegrated, x, Pxx, pose_cov_rate, fej_shift=None):
    """One group's predictions from pose ``x`` (3,) with covariance ``Pxx`` (3, 3).

    ``pre``: one group's :class:`Preintegrated`; ``pose_cov_rate`` (3, 3) diagonal, per
    second, world frame; ``fej_shift`` (2,): the FEJ position shift that the group's first
    valid prediction takes into its heading column (:func:`dslam.filter.ekf.predict_pose`);
    as every later Jacobian leaves that column's effect unchanged, it is added once.
    Returns (x' (3,), Pxx' (3, 3), Phi (3, 3)); the caller moves P_xl by Phi.
    """
    s, c = fastmath.sincos(x[2])
    d = pre.delta
    th = jnp.where(pre.any_valid, wrap_angle(x[2] + d[2]), x[2])  # no prediction: untouched
    new = jnp.stack([x[0] + c * d[0] - s * d[1], x[1] + s * d[0] + c * d[1], th])
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    J = jnp.stack([jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])])
    phi = mm(mm(J, pre.phi), J.T)
    if fej_shift is not None:
        on = jnp.where(pre.any_valid, 1.0, 0.0).astype(x.dtype)
        phi = phi.at[0, 2].add(-on * fej_shift[1]).at[1, 2].add(on * fej_shift[0])
    # R^T diag(a, b) R = m I + h (cos 2t diag(1, -1) - sin 2t swap): the additive noise in the
    # group's frame, on the basis the totals were accumulated on
    a, b, q = pose_cov_rate[0, 0], pose_cov_rate[1, 1], pose_cov_rate[2, 2]
    m, h = 0.5 * (a + b), 0.5 * (a - b)
    coef = jnp.stack([m, h * (c * c - s * s), -h * (2.0 * s * c), q])
    local = pre.sigma_u + jnp.tensordot(coef, pre.basis, axes=1)
    Pxx2 = _sym(mm(mm(phi, Pxx), phi.T) + mm(mm(J, local), J.T))
    return new, Pxx2, phi


def replay(incs, x0, P0, shift, pose_cov_rate):
    """Every sub-step's pose and pose covariance, from each group's start state.

    incs from :func:`increments`; x0 (G, 3), P0 (G, 3, 3): the states the groups start
    from; shift (G, 2) (FEJ) or (G, 0); pose_cov_rate (3, 3).
    Returns (K, G, 12): each sub-step's pose (3,) and row-major pose covariance (9,) (the
    layout the filter gathers its per-step outputs from): the recursion of
    :func:`dslam.filter.ekf.predict_pose`, all groups at once.
    """
    inc, M, dts, v = incs
    fej = shift.shape[-1] == 2
    qa, qb, qt = pose_cov_rate[0, 0], pose_cov_rate[1, 1], pose_cov_rate[2, 2]

    def step(c, x):
        px, py, th, P, on = c
        (d0, d1, d2), Mk, dk, vk = x
        s, co = fastmath.sincos(th)
        dx, dy = co * d0 - s * d1, s * d0 + co * d1
        rx, ry = -dy, dx
        if fej:  # the first valid prediction takes the shift into its heading column
            first = (vk & ~on).astype(dk.dtype)
            rx, ry = rx - first * shift[:, 1], ry + first * shift[:, 0]
        P = _add(_propagate(P, rx, ry), _rotated(Mk, co, s))
        P = (P[0] + qa * dk, P[1], P[2], P[3] + qb * dk, P[4], P[5] + qt * dk)
        th2 = jnp.where(vk, wrap_angle(th + d2), th)
        c2 = (px + dx, py + dy, th2, P, on | vk)
        return c2, (c2[0], c2[1], c2[2]) + P

    c0 = (x0[:, 0], x0[:, 1], x0[:, 2], _comps(P0), jnp.zeros(x0.shape[:1], bool))
    _, ys = lax.scan(step, c0, (inc, M, dts, v))
    x, y, th, xx, xy, xt, yy, yt, tt = ys
    return jnp.stack([x, y, th, xx, xy, xt, xy, yy, yt, xt, yt, tt], -1)
