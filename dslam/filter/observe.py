"""One observation of a frame: associate, then update / initialise / skip.

``make_observe(meas, mode)`` returns the observation step as a function with a
custom VJP. Forward it is the textbook sequence (statistics against every slot,
the association decision, then the Joseph update or the initialisation). Its
backward pass keeps three residual arrays per observation (ints, 11 floats and
the five covariance rows the update reads) instead of the ~60 that autodiff
stacks through the scans, recomputes the O(1) measurement algebra with
``jax.vjp`` (so model-specific second derivatives stay automatic) and applies
the hand-written O(D^2) VJPs of :mod:`dslam.filter.core`. Tests compare it with
autodiff of the plain ``core.update`` / ``core.initialise`` / ``ekf.slot_stats``.

The association decision carries no gradient; the update it selects does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from dslam.filter import core, ekf
from dslam.filter.state import (
    AMBIGUOUS,
    DROPPED,
    NEW,
    NONE,
    REJECTED,
    UPDATE,
    SlamState,
)
from dslam.models.measurement import innovation

LOG_2PI = 1.8378770664093453


def decide(state: SlamState, stats: ekf.AssocStats, mode: str, gates, mask, zid):
    """Association decision and slot for one observation.

    Returns (decision int32, slot int32 of the matched/nearest landmark, slot
    int32 of the first free slot). Inputs are treated as constants (no gradient).
    """
    d = lax.stop_gradient(stats.d)
    gate, new_gate, outlier_gate = lax.stop_gradient(gates)
    active = state.active
    n_active = jnp.sum(active)
    dm = jnp.where(active, d, ekf.BIG)
    nearest = jnp.argmin(dm).astype(jnp.int32)
    dmin = dm[nearest]
    free = jnp.argmin(active).astype(jnp.int32)           # first inactive slot
    full = n_active >= active.shape[0]
    new_or_drop = jnp.where(full, DROPPED, NEW)
    nn = jnp.where((n_active > 0) & (dmin < gate), UPDATE,
                   jnp.where((n_active == 0) | (dmin > new_gate), new_or_drop, AMBIGUOUS))
    if mode == "known":
        match = active & (state.ids == zid)
        found = jnp.any(match)
        j = jnp.argmax(match).astype(jnp.int32)
        upd = jnp.where(d[j] > outlier_gate, REJECTED, UPDATE)
        known = jnp.where(found, upd, new_or_drop)
        decision = jnp.where(zid >= 0, known, nn)
        slot = jnp.where((zid >= 0) & found, j, nearest)
    else:
        decision = nn
        slot = nearest
    decision = jnp.where(mask, decision, NONE).astype(jnp.int32)
    return decision, slot, free


def _small(meas, flags, pose, lm_j, Pxx, Pxl, Pll, z, R):
    """The O(1) algebra of an observation against slot j (differentiable).

    flags = (active_j, seen, is_update) booleans. Returns the core's inputs
    (nu, S, Hx, Hl, lm_new, Gx, Gz) and the outputs (innov (2,), nis, nll).
    """
    active_j, seen, is_upd = flags
    lm_j = jnp.where(active_j, lm_j, meas.safe_landmark(pose))
    zhat, Hx, Hl = meas.predict_and_jacobians(pose, lm_j)
    S = ekf.innovation_cov(Hx, Hl, Pxx, Pxl, Pll, R)
    nu = innovation(z, zhat)
    d = ekf.mahalanobis2(nu, S)
    lm_new, Gx, Gz = meas.inverse_and_jacobians(pose, z)
    nis = jnp.where(seen, d, 0.0)
    nll = jnp.where(is_upd, 0.5 * (nis + ekf.logdet2(S)) + LOG_2PI, 0.0)
    return (nu, S, Hx, Hl, lm_new, Gx, Gz), (jnp.where(seen, nu, 0.0), nis, nll)


def _small_zeros(dtype):
    """Zeros shaped like ``_small``'s outputs (padded observations)."""
    z = lambda *shape: jnp.zeros(shape, dtype)  # noqa: E731
    return (z(2), z(2, 2), z(2, 3), z(2, 2), z(2), z(2, 3), z(2, 2)), (z(2), z(), z())


def _blocks(rows, i0):
    """(Pxx, Pxl, Pll) of slot j from its update rows (5, D)."""
    return rows[:3, :3], lax.dynamic_slice_in_dim(rows[:3], i0, 2, axis=1), \
        lax.dynamic_slice_in_dim(rows[3:], i0, 2, axis=1)


def make_observe(meas, mode: str):
    """The observation step for measurement model ``meas`` and association ``mode``.

    observe(mean (D,), cov (D, D), z (2,), R (2, 2), active (N,), ids (N,),
    mask (), zid (), gates (3,)) -> ((mean, cov, active, ids),
    (innov (2,), nis, innov_nll, decision, slot)); differentiable in mean,
    cov, z and R.
    """

    def forward(mean, P, z, R, active, ids, mask, zid, gates, skip_padding):
        def associate():
            state = SlamState(mean, P, active, ids)
            stats = ekf.assoc_stats(state, meas, z, R)
            decision, j, free = decide(state, stats, mode, gates, mask, zid)
            seen = (decision != NONE) & jnp.any(active)
            i0 = core._index(j)
            flags = (active[j], seen, decision == UPDATE)
            small = _small(meas, flags, mean[:3], lax.dynamic_slice(mean, (i0,), (2,)),
                           *_blocks(core.update_rows(P, j), i0), z, R)
            return (decision, j, free, seen), small

        def padding():                             # a padded observation: nothing to compute
            zero = jnp.zeros((), jnp.int32)
            return (jnp.int32(NONE), zero, zero, jnp.zeros((), bool)), _small_zeros(P.dtype)

        (decision, j, free, seen), ((nu, S, Hx, Hl, lm_new, Gx, Gz), (innov, nis, nll)) = \
            (lax.cond(mask, associate, padding) if skip_padding else associate())
        is_upd, is_new = decision == UPDATE, decision == NEW
        i0 = core._index(j)
        rows = core.update_rows(P, j)
        pose, lm_j = mean[:3], lax.dynamic_slice(mean, (i0,), (2,))
        flags = (active[j], seen, is_upd)
        branch = jnp.where(is_upd, 1, jnp.where(is_new, 2, 0)).astype(jnp.int32)
        mean2, P2 = lax.switch(branch, [
            lambda: (mean, P),
            lambda: core._update_fwd(mean, P, rows, nu, S, Hx, Hl),
            lambda: core._init_fwd(mean, P, free, lm_new, Gx, Gz, R),
        ])
        new_id = (jnp.where(zid >= 0, zid, free) if mode == "known" else free).astype(ids.dtype)
        active2 = active.at[free].set(active[free] | is_new)
        ids2 = ids.at[free].set(jnp.where(is_new, new_id, ids[free]))
        slot = jnp.where(is_upd, j, jnp.where(is_new, free, -1)).astype(jnp.int32)
        outs = ((mean2, P2, active2, ids2), (innov, nis, nll, decision, slot))
        ints = jnp.stack([branch, j, free, flags[0].astype(jnp.int32), seen.astype(jnp.int32),
                          is_upd.astype(jnp.int32)])
        floats = jnp.concatenate([pose, lm_j, z, R.reshape(4)])
        return outs, (ints, floats, rows)

    @jax.custom_vjp
    def observe(mean, P, z, R, active, ids, mask, zid, gates):
        # Not differentiated: padded observations skip the association (a cond).
        return forward(mean, P, z, R, active, ids, mask, zid, gates, True)[0]

    def fwd(mean, P, z, R, active, ids, mask, zid, gates):
        # Differentiated: no cond (with it XLA's gradient program is ~1.6x slower on CPU).
        return forward(mean, P, z, R, active, ids, mask, zid, gates, False)

    def bwd(res, g):
        ints, floats, rows = res
        (g_mean, g_P, _, _), (g_innov, g_nis, g_nll, _, _) = g
        branch, j, free = ints[0], ints[1], ints[2]
        flags = (ints[3] > 0, ints[4] > 0, ints[5] > 0)
        pose, lm_j, z, R = floats[:3], floats[3:5], floats[5:7], floats[7:11].reshape(2, 2)
        i0 = core._index(j)
        small_in = (pose, lm_j) + _blocks(rows, i0) + (z, R)
        ((nu, S, Hx, Hl, lm_new, Gx, Gz), _), small_vjp = jax.vjp(lambda *a: _small(meas, flags, *a), *small_in)

        def zeros_like_all():
            return tuple(jnp.zeros_like(a) for a in (nu, S, Hx, Hl, lm_new, Gx, Gz, R))

        def none():
            return (g_mean, g_P) + zeros_like_all()

        def upd():
            gm, gP, gnu, gS, gHx, gHl = core._update_bwd(g_mean, g_P, j, nu, S, Hx, Hl, rows)
            zr = zeros_like_all()
            return (gm, gP, gnu, gS, gHx, gHl) + zr[4:]

        def init():
            gm, gP, glm, gGx, gGz, gR = core._init_bwd(g_mean, g_P, free, Gx, Gz, R, rows[:3])
            return (gm, gP) + zeros_like_all()[:4] + (glm, gGx, gGz, gR)

        gm, gP, gnu, gS, gHx, gHl, glm, gGx, gGz, gR = lax.switch(branch, [none, upd, init])
        g_pose, g_lm, g_Pxx, g_Pxl, g_Pll, g_z, g_R = small_vjp(((gnu, gS, gHx, gHl, glm, gGx, gGz),
                                                                 (g_innov, g_nis, g_nll)))
        gm = gm.at[:3].add(g_pose)
        gm = lax.dynamic_update_slice(gm, lax.dynamic_slice(gm, (i0,), (2,)) + g_lm, (i0,))
        gP = gP.at[:3, :3].add(g_Pxx)
        zero = jnp.zeros((), jnp.int32)
        gP = lax.dynamic_update_slice(gP, lax.dynamic_slice(gP, (zero, i0), (3, 2)) + g_Pxl, (zero, i0))
        gP = lax.dynamic_update_slice(gP, lax.dynamic_slice(gP, (i0, i0), (2, 2)) + g_Pll, (i0, i0))
        return (gm, gP, g_z, gR + g_R, None, None, None, None, None)

    observe.defvjp(fwd, bwd)
    return observe
