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


def filter_step(model: SlamModel, carry, x, full_cov: bool = False):
    """One step: carry = (SlamState, correction aux state);
    x = (dt, u, z (M,2), z_mask (M,), z_id (M,), u_cov, z_cov)."""
    state, aux = carry
    dt, u, z, zmask, zid, ucov, zcov = x
    u, aux = model.controls(u, dt, aux)
    state = ekf.predict(state, model.motion, u, dt, model.control_cov(u, dt, ucov),
                        model.noise.pose_cov_rate())
    M = z.shape[0]
    zc = model.observations(z)

    def frame(s):
        if zcov is None:
            return lax.scan(lambda s, o: process_observation(model, s, o[0], o[1], o[2],
                                                             model.meas_cov(o[0])), s, (zc, zmask, zid))
        return lax.scan(lambda s, o: process_observation(model, s, o[0], o[1], o[2],
                                                         model.meas_cov(o[0], o[3])),
                        s, (zc, zmask, zid, zcov))

    def skip(s):
        zero = jnp.zeros(M, z.dtype)
        return s, (jnp.zeros((M, 2), z.dtype), zero, zero, jnp.zeros(M, jnp.int32), -jnp.ones(M, jnp.int32))

    state, (innov, nis, nll, decision, slot) = lax.cond(jnp.any(zmask), frame, skip, state)
    out = StepOutputs(pose=state.mean[:3], pose_cov=state.cov[:3, :3], innov=innov, nis=nis,
                      innov_nll=nll, decision=decision, slot=slot,
                      cov=state.cov if full_cov else jnp.zeros((0,), state.cov.dtype))
    return (state, aux), out


def _stream_xs(steps):
    return (steps.dt, steps.u, steps.z, steps.z_mask, steps.z_id, steps.u_cov, steps.z_cov)


def run_filter(model: SlamModel, steps, pose0, state0: Optional[SlamState] = None,
               chunk: Optional[int] = None, full_cov: bool = False, aux0=None) -> FilterResult:
    """Run the EKF-SLAM over a whole stream.

    Args:
        model: the SlamModel (noise parameters, models, association, capacity).
        steps: a :class:`dslam.data.stream.Steps` of JAX arrays, T steps.
        pose0: (3,) initial pose (used when ``state0`` is None).
        state0: an initial SlamState (e.g. carried over from a previous window).
        chunk: if set, a two-level scan whose chunks of ``chunk`` steps are
            rematerialised in the backward pass (memory ~ T/chunk + chunk states).
            T must be a multiple of ``chunk`` (pad with ``dslam.data.stream.pad_steps``).
        full_cov: also stack the full joint covariance per step.
        aux0: initial correction state (default ``model.init_aux``), e.g. carried
            over from a previous window with ``state0``.

    Returns:
        FilterResult(final SlamState, StepOutputs stacked over T).
    """
    dtype = model.noise.log_init_std.dtype
    if state0 is None:
        state0 = init_state(pose0, model.noise.init_cov(), model.capacity, dtype)
    carry0 = (state0, model.init_aux(dtype) if aux0 is None else aux0)
    step = jax.checkpoint(lambda s, x: filter_step(model, s, x, full_cov), prevent_cse=False)
    xs = _stream_xs(steps)
    if chunk is None:
        (final, aux), out = lax.scan(step, carry0, xs)
        return FilterResult(final, out, aux)
    T = steps.dt.shape[0]
    if T % chunk:
        raise ValueError(f"T={T} is not a multiple of chunk={chunk}; pad the stream with pad_steps")
    xs_c = jax.tree_util.tree_map(lambda a: a.reshape((T // chunk, chunk) + a.shape[1:]), xs)

    @jax.checkpoint
    def outer(s, xc):
        return lax.scan(step, s, xc)

    (final, aux), out = lax.scan(outer, carry0, xs_c)
    out = jax.tree_util.tree_map(lambda a: a.reshape((T,) + a.shape[2:]), out)
    return FilterResult(final, out, aux)
