"""Divergence detection and recovery inside the scan (``recover.*``, known association).

A filter that has lost its map still knows (by barcode) which mapped landmark it sees,
but its pose is so far off that the outlier gate (``assoc.outlier_gate``) rejects the
sightings, and without updates it never comes back. Detection, per frame (a step with
observations; a frame split over several groups counts once, at its last group):

* a sighting is an observation of a mapped landmark (decision UPDATE or REJECTED);
* a frame is *bad* if at least ``min_rejected`` of its sightings were rejected and they
  are at least ``reject_frac`` of its sightings; *good* if it has a sighting and is not
  bad; a frame without sightings leaves the detector as it is;
* ``frames`` bad frames in a row (no good frame between them), whose rejected sightings
  hold two or more distinct landmarks (one point fixes no rotation; the run goes on
  until a second one is rejected), declare the map lost.

Recovery (re-localisation against the map), at the end of the frame that declares it:

* every rejected sighting of the bad run gave a pair (q, m): q the landmark where the
  (wrong) pose estimate puts it (the inverse measurement at the pose of that moment), m
  its mapped position. If the pairs hold two or more distinct landmarks, the rigid
  transform (R(theta), t) minimising sum |R q + t - m|^2 (2-D Procrustes, closed form:
  theta = atan2(C01 - C10, C00 + C11) of the centred cross-covariance C = cov(q, m)) moves
  the pose: position R p + t, heading phi + theta;
* the pose becomes a re-localisation prior: its covariance ``diag(pose_std^2)`` and no
  correlation with the map (the landmark blocks are kept); FEJ's first pose estimate
  becomes the new pose;
* the detector restarts. The following frames' updates (under the same gate) then pull
  the pose in; if they are still rejected, the detector fires again.

The recovery is selected by the trigger (``jnp.where`` on the pose entries and the pose rows
and columns of ``P``), so a run in which it never fires computes the same numbers as the filter
without recovery, to the bit. The
detector's statistics carry no gradient; the moved pose does (R p + t with R, t constant).
The NumPy reference (:func:`dslam.reference.numpy_ekf.numpy_ekf_slam`, ``recover=``)
implements the same rules.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax

from dslam.filter.state import REJECTED, UPDATE, SlamState
from dslam.models.geometry import wrap_angle


class RecoverySettings(eqx.Module):
    """Static recovery settings (``recover.*``); ``pose_std`` (3,) in [m, m, rad]."""

    frames: int = eqx.field(static=True, default=10)
    min_rejected: int = eqx.field(static=True, default=1)
    reject_frac: float = eqx.field(static=True, default=1.0)
    pose_std: tuple = eqx.field(static=True, default=(1.0, 1.0, 0.35))


class RecoveryState(NamedTuple):
    """The detector, carried through the scan.

    Attributes:
        bad: () int32 bad frames in a row.
        frame_seen, frame_rej: () int32 sightings / rejected sightings of the current frame so far.
        n: () float number of rejected pairs of the bad run.
        sq, sm: (2,) sums of q and of m; sqm: (2, 2) sum of q m^T.
        seen: (N,) bool slots among the pairs.
    """

    bad: jnp.ndarray
    frame_seen: jnp.ndarray
    frame_rej: jnp.ndarray
    n: jnp.ndarray
    sq: jnp.ndarray
    sm: jnp.ndarray
    sqm: jnp.ndarray
    seen: jnp.ndarray


def init_recovery(capacity: int, dtype) -> RecoveryState:
    z = jnp.zeros((), jnp.int32)
    return RecoveryState(
        z,
        z,
        z,
        jnp.zeros((), dtype),
        jnp.zeros(2, dtype),
        jnp.zeros(2, dtype),
        jnp.zeros((2, 2), dtype),
        jnp.zeros(capacity, bool),
    )


def _restart(rec: RecoveryState) -> RecoveryState:
    """No bad run: counters and pair sums zero (the frame counters are left to the caller)."""
    return rec._replace(
        bad=jnp.zeros_like(rec.bad),
        n=jnp.zeros_like(rec.n),
        sq=jnp.zeros_like(rec.sq),
        sm=jnp.zeros_like(rec.sm),
        sqm=jnp.zeros_like(rec.sqm),
        seen=jnp.zeros_like(rec.seen),
    )


def sighting(meas, state: SlamState, z, zid):
    """(q (2,), m (2,), slot ()) of observation ``z`` (2,) with id ``zid`` against the state
    before it is processed: q the inverse measurement at the current pose, m the mapped
    position of the landmark with that id (zeros if none). No gradient."""
    mean = lax.stop_gradient(state.mean)
    q = meas.inverse_and_jacobians(mean[:3], lax.stop_gradient(z))[0]
    match = state.active & (state.ids == zid)
    j = jnp.argmax(match).astype(jnp.int32)
    m = lax.dynamic_slice(mean, (3 + 2 * j,), (2,))
    return q, m, j


def accumulate(rec: RecoveryState, decision, q, m, slot) -> RecoveryState:
    """Add one group's observations ((M,) decisions, (M, 2) q and m, (M,) slots) to the
    frame's counts and the bad run's pair sums (rejected sightings only)."""
    rej = decision == REJECTED
    w = rej.astype(rec.n.dtype)
    N = rec.seen.shape[0]
    hit = jnp.any(rej[:, None] & (slot[:, None] == jnp.arange(N)[None, :]), axis=0)
    return rec._replace(
        frame_seen=rec.frame_seen + jnp.sum((decision == UPDATE) | rej).astype(jnp.int32),
        frame_rej=rec.frame_rej + jnp.sum(rej).astype(jnp.int32),
        n=rec.n + jnp.sum(w),
        sq=rec.sq + w @ q,
        sm=rec.sm + w @ m,
        sqm=rec.sqm + jnp.einsum("k,ki,kj->ij", w, q, m),
        seen=rec.seen | hit,
    )


def procrustes(n, sq, sm, sqm):
    """(theta (), t (2,)) of the rigid transform m ~ R(theta) q + t from the pair sums."""
    n = jnp.maximum(n, 1.0)
    mq, mm_ = sq / n, sm / n
    C = sqm / n - jnp.outer(mq, mm_)
    theta = jnp.arctan2(C[0, 1] - C[1, 0], C[0, 0] + C[1, 1])
    c, s = jnp.cos(theta), jnp.sin(theta)
    R = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
    return theta, mm_ - R @ mq


def relocalise(settings: RecoverySettings, state: SlamState, rec: RecoveryState, fej: bool, fired=True) -> SlamState:
    """The recovery: the pose moved by the pairs' rigid transform, its covariance the
    re-localisation prior, no cross terms (the landmark blocks are kept).

    ``fired`` (bool ()): where false the state comes back unchanged, to the bit. Only the pose
    entries and the pose rows / columns of ``P`` are selected (O(D)): a ``lax.cond`` over the
    whole state made XLA:CPU copy ``P`` at every group (UTIAS Dataset1 robot 1, configs/utias.yaml,
    one core under load: 132 -> 93 ms forward; 78 ms with the recovery off)."""
    theta, t = lax.stop_gradient(procrustes(rec.n, rec.sq, rec.sm, rec.sqm))
    # an unselected transform must stay finite: its zero cotangent times a NaN would be NaN
    theta, t = jnp.where(fired, theta, 0.0), jnp.where(fired, t, 0.0)
    c, s = jnp.cos(theta), jnp.sin(theta)
    x = state.mean[:3]
    pos = jnp.stack([c * x[0] - s * x[1], s * x[0] + c * x[1]]) + t
    pose = jnp.concatenate([pos, wrap_angle(x[2:3] + theta)])
    dtype = state.cov.dtype
    D = state.cov.shape[0]
    prior = jnp.diag(jnp.asarray(settings.pose_std, dtype) ** 2)
    rows = jnp.concatenate([prior, jnp.zeros((3, D - 3), dtype)], axis=1)
    P = state.cov
    P = P.at[:3, :].set(jnp.where(fired, rows, P[:3, :])).at[:, :3].set(jnp.where(fired, rows.T, P[:, :3]))
    pose = jnp.where(fired, pose, x)
    mean = state.mean.at[:3].set(pose)
    fe = state.fe.at[:3].set(jnp.where(fired, pose, state.fe[:3])) if fej else state.fe
    return state._replace(mean=mean, cov=P, fe=fe)


def end_of_group(settings: RecoverySettings, state: SlamState, rec: RecoveryState, frame_end, fej: bool):
    """After a group's frame: at the end of a frame, judge it and recover if the map is lost.

    Returns (state, rec, fired bool ())."""
    bad = (rec.frame_rej >= settings.min_rejected) & (rec.frame_rej >= settings.reject_frac * rec.frame_seen)
    good = (rec.frame_seen > 0) & ~bad
    count = rec.bad + bad.astype(jnp.int32)
    fired = frame_end & bad & (count >= settings.frames) & (jnp.sum(rec.seen) >= 2)
    judged = rec._replace(bad=count)
    zero = jnp.zeros((), jnp.int32)
    after = jax_tree_where(frame_end & (good | fired), _restart(judged), jax_tree_where(frame_end, judged, rec))
    after = after._replace(
        frame_seen=jnp.where(frame_end, zero, rec.frame_seen), frame_rej=jnp.where(frame_end, zero, rec.frame_rej)
    )
    state = relocalise(settings, state, rec, fej, fired)  # a select, not a cond over the state
    return state, after, fired


def jax_tree_where(c, a, b):
    """Leafwise ``where(c, a, b)`` of two RecoveryStates."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)
