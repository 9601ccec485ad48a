"""Cut sequences into equal-length training windows and assemble minibatches.

A :class:`WindowSet` stacks the windows of every training sequence (NumPy arrays
with a leading window axis) and ends with one *null window* (all no-op steps, all
masks False) used to pad minibatches: it changes no state and adds nothing to a
loss. Every window has the same length (the last window of a sequence is padded
with :func:`pad_steps` no-op steps, its loss masks False there); observation slots
are padded to the largest ``M`` over the sequences, truth landmarks to the largest
``L``. :func:`group_windows` regroups every window for the filter's grouped scan
(one group length, the same number of groups per window).

``pose0`` of a window is where a *re-initialised* filter starts: the sequence's
own initial estimate for its first window, else the reference pose (ground truth;
see :func:`reference_poses`) at the end of the step before the window.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

import jax
import numpy as np

from dslam.data.stream import PAD_RANGE, Sequence, Steps, pad_steps
from dslam.filter.groups import choose_group_len, choose_group_obs, group_steps, pad_groups
from dslam.learn.losses import Truth


class WindowSet(NamedTuple):
    """Stacked windows (leading axis n_windows + 1; the last is the null window).

    steps: Steps (n, W, ...); truth: Truth (n, W, ...) / (n, L, ...); pose0 (n, 3);
    seq (n,) sequence index (-1: null); index (n,) window index in its sequence;
    per_seq: tuple of index arrays, the windows of each sequence in order;
    names: sequence names.
    """

    steps: Steps
    truth: Truth
    pose0: np.ndarray
    seq: np.ndarray
    index: np.ndarray
    per_seq: tuple
    names: tuple

    @property
    def null(self) -> int:
        return int(self.seq.shape[0] - 1)

    @property
    def length(self) -> int:
        """Steps per window (original steps, also after grouping)."""
        return int(self.truth.pose.shape[1])


def auto_chunk(window: int) -> int:
    """A checkpoint chunk near sqrt(window), preferring a divisor of ``window``."""
    r = math.sqrt(window)
    divs = [d for d in range(max(1, int(r / 2)), int(2 * r) + 1) if window % d == 0]
    if divs:
        return min(divs, key=lambda d: abs(d - r))
    return max(1, int(math.ceil(r)))


def pad_obs(steps: Steps, M: int) -> Steps:
    """Pad the observation axis to ``M`` slots (empty, masked)."""
    m = steps.max_obs
    if m == M:
        return steps
    if m > M:
        raise ValueError(f"cannot pad {m} observation slots down to {M}")
    T = steps.num_steps
    n = M - m
    zpad = np.zeros((T, n, 2))
    zpad[..., 0] = PAD_RANGE
    z_cov = None
    if steps.z_cov is not None:
        z_cov = np.concatenate([steps.z_cov, np.broadcast_to(np.eye(2), (T, n, 2, 2))], axis=1)
    return steps._replace(
        z=np.concatenate([steps.z, zpad], axis=1),
        z_mask=np.concatenate([steps.z_mask, np.zeros((T, n), bool)], axis=1),
        z_id=np.concatenate([steps.z_id, -np.ones((T, n), np.int32)], axis=1),
        z_cov=z_cov,
    )


def truth_arrays(
    seq: Sequence, L: int, start: int = 0, stop: Optional[int] = None, mask_from: int = 0, mask_to: Optional[int] = None
):
    """NumPy Truth for steps [start, stop) with pose masks, and the innovation NLL's
    ``obs_mask``, kept only on [mask_from, mask_to) (absolute step indices) and landmarks padded
    to ``L``."""
    T = seq.steps.num_steps
    stop = T if stop is None else stop
    mask_to = T if mask_to is None else mask_to
    n = stop - start
    tr = seq.truth
    keep = np.zeros(n, bool)
    lo, hi = max(mask_from, start) - start, min(mask_to, stop) - start
    if hi > lo:
        keep[lo:hi] = True
    lm = np.zeros((L, 2))
    lm_id = -np.ones(L, np.int32)
    lm_mask = np.zeros(L, bool)
    if tr is None:
        return Truth(np.zeros((n, 3)), np.zeros(n, bool), np.zeros(n, bool), lm, lm_id, lm_mask, keep)
    k = len(tr.landmarks)
    if k > L:
        raise ValueError(f"{k} truth landmarks do not fit L={L}")
    if k:
        lm[:k] = tr.landmarks
        lm_id[:k] = tr.landmark_ids
        lm_mask[:k] = True
    return Truth(
        np.asarray(tr.pose[start:stop], np.float64),
        np.asarray(tr.pose_mask[start:stop]) & keep,
        np.asarray(tr.heading_mask[start:stop]) & keep,
        lm,
        lm_id,
        lm_mask,
        keep,
    )


def _pad_truth(tr: Truth, length: int) -> Truth:
    n = tr.pose.shape[0]
    if n == length:
        return tr
    k = length - n
    return tr._replace(
        pose=np.concatenate([tr.pose, np.zeros((k, 3))]),
        pose_mask=np.concatenate([tr.pose_mask, np.zeros(k, bool)]),
        heading_mask=np.concatenate([tr.heading_mask, np.zeros(k, bool)]),
        obs_mask=np.concatenate([tr.obs_mask, np.zeros(k, bool)]),
    )


def stream_cov_policy(seqs, use_stream_cov: bool) -> tuple[bool, bool]:
    """(keep u_cov, keep z_cov): all sequences must agree when the covariances are used."""
    if not use_stream_cov:
        return False, False
    res = []
    for field in ("u_cov", "z_cov"):
        have = [getattr(s.steps, field) is not None for s in seqs]
        if any(have) and not all(have):
            names = [s.name for s, h in zip(seqs, have) if not h]
            raise ValueError(
                f"noise.use_stream_cov: sequences {names} have no {field} but others do; "
                f"train them separately or set noise.use_stream_cov=false"
            )
        res.append(all(have) and bool(have))
    return res[0], res[1]


def max_landmarks(seqs) -> int:
    return max([0] + [0 if s.truth is None else len(s.truth.landmarks) for s in seqs])


def make_windows(seqs, window: int, length: int, stops, reference: list, use_stream_cov: bool = True) -> WindowSet:
    """Windows of ``window`` steps (padded to ``length``) over steps [0, stops[i]) of each sequence.

    ``reference[i]``: (T_i, 3) re-initialisation poses (see :func:`reference_poses`).
    """
    if length < window:
        raise ValueError(f"window length {length} < {window}")
    keep_u, keep_z = stream_cov_policy(seqs, use_stream_cov)
    M = max(s.steps.max_obs for s in seqs)
    L = max_landmarks(seqs)
    steps_l, truth_l, pose0_l, seq_l, idx_l, per_seq = [], [], [], [], [], []
    for i, (seq, stop) in enumerate(zip(seqs, stops)):
        st = seq.steps._replace(u_cov=seq.steps.u_cov if keep_u else None, z_cov=seq.steps.z_cov if keep_z else None)
        st = pad_obs(st, M)
        ids = []
        n_win = max(1, int(math.ceil(stop / window)))
        for k in range(n_win):
            a, b = k * window, min((k + 1) * window, stop)
            steps_l.append(pad_steps(st.slice(a, b), length))
            truth_l.append(_pad_truth(truth_arrays(seq, L, a, b), length))
            pose0_l.append(np.asarray(seq.pose0, np.float64) if k == 0 else np.asarray(reference[i][a - 1]))
            seq_l.append(i)
            idx_l.append(k)
            ids.append(len(steps_l) - 1)
        per_seq.append(np.asarray(ids))
    # null window: all no-ops
    null_steps = steps_l[0]
    null_steps = pad_steps(null_steps.slice(0, 0)._replace(t=np.zeros(0)), length)
    steps_l.append(null_steps)
    t0 = truth_l[0]
    truth_l.append(
        Truth(
            np.zeros((length, 3)),
            np.zeros(length, bool),
            np.zeros(length, bool),
            t0.landmarks,
            t0.landmark_ids,
            np.zeros_like(t0.landmark_mask),
            np.zeros(length, bool),
        )
    )
    pose0_l.append(np.zeros(3))
    seq_l.append(-1)
    idx_l.append(-1)
    stack = lambda xs: None if xs[0] is None else np.stack(xs)  # noqa: E731
    steps = Steps(*[stack([getattr(s, f) for s in steps_l]) for f in Steps._fields])
    truth = Truth(*[np.stack([getattr(t, f) for t in truth_l]) for f in Truth._fields])
    return WindowSet(
        steps,
        truth,
        np.stack(pose0_l),
        np.asarray(seq_l),
        np.asarray(idx_l),
        tuple(per_seq),
        tuple(s.name for s in seqs),
    )


def group_windows(ws: WindowSet, group_len: Optional[int] = None) -> WindowSet:
    """The same windows with their steps regrouped by :func:`dslam.filter.groups.group_steps`
    (one group length ``K`` for all, every window padded to the same number of groups)."""
    n = ws.steps.dt.shape[0]
    flat = [Steps(*[None if a is None else a[i] for a in ws.steps]) for i in range(n)]
    all_mask = np.concatenate([f.z_mask for f in flat[:-1]] or [flat[0].z_mask])
    if group_len is None:
        group_len = choose_group_len(all_mask)
    group_obs = choose_group_obs(all_mask)
    groups = [group_steps(f, group_len, group_obs) for f in flat]
    G = max(g.num_groups for g in groups)
    groups = [pad_groups(g, G) for g in groups]
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *groups)
    return ws._replace(steps=stacked)


def gather(ws: WindowSet, idx) -> tuple:
    """(steps, Truth, pose0) NumPy arrays of the windows ``idx`` (B,); steps are
    :class:`Steps` or (after :func:`group_windows`) ``GroupedSteps``."""
    idx = np.asarray(idx)
    import jax

    take = lambda t: jax.tree_util.tree_map(lambda a: a[idx], t)  # noqa: E731
    return take(ws.steps), take(ws.truth), ws.pose0[idx]


def epoch_plan(ws: WindowSet, batch_size: int, carry_state: bool, perm) -> list:
    """Minibatches of one epoch: a list of (idx (B,), reinit (B,) bool, lane_reset bool).

    ``perm``: a permutation (NumPy) of the windows (no carry) or of the sequences (carry).
    Without carry: shuffled windows, every one re-initialised. With carry: groups of
    ``batch_size`` sequences side by side (lanes), their windows in order; a lane's
    first window is re-initialised, the others continue from the previous window's
    final state; exhausted lanes run the null window. ``lane_reset``: a new group starts.
    """
    n_seq = len(ws.per_seq)
    if not carry_state:
        n = ws.null
        B = min(batch_size, n)
        order = np.asarray(perm)
        plan = []
        for s in range(0, n, B):
            idx = order[s : s + B]
            idx = np.concatenate([idx, np.full(B - idx.size, ws.null)])
            plan.append((idx, np.ones(B, bool), True))
        return plan
    B = min(batch_size, n_seq)
    order = np.asarray(perm)
    plan = []
    for g in range(0, n_seq, B):
        group = list(order[g : g + B]) + [None] * (B - len(order[g : g + B]))
        K = max(len(ws.per_seq[s]) for s in group if s is not None)
        for k in range(K):
            idx = np.array([ws.per_seq[s][k] if s is not None and k < len(ws.per_seq[s]) else ws.null for s in group])
            plan.append((idx, np.full(B, k == 0), k == 0))
    return plan


def batch_size_of(ws: WindowSet, batch_size: int, carry_state: bool) -> int:
    return min(batch_size, len(ws.per_seq) if carry_state else ws.null)
