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

from dslam.filter import ekf, jcbb, preint, recover
from dslam.filter.groups import GroupedSteps, flat_groups, pad_groups
from dslam.filter.model import SlamModel
from dslam.filter.observe import inflate, make_observe
from dslam.filter.state import NONE, FilterResult, SlamState, StepOutputs, init_state


def process_observation(model: SlamModel, state: SlamState, z, mask, zid, R):
    """One observation: associate, then update / initialise / skip (see :mod:`dslam.filter.observe`).

    Returns (state, ObsOutputs(innov (2,), nis, innov_nll, decision, slot, iterated)).
    """
    observe = make_observe(
        model.meas,
        model.assoc.mode,
        model.fej,
        model.iterations,
        model.assoc.defer_new,
        model.iterate_when,
        model.assoc.gate_inflation,
    )
    fe = state.fe if model.fej else jnp.zeros((0,), state.mean.dtype)
    (mean, cov, fe, active, ids), outs = observe(
        state.mean, state.cov, fe, z, R, state.active, state.ids, mask, zid, model.gates
    )
    return SlamState(mean, cov, active, ids, fe), outs


def _frame(model: SlamModel, state: SlamState, z, zmask, zid, zcov):
    """Process one frame (M observations, one after another; an empty frame's are all masked).

    Returns (state, outputs) or, with ``model.recovery``, (state, (outputs, sightings)):
    sightings = (q (M, 2), m (M, 2), slot (M,)) of :func:`dslam.filter.recover.sighting`."""
    zc = model.observations(z)
    rec = model.recovery is not None
    # small frames unrolled: one loop less per group (car park: 13 -> 10 ms forward)
    unroll = z.shape[0] if z.shape[0] <= 4 else 1

    def obs(s, o):
        s2, out = process_observation(model, s, o[0], o[1], o[2], model.meas_cov(o[0], o[3]))
        return (s2, (out, recover.sighting(model.meas, s, o[0], o[2]))) if rec else (s2, out)

    def frame(s):
        if model.assoc.mode == "jcbb":  # the frame's joint association, as slots in place of the ids
            pair, _ = jcbb.frame_pairing(
                s.mean,
                s.cov,
                s.active,
                zc,
                inflate(jax.vmap(model.meas_cov)(zc, zcov), model.assoc.gate_inflation),
                zmask,
                model.meas,
                model.gates[0],
                model.assoc.jcbb_candidates,
                model.assoc.jcbb_max_nodes,
            )
            return lax.scan(obs, s, (zc, zmask, pair, zcov), unroll=unroll)
        return lax.scan(obs, s, (zc, zmask, zid, zcov), unroll=unroll)

    # No cond over the frame: an empty frame's observations are masked (each computes
    # nothing in its own cond), and a cond whose operand is the whole state makes XLA:CPU
    # copy P through it (measured on Victoria Park, D = 403: 0.67 s -> 0.32 s forward).
    return frame(state)


def _predict_steps(model: SlamModel, state: SlamState, aux, dt, u, ucov, valid):
    """The group's K predictions one after another (any motion model).

    Returns (state, aux, poses (K, 3), pose covs (K, 3, 3))."""
    pose_cov_rate = model.noise.pose_cov_rate()  # loop-invariant: once per group

    def sub(c, s):
        x, Pxx, F, a, shift = c
        dt_k, u_k, ucov_k, valid_k = s
        u2, a2 = model.controls(u_k, dt_k, a)
        x2, Pxx2, F_k = ekf.predict_pose(
            x,
            Pxx,
            model.motion,
            u2,
            dt_k,
            model.control_cov(u2, dt_k, ucov_k),
            pose_cov_rate,
            shift if model.fej else None,
        )
        new = (x2, Pxx2, ekf.mm(F_k, F), a2, jnp.zeros_like(shift))  # the shift is used once
        new = jax.tree_util.tree_map(lambda n, o: jnp.where(valid_k, n, o), new, c)
        return new, (new[0], new[1])

    # The sub-steps carry the pose block and the product of the motion Jacobians;
    # the (3, 2N) cross-covariance is moved once per group: Pxl' = (F_K ... F_1) Pxl.
    # FEJ: ``shift`` is what the last frame's updates moved the position by (posterior
    # minus propagated); the group's first prediction takes it into its Jacobian.
    dtype = state.cov.dtype
    shift = _fej_shift(model, state)
    c0 = (state.mean[:3], state.cov[:3, :3], jnp.eye(3, dtype=dtype), aux, shift)
    # Rematerialised sub-steps: the backward pass keeps only their (small) carries
    # instead of a dozen residual arrays per sub-step (measured: ~7 % faster gradient).
    sub_fn = jax.checkpoint(sub, prevent_cse=False)
    (x, Pxx, F, aux, _), (poses, pcovs) = lax.scan(sub_fn, c0, (dt, u, ucov, valid))
    state = _moved(model, state, x, Pxx, F, jnp.any(valid))
    return state, aux, poses, pcovs


def _fej_shift(model: SlamModel, state: SlamState):
    """(2,) FEJ: what the last frame's updates moved the position by; (0,) without FEJ."""
    return state.mean[:2] - state.fe[:2] if model.fej else jnp.zeros((0,), state.cov.dtype)


def _moved(model: SlamModel, state: SlamState, x, Pxx, F, any_valid):
    """The state after the group's predictions: pose x, block Pxx, P_xl moved by F."""
    state = ekf.with_pose_blocks(state, x, Pxx, ekf.mm(F, state.cov[:3, 3:]))
    if model.fej:  # the frame's first estimate of the pose: propagated, before its updates
        # (a group without a valid prediction keeps the last one, so no shift is lost)
        state = state._replace(fe=state.fe.at[:3].set(jnp.where(any_valid, x, state.fe[:3])))
    return state


def group_step(model: SlamModel, carry, g, full_cov: bool = False, pre: bool = False):
    """One group: up to K predictions on the pose blocks, then the group's frame.

    carry = (SlamState, correction aux) (with ``model.recovery``: + RecoveryState);
    g = (dt (K,), u (K,U), u_cov, valid (K,), z (M,2), z_mask (M,), z_id (M,), z_cov)
    or, with ``pre``, (:class:`~dslam.filter.preint.Preintegrated`, z, z_mask, z_id, z_cov)
    (with ``model.recovery``: + frame_end (), true if the group ends its step's frame).
    Returns the new carry and (poses (K,3), pose covs (K,3,3), frame outputs, full cov or
    placeholder) (with ``model.recovery``: + fired (), the recovery ran after this group);
    with ``pre`` the first two are the pose (3,) and (cov (3,3), FEJ shift) after its frame,
    where the next group starts (the sub-steps are replayed by :func:`run_filter`), and the
    carry's aux is not advanced: the controls were corrected for the whole stream beforehand
    (``correction.controls_sequence``), and :func:`run_filter` returns that final aux.
    """
    state, aux = carry[:2]
    if pre:
        p, z, zmask, zid, zcov = g[:5]
        rest = g[5:]
        shift = _fej_shift(model, state)
        x, Pxx, F = preint.apply(
            p, state.mean[:3], state.cov[:3, :3], model.noise.pose_cov_rate(), shift if model.fej else None
        )
        state = _moved(model, state, x, Pxx, F, p.any_valid)
    else:
        dt, u, ucov, valid, z, zmask, zid, zcov = g[:8]
        rest = g[8:]
        state, aux, poses, pcovs = _predict_steps(model, state, aux, dt, u, ucov, valid)
    state, obs_out = _frame(model, state, z, zmask, zid, zcov)
    if model.recovery is not None:  # judge the frame; re-localise if the map is lost
        obs_out, (q, m, j) = obs_out
        rec = recover.accumulate(carry[2], obs_out[3], q, m, j)
        state, rec, fired = recover.end_of_group(model.recovery, state, rec, rest[0], model.fej)
    if pre:  # the next group starts here (outputs read from the start would copy P)
        poses, pcovs = state.mean[:3], (state.cov[:3, :3], _fej_shift(model, state))
    else:
        poses = poses.at[-1].set(state.mean[:3])
        pcovs = pcovs.at[-1].set(state.cov[:3, :3])
    cov = state.cov if full_cov else jnp.zeros((0,), state.cov.dtype)
    if model.recovery is not None:
        return (state, aux, rec), (poses, pcovs, obs_out, cov, fired)
    return (state, aux), (poses, pcovs, obs_out, cov)


def run_filter(
    model: SlamModel,
    steps,
    pose0,
    state0: Optional[SlamState] = None,
    chunk: Optional[int] = None,
    full_cov: bool = False,
    aux0=None,
    preintegrate: Optional[bool] = None,
) -> FilterResult:
    """Run the EKF-SLAM over a whole stream.

    Args:
        model: the SlamModel (noise parameters, models, association, capacity).
        steps: a :class:`dslam.data.stream.Steps` of JAX arrays (T steps, scanned
            one by one), or the same stream regrouped on the host with
            :func:`dslam.filter.groups.group_steps` (faster; identical results).
        pose0: (3,) initial pose (used when ``state0`` is None).
        state0: an initial SlamState (e.g. carried over from a previous window).
        chunk: if set, a two-level scan whose chunks of ``chunk`` groups are
            rematerialised in the backward pass: the gradient stores one (D, D)
            state per chunk plus the O(D) residuals of one chunk, instead of the
            O(D) residuals of every observation; the groups are padded
            internally to a multiple of ``chunk``.
        full_cov: also stack the full joint covariance per step (flat streams only).
        aux0: initial correction state (default ``model.init_aux``), e.g. carried
            over from a previous window with ``state0``.
        preintegrate: integrate each group's predictions once, outside the sequential
            scan (:mod:`dslam.filter.preint`); None (default) = whenever the motion
            model is ``se2_equivariant``; False = the step-by-step loop (same results to
            float64 rounding).

    Returns:
        FilterResult(final SlamState, StepOutputs stacked over T, final aux).
    """
    groups = steps if isinstance(steps, GroupedSteps) else flat_groups(steps)
    K = groups.dt.shape[1]
    if model.assoc.mode == "jcbb" and groups.z.shape[-2] < groups.max_obs:
        raise ValueError(
            f"assoc.mode jcbb associates a whole frame at once, but the stream's groups hold "
            f"{groups.z.shape[-2]} of up to {groups.max_obs} observations per frame (frames split "
            f"over groups): group with group_steps(steps, group_obs={groups.max_obs})"
        )
    if full_cov and K != 1:
        raise ValueError("full_cov needs a flat stream (group length 1)")
    dtype = model.noise.log_init_std.dtype
    if state0 is None:
        state0 = init_state(pose0, model.noise.init_cov(), model.capacity, dtype, model.fej)
    elif model.fej and (state0.fe is None or state0.fe.shape != state0.mean.shape):
        state0 = state0._replace(fe=state0.mean)  # the given estimates are the first ones
    elif not model.fej and (state0.fe is None or state0.fe.shape[-1] != 0):
        state0 = state0._replace(fe=jnp.zeros((0,), state0.mean.dtype))
    carry0 = (state0, model.init_aux(dtype) if aux0 is None else aux0)
    rec = model.recovery is not None
    if rec:
        carry0 = carry0 + (recover.init_recovery(model.capacity, dtype),)
    # No per-group rematerialisation: with the hand-written VJP of the observation
    # core the backward pass keeps only O(D) residuals per observation, so storing
    # them is cheaper in time and memory than saving every group's (D, D) carry.
    pre = model.motion.se2_equivariant if preintegrate is None else bool(preintegrate)
    if pre and not model.motion.se2_equivariant:
        raise ValueError(f"preintegrate=True needs an se2_equivariant motion model, not {type(model.motion).__name__}")
    step = lambda c, g: group_step(model, c, g, full_cov, pre)  # noqa: E731
    T = groups.sub_index.shape[0]
    # with recovery: the last group of each step's frame (a big frame is split over groups)
    frame_end = jnp.concatenate([groups.last_step[1:] != groups.last_step[:-1], jnp.ones(1, bool)]) if rec else None
    if chunk is not None:
        G = groups.dt.shape[0]
        groups = pad_groups(groups, -(-G // chunk) * chunk)
        if rec:
            frame_end = jnp.concatenate([frame_end, jnp.ones(groups.dt.shape[0] - G, bool)])
    if pre:  # the controls, their noise and each group's predictions, for every group at once
        Gp = groups.dt.shape[0]
        u2, aux_end = model.correction.controls_sequence(
            groups.u.reshape(Gp * K, -1), groups.dt.reshape(-1), groups.valid.reshape(-1), carry0[1]
        )
        u2 = u2.reshape(groups.u.shape)
        ucov = groups.u_cov
        qcov = (
            jax.vmap(jax.vmap(model.control_cov))(u2, groups.dt, ucov)
            if ucov is not None
            else (jax.vmap(jax.vmap(lambda a, b: model.control_cov(a, b)))(u2, groups.dt))
        )
        incs = preint.increments(model.motion, u2, groups.dt, qcov, groups.valid)
        p = preint.preintegrate(incs)
        xs = (p, groups.z, groups.z_mask, groups.z_id, groups.z_cov)
    else:
        xs = (groups.dt, groups.u, groups.u_cov, groups.valid, groups.z, groups.z_mask, groups.z_id, groups.z_cov)
    if rec:
        xs = xs + (frame_end,)
    if chunk is None:
        carry, ys = lax.scan(step, carry0, xs)
    else:
        G = groups.dt.shape[0]
        xs_c = jax.tree_util.tree_map(lambda a: a.reshape((G // chunk, chunk) + a.shape[1:]), xs)

        @jax.checkpoint
        def outer(c, xc):
            return lax.scan(step, c, xc)

        carry, ys = lax.scan(outer, carry0, xs_c)
        ys = jax.tree_util.tree_map(lambda a: a.reshape((G,) + a.shape[2:]), ys)
    final, aux = carry[:2]
    poses, pcovs, (innov, nis, nll, decision, slot, iterated), covs = ys[:4]
    if pre:  # every sub-step's pose and covariance, replayed from each group's start
        x_end, (P_end, sh_end) = poses, pcovs
        G = x_end.shape[0]
        x0 = jnp.concatenate([state0.mean[None, :3], x_end[:-1]])
        P0 = jnp.concatenate([state0.cov[None, :3, :3], P_end[:-1]])
        shift = jnp.concatenate([_fej_shift(model, state0)[None], sh_end[:-1]])
        rows = preint.replay(incs, x0, P0, shift, model.noise.pose_cov_rate())  # (K, G, 12)
        rows = rows.at[K - 1].set(jnp.concatenate([x_end, P_end.reshape(G, 9)], axis=1))
        both = rows.reshape(K * G, 12)[(groups.sub_index % K) * G + groups.sub_index // K]
        aux = aux_end
    else:
        G = poses.shape[0]
        both = jnp.concatenate([poses.reshape(G * K, 3), pcovs.reshape(G * K, 9)], axis=1)[groups.sub_index]
    pose, pose_cov = both[:, :3], both[:, 3:].reshape(T, 3, 3)  # one gather of (T, 12) rows

    M = groups.max_obs
    rows = jnp.broadcast_to(groups.last_step[:, None], groups.obs_col.shape)
    cols = jnp.where(groups.obs_col >= 0, groups.obs_col, M)  # padding -> dropped

    # Map the (G, M') group observations back to (T, M): one integer scatter of
    # source indices, then a gather per output (XLA CPU gathers are much
    # cheaper than five float scatters).
    target = jnp.where(cols < M, rows * M + cols, T * M).reshape(-1)
    src = (
        jnp.full((T * M + 1,), -1, jnp.int32)
        .at[target]
        .set(jnp.arange(target.shape[0], dtype=jnp.int32), mode="drop")[: T * M]
    )
    has = src >= 0
    src = jnp.maximum(src, 0)

    def per_step(a, fill):
        flat = a.reshape((-1,) + a.shape[2:])[src]
        keep = has.reshape(has.shape + (1,) * (a.ndim - 2))
        return jnp.where(keep, flat, jnp.asarray(fill, a.dtype)).reshape((T, M) + a.shape[2:])

    out = StepOutputs(
        pose=pose,
        pose_cov=pose_cov,
        innov=per_step(innov, 0),
        nis=per_step(nis, 0),
        innov_nll=per_step(nll, 0),
        decision=per_step(decision, NONE),
        slot=per_step(slot, -1),
        cov=covs[groups.last_step] if full_cov else jnp.zeros((T, 0), dtype),
        iterated=per_step(iterated, 0),
    )
    if rec:  # (T,) int32: 1 at the step after whose frame the recovery ran
        fired = jnp.zeros(T, jnp.int32).at[groups.last_step].max(ys[4].astype(jnp.int32), mode="drop")
        out = out._replace(recovered=fired)
    return FilterResult(final, out, aux)
