"""The whole sequence as one ``jax.lax.scan``: predict, then the frame's
observations one after another (a fixed-length inner scan).

``run_filter`` is jit-compatible (wrap it in ``eqx.filter_jit``), vmappable over
the model's parameters and differentiable; discrete association decisions carry
no gradient, the updates they select do.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
from jax import lax

from dslam.filter import ekf
from dslam.filter.groups import GroupedSteps, flat_groups, pad_groups
from dslam.filter.model import SlamModel
from dslam.filter.state import (AMBIGUOUS, DROPPED, NEW, NONE, REJECTED, UPDATE, FilterResult,
                                SlamState, StepOutputs, init_state)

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


def process_observation(model: SlamModel, state: SlamState, z, mask, zid, R):
    """One observation: associate, then update / initialise / skip.

    Returns (state, (innov (2,), nis, innov_nll, decision, slot)).
    """
    stats = ekf.assoc_stats(state, model.meas, z, R)
    decision, j, free = decide(state, stats, model.assoc.mode, model.gates, mask, zid)
    nu, S, Hx, Hl = stats.nu[j], stats.S[j], stats.Hx[j], stats.Hl[j]
    new_id = jnp.where(zid >= 0, zid, free) if model.assoc.mode == "known" else free
    had_landmark = jnp.any(state.active)

    branch = jnp.where(decision == UPDATE, 1, jnp.where(decision == NEW, 2, 0))
    state = lax.switch(branch, [
        lambda s: s,
        lambda s: ekf.update(s, j, nu, S, Hx, Hl, R),
        lambda s: ekf.initialise(s, model.meas, free, z, R, new_id.astype(jnp.int32)),
    ], state)
    is_upd = decision == UPDATE
    seen = (decision != NONE) & had_landmark
    nis = jnp.where(seen, stats.d[j], 0.0)
    innov = jnp.where(seen, nu, 0.0)
    nll = jnp.where(is_upd, 0.5 * (nis + ekf.logdet2(S)) + LOG_2PI, 0.0)
    slot = jnp.where(is_upd, j, jnp.where(decision == NEW, free, -1)).astype(jnp.int32)
    return state, (innov, nis, nll, decision, slot)


def _frame(model: SlamModel, state: SlamState, z, zmask, zid, zcov):
    """Process one frame (M observations, one after another) if it has any."""
    M = z.shape[0]
    zc = model.observations(z)

    def obs(s, o):
        return process_observation(model, s, o[0], o[1], o[2], model.meas_cov(o[0], o[3]))

    def frame(s):
        return lax.scan(obs, s, (zc, zmask, zid, zcov))

    def skip(s):
        zero = jnp.zeros(M, z.dtype)
        return s, (jnp.zeros((M, 2), z.dtype), zero, zero, jnp.zeros(M, jnp.int32), -jnp.ones(M, jnp.int32))

    return lax.cond(jnp.any(zmask), frame, skip, state)


def group_step(model: SlamModel, carry, g, full_cov: bool = False):
    """One group: up to K predictions on the pose blocks, then the group's frame.

    carry = (SlamState, correction aux); g = (dt (K,), u (K,U), u_cov, valid (K,),
    z (M,2), z_mask (M,), z_id (M,), z_cov). Returns the new carry and
    (poses (K,3), pose covs (K,3,3), frame outputs, full cov or placeholder).
    """
    state, aux = carry
    dt, u, ucov, valid, z, zmask, zid, zcov = g
    pose_cov_rate = model.noise.pose_cov_rate()          # loop-invariant: once per group

    def sub(c, s):
        x, Pxx, Pxl, a = c
        dt_k, u_k, ucov_k, valid_k = s
        u2, a2 = model.controls(u_k, dt_k, a)
        new = ekf.predict_blocks(x, Pxx, Pxl, model.motion, u2, dt_k, model.control_cov(u2, dt_k, ucov_k),
                                 pose_cov_rate) + (a2,)
        new = jax.tree_util.tree_map(lambda n, o: jnp.where(valid_k, n, o), new, c)
        return new, (new[0], new[1])

    c0 = (state.mean[:3], state.cov[:3, :3], state.cov[:3, 3:], aux)
    (x, Pxx, Pxl, aux), (poses, pcovs) = lax.scan(sub, c0, (dt, u, ucov, valid))
    state = ekf.with_pose_blocks(state, x, Pxx, Pxl)
    state, obs_out = _frame(model, state, z, zmask, zid, zcov)
    poses = poses.at[-1].set(state.mean[:3])
    pcovs = pcovs.at[-1].set(state.cov[:3, :3])
    cov = state.cov if full_cov else jnp.zeros((0,), state.cov.dtype)
    return (state, aux), (poses, pcovs, obs_out, cov)


def run_filter(model: SlamModel, steps, pose0, state0: Optional[SlamState] = None,
               chunk: Optional[int] = None, full_cov: bool = False, aux0=None) -> FilterResult:
    """Run the EKF-SLAM over a whole stream.

    Args:
        model: the SlamModel (noise parameters, models, association, capacity).
        steps: a :class:`dslam.data.stream.Steps` of JAX arrays (T steps, scanned
            one by one), or the same stream regrouped on the host with
            :func:`dslam.filter.groups.group_steps` (faster; identical results).
        pose0: (3,) initial pose (used when ``state0`` is None).
        state0: an initial SlamState (e.g. carried over from a previous window).
        chunk: if set, a two-level scan whose chunks of ``chunk`` groups are
            rematerialised in the backward pass (memory ~ G/chunk + chunk states);
            the groups are padded internally to a multiple of ``chunk``.
        full_cov: also stack the full joint covariance per step (flat streams only).
        aux0: initial correction state (default ``model.init_aux``), e.g. carried
            over from a previous window with ``state0``.

    Returns:
        FilterResult(final SlamState, StepOutputs stacked over T, final aux).
    """
    groups = steps if isinstance(steps, GroupedSteps) else flat_groups(steps)
    K = groups.dt.shape[1]
    if full_cov and K != 1:
        raise ValueError("full_cov needs a flat stream (group length 1)")
    dtype = model.noise.log_init_std.dtype
    if state0 is None:
        state0 = init_state(pose0, model.noise.init_cov(), model.capacity, dtype)
    carry0 = (state0, model.init_aux(dtype) if aux0 is None else aux0)
    step = jax.checkpoint(lambda c, g: group_step(model, c, g, full_cov), prevent_cse=False)
    T = groups.sub_index.shape[0]
    if chunk is not None:
        G = groups.dt.shape[0]
        groups = pad_groups(groups, -(-G // chunk) * chunk)
    xs = (groups.dt, groups.u, groups.u_cov, groups.valid, groups.z, groups.z_mask, groups.z_id, groups.z_cov)
    if chunk is None:
        (final, aux), ys = lax.scan(step, carry0, xs)
    else:
        G = groups.dt.shape[0]
        xs_c = jax.tree_util.tree_map(lambda a: a.reshape((G // chunk, chunk) + a.shape[1:]), xs)

        @jax.checkpoint
        def outer(c, xc):
            return lax.scan(step, c, xc)

        (final, aux), ys = lax.scan(outer, carry0, xs_c)
        ys = jax.tree_util.tree_map(lambda a: a.reshape((G,) + a.shape[2:]), ys)
    poses, pcovs, (innov, nis, nll, decision, slot), covs = ys
    G = poses.shape[0]
    pose = poses.reshape(G * K, 3)[groups.sub_index]
    pose_cov = pcovs.reshape(G * K, 3, 3)[groups.sub_index]

    M = groups.max_obs
    rows = jnp.broadcast_to(groups.last_step[:, None], groups.obs_col.shape)
    cols = jnp.where(groups.obs_col >= 0, groups.obs_col, M)            # padding -> dropped

    def per_step(a, fill):
        base = jnp.full((T, M) + a.shape[2:], fill, a.dtype)
        return base.at[rows, cols].set(a, mode="drop")

    out = StepOutputs(pose=pose, pose_cov=pose_cov, innov=per_step(innov, 0), nis=per_step(nis, 0),
                      innov_nll=per_step(nll, 0), decision=per_step(decision, NONE), slot=per_step(slot, -1),
                      cov=covs[groups.last_step] if full_cov else jnp.zeros((T, 0), dtype))
    return FilterResult(final, out, aux)
