"""One observation of a frame: associate, then update / initialise / skip.

``make_observe(meas, mode)`` returns the observation step as a function with a
custom VJP. Forward it is the textbook sequence: statistics against every slot,
the association decision, then the Joseph update or the initialisation, both as
the one low-rank step of :mod:`dslam.filter.core`. A padded observation computes
nothing (a cond) and a discarded one skips the O(D^2) pass. The backward pass
keeps three residual arrays per observation (10 ints, 11 floats and the five
covariance rows the update reads) instead of the ~60 that autodiff stacks
through the scans, recomputes the O(1) and O(D) algebra with ``jax.vjp`` (so
model-specific second derivatives stay automatic) and applies the hand-written
VJP of the O(D^2) step. Tests compare it with autodiff of the dense textbook
``core.update`` / ``core.initialise`` and ``ekf.slot_stats``.

The association decision carries no gradient; the update it selects does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from dslam.filter import core, ekf
from dslam.filter.state import (
    AMBIGUOUS,
    DEFERRED,
    DROPPED,
    NEW,
    NONE,
    REJECTED,
    UPDATE,
    ObsOutputs,
    SlamState,
)
from dslam.models.geometry import wrap_angle
from dslam.models.measurement import innovation

LOG_2PI = 1.8378770664093453


def relative_heading_var(P, active):
    """Variance of the heading given the mapped landmarks (the active slots), ().

    ``P``: (D, D) joint covariance, ``active``: (N,). The Schur complement
    ``P_hh - P_hL P_LL^-1 P_Lh``, taken as the square of the last pivot of a Cholesky
    factorisation of the [landmarks, heading] block (inactive slots stand in as unit
    variances; they are exact zeros otherwise). The heading's own variance also holds
    the uncertainty of the map's frame, which a new landmark shares; what a blind stretch
    adds, and what misplaces a new landmark in the map, is this relative part.
    """
    act2 = jnp.repeat(active, 2)
    PLL = P[3:, 3:] + jnp.diag(jnp.where(act2, 0.0, 1.0).astype(P.dtype))
    b = P[3:, 2]
    A = jnp.block([[PLL, b[:, None]], [b[None, :], P[2:3, 2:3]]])
    scale = jnp.maximum(jnp.max(jnp.diag(A)), jnp.finfo(P.dtype).tiny)
    jitter = 10.0 * jnp.finfo(P.dtype).eps * scale
    L = jnp.linalg.cholesky(A + jitter * jnp.eye(A.shape[0], dtype=P.dtype))
    v = L[-1, -1] ** 2
    return jnp.where(jnp.isfinite(v), v, 0.0)  # a failed factorisation never defers


def poorly_linearised(P, active, z, R, factor):
    """True if the heading is too poorly known against the map to linearise ``z`` (2,) (bool ()).

    Initialisation and update are linear in the heading; at a heading error ``d`` relative
    to the map their second-order error is ``r d^2 / 2``. True while that error at ``d`` = 2
    sigma, ``2 r sigma^2`` (sigma^2: :func:`relative_heading_var`), exceeds ``factor``
    range standard deviations ``sqrt(R[0, 0])``. Only with two or more mapped landmarks:
    one point fixes no orientation, so against a map of one the heading never becomes
    known and waiting would map nothing more. ``R``: (2, 2). Used to defer a new landmark
    (``assoc.defer_new``) and to iterate an update (``filter.iterate_when``).
    """
    # a yes/no decision: no gradient, and so no LAPACK solves of the Cholesky's VJP in the backward pass
    var = relative_heading_var(lax.stop_gradient(P), active)
    return (jnp.sum(active) >= 2) & (2.0 * z[0] * var > factor * jnp.sqrt(R[0, 0]))


def decide(state: SlamState, stats: ekf.AssocStats, mode: str, gates, mask, zid, z=None, R=None, defer_new=None):
    """Association decision and slot for one observation.

    Returns (decision int32, slot int32 of the matched/nearest landmark, slot
    int32 of the first free slot). Inputs are treated as constants (no gradient).
    ``defer_new`` (a float, with ``z`` (2,) and ``R`` (2, 2)): a NEW decision becomes
    DEFERRED (the observation is discarded) where :func:`poorly_linearised` says so.
    """
    d = lax.stop_gradient(stats.d)
    gate, new_gate, outlier_gate = lax.stop_gradient(gates)
    active = state.active
    n_active = jnp.sum(active)
    dm = jnp.where(active, d, ekf.BIG)
    nearest = jnp.argmin(dm).astype(jnp.int32)
    dmin = dm[nearest]
    free = jnp.argmin(active).astype(jnp.int32)  # first inactive slot
    full = n_active >= active.shape[0]
    new_or_drop = jnp.where(full, DROPPED, NEW)
    nn = jnp.where(
        (n_active > 0) & (dmin < gate), UPDATE, jnp.where((n_active == 0) | (dmin > new_gate), new_or_drop, AMBIGUOUS)
    )
    if mode == "known":
        match = active & (state.ids == zid)
        found = jnp.any(match)
        j = jnp.argmax(match).astype(jnp.int32)
        upd = jnp.where(d[j] > outlier_gate, REJECTED, UPDATE)
        known = jnp.where(found, upd, new_or_drop)
        decision = jnp.where(zid >= 0, known, nn)
        slot = jnp.where((zid >= 0) & found, j, nearest)
    elif mode == "jcbb":
        # ``zid`` is the slot the frame's JCBB search paired this observation with (-1: unpaired,
        # see dslam.filter.jcbb); an unpaired one is new outside the new-landmark gate of every
        # landmark, else discarded (it may sit inside the gate of one JCBB rejected)
        unpaired = jnp.where((n_active == 0) | (dmin > new_gate), new_or_drop, AMBIGUOUS)
        decision = jnp.where(zid >= 0, UPDATE, unpaired)
        slot = jnp.where(zid >= 0, zid, nearest).astype(jnp.int32)
    else:
        decision = nn
        slot = nearest
    if defer_new is not None:
        P, zz, RR = lax.stop_gradient((state.cov, z, R))
        defer = lax.cond(
            decision == NEW, lambda: poorly_linearised(P, active, zz, RR, defer_new), lambda: jnp.asarray(False)
        )
        decision = jnp.where(defer, DEFERRED, decision)
    decision = jnp.where(mask, decision, NONE).astype(jnp.int32)
    return decision, slot, free


def _iterate(meas, pose, lm_j, Pxx, Pxl, Pll, z, R, nu, S, Hx, Hl, iterations: int, on):
    """Iterated EKF: relinearise ``iterations - 1`` times (Gauss-Newton on the update's MAP).

    With x0 = (pose, lm_j) and P_sub their (5, 5) block: x_{i+1} = x0 + K_i a_i,
    K_i = P_sub H_i^T S_i^-1, a_i = z - h(x_i) - H_i (x0 - x_i) (bearing wrapped),
    H_i, S_i at x_i; a_0 = nu. Only these five entries enter h and H, so the loop
    is O(1); the update then applies the last (a, S, H) to the whole state (mean +
    K a is x_n there, and the other entries move with it through P). ``on`` false
    (not an update) keeps the first linearisation (K masked to zero, no NaN risk).
    """
    Psub = jnp.concatenate([jnp.concatenate([Pxx, Pxl], 1), jnp.concatenate([Pxl.T, Pll], 1)], 0)
    x0 = jnp.concatenate([pose, lm_j])
    H = jnp.concatenate([Hx, Hl], 1)  # (2, 5)
    for _ in range(iterations - 1):
        K = jnp.where(on, Psub @ H.T @ ekf.inv2(S), 0.0)  # (5, 2)
        xi = x0 + K @ nu
        zhat, Hx, Hl = meas.predict_and_jacobians(xi[:3], xi[3:])
        H = jnp.concatenate([Hx, Hl], 1)
        S = ekf.innovation_cov(Hx, Hl, Pxx, Pxl, Pll, R)
        dx = (x0 - xi).at[2].set(wrap_angle(x0[2] - xi[2]))
        nu = innovation(z, zhat) - H @ dx
    return nu, S, Hx, Hl


def _small(meas, flags, pose, lm_j, Pxx, Pxl, Pll, z, R, pose_fe=None, lm_fe=None, iterations: int = 1, iterate=None):
    """The O(1) algebra of an observation against slot j (differentiable).

    flags = (active_j, seen, is_update) booleans. Returns the core's inputs
    (nu, S, Hx, Hl, lm_new, Gx, Gz) and the outputs (innov (2,), nis, nll).
    FEJ (``pose_fe`` (3,), ``lm_fe`` (2,) given): the innovation is still taken at
    the current estimate, the Jacobians Hx, Hl (hence S and the gain) at the first
    estimates. ``iterations`` > 1: the iterated EKF (:func:`_iterate`) for the
    update's (nu, S, Hx, Hl); the outputs (innovation, NIS, NLL) stay those of the
    first linearisation (the prediction error at the prior mean). ``iterate`` (bool (),
    with ``iterations`` > 1): iterate only if true, else the one (FEJ or standard)
    linearisation; the iterated update starts from the current estimate's Jacobians
    in both filters.
    """
    active_j, seen, is_upd = flags
    lm_j = jnp.where(active_j, lm_j, meas.safe_landmark(pose))
    zhat, Hx, Hl = meas.predict_and_jacobians(pose, lm_j)
    Hx_cur, Hl_cur = Hx, Hl
    if pose_fe is not None:
        lm_fe = jnp.where(active_j, lm_fe, meas.safe_landmark(pose_fe))
        _, Hx, Hl = meas.predict_and_jacobians(pose_fe, lm_fe)
    S = ekf.innovation_cov(Hx, Hl, Pxx, Pxl, Pll, R)
    nu = innovation(z, zhat)
    d = ekf.mahalanobis2(nu, S)
    lm_new, Gx, Gz = meas.inverse_and_jacobians(pose, z)
    nis = jnp.where(seen, d, 0.0)
    nll = jnp.where(is_upd, 0.5 * (nis + ekf.logdet2(S)) + LOG_2PI, 0.0)
    innov = jnp.where(seen, nu, 0.0)
    if iterations > 1 and iterate is None:
        nu, S, Hx, Hl = _iterate(meas, pose, lm_j, Pxx, Pxl, Pll, z, R, nu, S, Hx, Hl, iterations, is_upd)
    elif iterations > 1:
        S_cur = S if pose_fe is None else ekf.innovation_cov(Hx_cur, Hl_cur, Pxx, Pxl, Pll, R)
        it = _iterate(meas, pose, lm_j, Pxx, Pxl, Pll, z, R, nu, S_cur, Hx_cur, Hl_cur, iterations, is_upd & iterate)
        nu, S, Hx, Hl = (jnp.where(iterate, a, b) for a, b in zip(it, (nu, S, Hx, Hl)))
    return (nu, S, Hx, Hl, lm_new, Gx, Gz), (innov, nis, nll)


def _factors(is_upd, is_new, rows, i0_free, nu, S, Hx, Hl, lm_new, Gx, Gz, R):
    """(W, Q, a) of :func:`dslam.filter.core.lowrank_apply` for the decision (zeros: no change).

    A switch over O(D) factors: unbatched only the taken branch runs; under ``vmap``
    (decisions differ across a sweep) all three run and the (2, D) results are
    selected, never a (D, D) covariance.
    """
    D = rows.shape[1]
    z2 = jnp.zeros((2, D), rows.dtype)
    branch = jnp.where(is_upd, 1, jnp.where(is_new, 2, 0))
    return lax.switch(
        branch,
        [
            lambda: (z2, z2, jnp.zeros(2, rows.dtype)),
            lambda: core.update_factors(rows, nu, S, Hx, Hl),
            lambda: core.init_factors(rows, i0_free, lm_new, Gx, Gz, R),
        ],
    )


# Layout of the int residuals of one observation (``ints`` (10,)).
CHANGED, J, FREE, ACTIVE_J, SEEN, IS_UPD, IS_NEW, DECISION, MASK, ITERATE = range(10)
N_INTS = 10


def _blocks(rows, i0):
    """(Pxx, Pxl, Pll) of slot j from its update rows (5, D)."""
    return (
        rows[:3, :3],
        lax.dynamic_slice_in_dim(rows[:3], i0, 2, axis=1),
        lax.dynamic_slice_in_dim(rows[3:], i0, 2, axis=1),
    )


def inflate(R, gate_inflation):
    """``R`` (..., 2, 2) plus ``diag(gate_inflation)`` (the association tests' covariance), or ``R``."""
    if gate_inflation is None:
        return R
    return R + jnp.diag(jnp.asarray(gate_inflation, R.dtype))


def make_observe(
    meas, mode: str, fej: bool = False, iterations: int = 1, defer_new=None, iterate_when=None, gate_inflation=None
):
    """The observation step for measurement model ``meas`` and association ``mode``.

    observe(mean (D,), cov (D, D), fe, z (2,), R (2, 2), active (N,), ids (N,),
    mask (), zid (), gates (3,)) -> ((mean, cov, fe, active, ids),
    ObsOutputs(innov (2,), nis, innov_nll, decision, slot, iterated)); differentiable in mean,
    cov, fe, z and R. ``fe``: the first estimates (D,) of the FEJ filter (``fej``;
    a new landmark's is written into its slot), else a (0,) placeholder passed
    through. The association decision uses the Jacobians at the current estimate
    in both cases (it carries no gradient); FEJ changes the update and its NIS.
    ``iterations`` > 1: the iterated EKF update (see :func:`_small`; with FEJ only
    together with ``iterate_when``). ``iterate_when`` (a float, with ``iterations`` > 1):
    iterate only the updates for which :func:`poorly_linearised` holds with that factor
    (a decision: no gradient), the others keep one (FEJ or standard) linearisation.
    ``defer_new``: deferred landmark initialisation (see :func:`decide`), None = off.
    ``gate_inflation`` (range variance, bearing variance) or None: the association decision's
    Mahalanobis distances are taken with R + diag(gate_inflation) (:func:`inflate`); the update,
    its NIS and NLL with R.
    """
    if fej and iterations > 1 and iterate_when is None:
        raise ValueError("make_observe: FEJ and the iterated EKF on every update exclude each other")
    if iterate_when is not None and iterations < 2:
        raise ValueError("make_observe: iterate_when needs iterations > 1")
    adaptive = iterate_when is not None

    # Residuals of one observation: ints (10,) (layout: CHANGED ... ITERATE above),
    # floats (11,) = [pose, lm_j, z, R] (FEJ: (16,), + [pose_fe, lm_fe_j]), and the
    # five rows of P the update reads (5, D).
    n_floats = 16 if fej else 11

    def fe_points(fe, i0):
        return (fe[:3], lax.dynamic_slice(fe, (i0,), (2,))) if fej else ()

    def associate(mean, P, fe, z, R, active, ids, mask, zid, gates):
        state = SlamState(mean, P, active, ids)
        stats = ekf.assoc_stats(state, meas, z, inflate(R, gate_inflation))
        decision, j, free = decide(state, stats, mode, gates, mask, zid, z, R, defer_new)
        seen = (decision != NONE) & jnp.any(active)
        is_upd, is_new = decision == UPDATE, decision == NEW
        i0 = core._index(j)
        rows = core.update_rows(P, j)
        pose, lm_j = mean[:3], lax.dynamic_slice(mean, (i0,), (2,))
        flags = (active[j], seen, is_upd)
        fe_pts = fe_points(fe, i0)
        if adaptive:
            Pc, zc, Rc = lax.stop_gradient((P, z, R))
            iterate = lax.cond(
                is_upd, lambda: poorly_linearised(Pc, active, zc, Rc, iterate_when), lambda: jnp.asarray(False)
            )
        else:  # every update, or none
            iterate = is_upd & (iterations > 1)
        (nu, S, Hx, Hl, lm_new, Gx, Gz), (innov, nis, nll) = _small(
            meas,
            flags,
            pose,
            lm_j,
            *_blocks(rows, i0),
            z,
            R,
            *fe_pts,
            iterations=iterations,
            iterate=iterate if adaptive else None,
        )
        W, Q, a = _factors(is_upd, is_new, rows, core._index(free), nu, S, Hx, Hl, lm_new, Gx, Gz, R)
        ints = jnp.stack(
            [
                (is_upd | is_new).astype(jnp.int32),
                j,
                free,
                flags[0].astype(jnp.int32),
                seen.astype(jnp.int32),
                is_upd.astype(jnp.int32),
                is_new.astype(jnp.int32),
                decision,
                mask.astype(jnp.int32),
                iterate.astype(jnp.int32),
            ]
        )
        floats = jnp.concatenate([pose, lm_j, z, R.reshape(4), *fe_pts])
        return (W, Q, a), (innov, nis, nll), (ints, floats, rows)

    def no_association(mean, P, fe, z, R, active, ids, mask, zid, gates):
        D = P.shape[0]
        z2, zero = jnp.zeros((2, D), P.dtype), jnp.zeros((), P.dtype)
        ints = jnp.zeros(N_INTS, jnp.int32)
        return (
            (z2, z2, jnp.zeros(2, P.dtype)),
            (jnp.zeros(2, P.dtype), zero, zero),
            (ints, jnp.zeros(n_floats, P.dtype), jnp.zeros((5, D), P.dtype)),
        )

    def new_fe(fe, is_new, i0f, a):
        """FEJ: a new landmark's first estimate is where it is initialised (``a`` = lm_new)."""
        if not fej:
            return fe
        return lax.dynamic_update_slice(fe, jnp.where(is_new, a, lax.dynamic_slice(fe, (i0f,), (2,))), (i0f,))

    def apply(mean, P, fe, active, ids, zid, factors, outs, ints):
        W, Q, a = factors
        j, free, decision = ints[J], ints[FREE], ints[DECISION]
        is_upd, is_new = ints[IS_UPD] > 0, ints[IS_NEW] > 0
        mean2, P2 = core.lowrank_apply(mean, P, W, Q, a, is_upd)
        fe2 = new_fe(fe, is_new, core._index(free), a)
        new_id = (jnp.where(zid >= 0, zid, free) if mode == "known" else free).astype(ids.dtype)
        at_free = is_new & (jnp.arange(active.shape[0]) == free)  # (N,) selects, not scatters
        active2 = active | at_free
        ids2 = jnp.where(at_free, new_id, ids)
        slot = jnp.where(is_upd, j, jnp.where(is_new, free, -1)).astype(jnp.int32)
        return (mean2, P2, fe2, active2, ids2), ObsOutputs(*outs, decision, slot, ints[ITERATE])

    def kept(mean, P, fe, active, ids, outs, ints):
        return (mean, P, fe, active, ids), ObsOutputs(*outs, ints[DECISION], jnp.int32(-1), ints[ITERATE])

    @jax.custom_vjp
    def observe(*args):
        # Not differentiated: a padded observation computes nothing, and a discarded
        # one (ambiguous, rejected, dropped) skips the O(D^2) pass.
        mean, P, fe, z, R, active, ids, mask, zid, gates = args
        factors, outs, (ints, _, _) = lax.cond(mask, lambda: associate(*args), lambda: no_association(*args))
        return lax.cond(
            ints[CHANGED] > 0,
            lambda: apply(mean, P, fe, active, ids, zid, factors, outs, ints),
            lambda: kept(mean, P, fe, active, ids, outs, ints),
        )

    def fwd(*args):
        # Differentiated: the same without the second cond (an O(D^2) pass with zero
        # factors is cheaper in XLA's gradient program than a cond over P).
        mean, P, fe, z, R, active, ids, mask, zid, gates = args
        factors, outs, res = lax.cond(mask, lambda: associate(*args), lambda: no_association(*args))
        return apply(mean, P, fe, active, ids, zid, factors, outs, res[0]), res

    def bwd_full(res, g):
        ints, floats, rows = res
        (g_mean, g_P, g_fe, _, _), (g_innov, g_nis, g_nll, _, _, _) = g
        changed, j, free = ints[CHANGED] > 0, ints[J], ints[FREE]
        is_upd, is_new = ints[IS_UPD] > 0, ints[IS_NEW] > 0
        flags = (ints[ACTIVE_J] > 0, ints[SEEN] > 0, is_upd)
        pose, lm_j, z, R = floats[:3], floats[3:5], floats[5:7], floats[7:11].reshape(2, 2)
        fe_pts = (floats[11:14], floats[14:16]) if fej else ()
        i0, i0f = core._index(j), core._index(free)
        small_in = (pose, lm_j) + _blocks(rows, i0) + (z, R) + fe_pts
        iterate = ints[ITERATE] > 0 if adaptive else None
        (big_in, _), small_vjp = jax.vjp(
            lambda *a: _small(meas, flags, *a, iterations=iterations, iterate=iterate), *small_in
        )

        def unchanged_bwd():
            return (g_mean, g_P, g_fe, jnp.zeros_like(rows)) + tuple(jnp.zeros_like(a) for a in big_in + (R,))

        def changed_bwd():
            (W, Q, a), f_vjp = jax.vjp(
                lambda rows, *small: _factors(is_upd, is_new, rows, i0f, *small), rows, *big_in, R
            )
            gW, gQ, ga = core.lowrank_bwd(g_mean, g_P, W, Q, a)
            # A new landmark overwrites its slot: nothing flows to the old (zero) values.
            keep = jnp.where(is_new, 0.0, 1.0).astype(g_P.dtype)
            gm = lax.dynamic_update_slice(g_mean, keep * lax.dynamic_slice(g_mean, (i0f,), (2,)), (i0f,))
            gP = lax.dynamic_update_slice_in_dim(g_P, keep * core._rows(g_P, i0f), i0f, axis=0)
            gP = lax.dynamic_update_slice_in_dim(gP, keep * lax.dynamic_slice_in_dim(gP, i0f, 2, axis=1), i0f, axis=1)
            gfe = g_fe
            if fej:  # its first estimate too is overwritten, by a = lm_new
                g_slot = lax.dynamic_slice(g_fe, (i0f,), (2,))
                ga = ga + (1.0 - keep) * g_slot
                gfe = lax.dynamic_update_slice(g_fe, keep * g_slot, (i0f,))
            return (gm, gP, gfe) + f_vjp((gW, gQ, ga))

        gm, gP, gfe, g_rows, gnu, gS, gHx, gHl, glm, gGx, gGz, gR = lax.cond(changed, changed_bwd, unchanged_bwd)
        g_small = small_vjp(((gnu, gS, gHx, gHl, glm, gGx, gGz), (g_innov, g_nis, g_nll)))
        g_pose, g_lm, g_Pxx, g_Pxl, g_Pll, g_z, g_R = g_small[:7]
        gm = gm.at[:3].add(g_pose)
        gm = lax.dynamic_update_slice(gm, lax.dynamic_slice(gm, (i0,), (2,)) + g_lm, (i0,))
        if fej:
            g_pose_fe, g_lm_fe = g_small[7:]
            gfe = gfe.at[:3].add(g_pose_fe)
            gfe = lax.dynamic_update_slice(gfe, lax.dynamic_slice(gfe, (i0,), (2,)) + g_lm_fe, (i0,))
        # The blocks' cotangents join the rows' before they are added into gP (two row writes).
        g_rows = g_rows.at[:3, :3].add(g_Pxx)
        g_rows = lax.dynamic_update_slice_in_dim(
            g_rows, lax.dynamic_slice_in_dim(g_rows, i0, 2, axis=1) + jnp.concatenate([g_Pxl, g_Pll]), i0, axis=1
        )
        gP = gP.at[:3, :].add(g_rows[:3])
        gP = lax.dynamic_update_slice_in_dim(gP, core._rows(gP, i0) + g_rows[3:], i0, axis=0)
        return (gm, gP, gfe, g_z, gR + g_R, None, None, None, None, None)

    def bwd(res, g):
        (g_mean, g_P, g_fe, _, _), _ = g
        ints = res[0]
        zeros = (jnp.zeros(2, g_P.dtype), jnp.zeros((2, 2), g_P.dtype), None, None, None, None, None)
        return lax.cond(ints[MASK] > 0, lambda: bwd_full(res, g), lambda: (g_mean, g_P, g_fe) + zeros)

    observe.defvjp(fwd, bwd)
    return observe
