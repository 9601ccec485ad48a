"""Regroup a flat event stream into (predictions..., frame) groups for the scan.

Most steps of a multi-rate stream only predict (40 Hz odometry, 5 Hz laser).
Scanning them one by one moves the whole (D, D) covariance through every
iteration (and through the backward pass). Instead the outer scan runs over
*groups*: up to ``K`` consecutive steps whose predictions touch only the pose
blocks (an inner scan over small arrays), the last of which carries the frame.
Groups are padded at the front with exact no-op steps (dt = 0, u = 0). The
result is identical to the flat step-by-step filter; outputs are mapped back
to the original ``T`` steps.

This layout is computed on the host (NumPy) because it depends on which steps
carry observations.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import equinox as eqx
import numpy as np

from dslam import device


class GroupedSteps(eqx.Module):
    """Attributes (G groups of K sub-steps, M observations, T original steps):
    dt: (G, K); u: (G, K, U); u_cov: (G, K, U, U) or None.
    valid: (G, K) bool, False for padding sub-steps (skipped exactly).
    z: (G, M, 2); z_mask: (G, M); z_id: (G, M); z_cov: (G, M, 2, 2) or None —
        the frame at the end of each group (all masked if the group has none).
    sub_index: (T,) int32 flat index (g * K + k) of each original step's sub-step.
    last_step: (G,) int32 original index of each group's last step (the frame's step).
    obs_col: (G, M') int32 column of each group observation in that step's
        original frame (-1 = padding), to map outputs back to (T, M).
    max_obs: M of the original stream.
    """

    dt: np.ndarray
    u: np.ndarray
    u_cov: Optional[np.ndarray]
    valid: np.ndarray
    z: np.ndarray
    z_mask: np.ndarray
    z_id: np.ndarray
    z_cov: Optional[np.ndarray]
    sub_index: np.ndarray
    last_step: np.ndarray
    obs_col: np.ndarray
    max_obs: int = eqx.field(static=True, default=0)

    def _replace(self, **kw) -> "GroupedSteps":
        return dataclasses.replace(self, **kw)

    @property
    def num_groups(self) -> int:
        return int(self.dt.shape[0])

    @property
    def group_len(self) -> int:
        return int(self.dt.shape[1])


def choose_group_len(z_mask: np.ndarray, max_len: int = 32) -> int:
    """A group length covering most gaps between frames (the 90th percentile)."""
    frames = np.nonzero(np.asarray(z_mask).any(axis=1))[0]
    if frames.size < 2:
        return max(1, min(max_len, int(np.asarray(z_mask).shape[0])))
    gaps = np.diff(np.concatenate([[-1], frames]))
    return int(np.clip(np.ceil(np.percentile(gaps, 90)), 1, max_len))


def choose_group_obs(z_mask: np.ndarray) -> int:
    """Observations per group: the median frame size (bigger frames split over groups).

    Padded observation slots cost almost as much as real ones and a split costs one
    extra (prediction-free) group; on the simulator and the car park the median
    measured fastest (scripts/bench/bench.py)."""
    n = np.asarray(z_mask).sum(axis=1)
    n = n[n > 0]
    return int(max(1, np.ceil(np.percentile(n, 50)))) if n.size else 1


def group_steps(steps, group_len: Optional[int] = None, group_obs: Optional[int] = None) -> GroupedSteps:
    """Group a flat :class:`dslam.data.stream.Steps` (NumPy) into :class:`GroupedSteps`.

    ``group_len`` K (default :func:`choose_group_len`) sub-steps per group;
    ``group_obs`` M' (default :func:`choose_group_obs`) observations per group: a
    frame with more is split over several consecutive groups whose sub-steps are
    all padding, which processes the same observations in the same order.
    """
    z_mask = np.asarray(steps.z_mask)
    T, M = z_mask.shape
    K = choose_group_len(z_mask) if group_len is None else int(group_len)
    Mg = choose_group_obs(z_mask) if group_obs is None else int(group_obs)
    has_frame = z_mask.any(axis=1)
    # group boundaries: close after every frame step, or after K steps
    ends = []
    start = 0
    for k in range(T):
        if has_frame[k] or k - start + 1 == K:
            ends.append(k)
            start = k + 1
    if start < T:
        ends.append(T - 1)
    ends = np.asarray(ends, dtype=np.int64)
    starts = np.concatenate([[0], ends[:-1] + 1])
    lengths = ends - starts + 1
    # split frames larger than Mg into extra groups
    cols = [np.nonzero(z_mask[e])[0] for e in ends]
    n_parts = np.array([max(1, -(-len(c) // Mg)) for c in cols])
    G = int(n_parts.sum())
    first_group = np.concatenate([[0], np.cumsum(n_parts)[:-1]])  # group index of each base group
    last_group = first_group + n_parts - 1
    # sub-step slot of each original step: right-aligned in its (first) group
    base_of = np.repeat(np.arange(len(ends)), lengths)
    pos = np.arange(T) - starts[base_of] + (K - lengths[base_of])
    sub_index = (first_group[base_of] * K + pos).astype(np.int64)
    # a frame step reports the pose after its last part
    is_end = np.arange(T) == ends[base_of]
    sub_index[is_end] = last_group[base_of[is_end]] * K + (K - 1)

    U = steps.u.shape[1]
    dt = np.zeros(G * K)
    u = np.zeros((G * K, U))
    valid = np.zeros(G * K, dtype=bool)
    sub_pos = first_group[base_of] * K + pos
    valid[sub_pos] = True
    dt[sub_pos] = steps.dt
    u[sub_pos] = steps.u
    u_cov = None
    if steps.u_cov is not None:
        u_cov = np.zeros((G * K, U, U))
        u_cov[sub_pos] = steps.u_cov
        u_cov = u_cov.reshape(G, K, U, U)
    z = np.zeros((G, Mg, 2))
    z[..., 0] = 1.0
    zm = np.zeros((G, Mg), dtype=bool)
    zid = -np.ones((G, Mg), dtype=np.int32)
    z_cov = None if steps.z_cov is None else np.tile(np.eye(2), (G, Mg, 1, 1))
    obs_col = -np.ones((G, Mg), dtype=np.int32)
    group_step = np.zeros(G, dtype=np.int32)
    for b, e in enumerate(ends):
        for p in range(n_parts[b]):
            g = first_group[b] + p
            group_step[g] = e
            c = cols[b][p * Mg : (p + 1) * Mg]
            n = len(c)
            z[g, :n] = steps.z[e, c]
            zm[g, :n] = True
            zid[g, :n] = steps.z_id[e, c]
            obs_col[g, :n] = c
            if z_cov is not None:
                z_cov[g, :n] = steps.z_cov[e, c]
    return GroupedSteps(
        dt=dt.reshape(G, K),
        u=u.reshape(G, K, U),
        u_cov=u_cov,
        valid=valid.reshape(G, K),
        z=z,
        z_mask=zm,
        z_id=zid,
        z_cov=z_cov,
        sub_index=sub_index.astype(np.int32),
        last_step=group_step,
        obs_col=obs_col,
        max_obs=M,
    )


def flat_groups(steps) -> GroupedSteps:
    """The trivial grouping (K = 1) of a flat stream; works on traced JAX arrays too."""
    import jax.numpy as jnp

    T = steps.dt.shape[0]
    idx = jnp.arange(T, dtype=jnp.int32)
    return GroupedSteps(
        dt=steps.dt[:, None],
        u=steps.u[:, None],
        u_cov=None if steps.u_cov is None else steps.u_cov[:, None],
        valid=jnp.ones((T, 1), bool),
        z=steps.z,
        z_mask=steps.z_mask,
        z_id=steps.z_id,
        z_cov=steps.z_cov,
        sub_index=idx,
        last_step=idx,
        obs_col=jnp.broadcast_to(jnp.arange(steps.z.shape[1], dtype=jnp.int32), steps.z_mask.shape),
        max_obs=steps.z.shape[1],
    )


def to_device(groups: GroupedSteps, dtype) -> GroupedSteps:
    """NumPy groups -> JAX arrays (floats in ``dtype``): :func:`dslam.device.to_device`."""
    return device.to_device(groups, dtype)


def pad_groups(groups: GroupedSteps, num_groups: int) -> GroupedSteps:
    """Append empty groups (all sub-steps invalid, no frame) up to ``num_groups``.

    Works on NumPy or JAX arrays. Padded groups map to no original step.
    """
    import jax.numpy as jnp

    G = groups.dt.shape[0]
    n = num_groups - G
    if n < 0:
        raise ValueError(f"cannot pad {G} groups down to {num_groups}")
    if n == 0:
        return groups

    def pad(a, fill=0):
        if a is None:
            return None
        tail = jnp.full((n,) + a.shape[1:], fill, dtype=a.dtype)
        return jnp.concatenate([jnp.asarray(a), tail], axis=0)

    zpad = pad(groups.z, 0)
    zpad = zpad.at[G:, :, 0].set(1.0)
    zcov = None
    if groups.z_cov is not None:
        zcov = jnp.concatenate(
            [
                jnp.asarray(groups.z_cov),
                jnp.broadcast_to(jnp.eye(2, dtype=groups.z_cov.dtype), (n,) + groups.z_cov.shape[1:]),
            ]
        )
    return GroupedSteps(
        dt=pad(groups.dt),
        u=pad(groups.u),
        u_cov=pad(groups.u_cov),
        valid=pad(groups.valid, False),
        z=zpad,
        z_mask=pad(groups.z_mask, False),
        z_id=pad(groups.z_id, -1),
        z_cov=zcov,
        sub_index=jnp.asarray(groups.sub_index),
        last_step=pad(groups.last_step, groups.sub_index.shape[0]),
        obs_col=pad(groups.obs_col, -1),
        max_obs=groups.max_obs,
    )
