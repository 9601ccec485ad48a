"""Fixed-capacity EKF-SLAM state and per-step outputs (pytrees).

Layout of the joint state: ``mean = [x, y, phi, l0x, l0y, l1x, l1y, ...]`` with
``D = 3 + 2 N`` for ``N`` landmark slots. Inactive slots hold zeros in ``mean``
and zero rows/columns in ``cov``; every operation keeps them exactly zero, so
they influence nothing.
"""

from __future__ import annotations

import enum
from typing import Any, NamedTuple, Optional

import jax.numpy as jnp


class Decision(enum.IntEnum):
    """The association decision of one observation (``StepOutputs.decision`` holds their values)."""

    NONE = 0  # no observation (padding)
    UPDATE = 1  # updated the landmark it was associated with
    NEW = 2  # initialised a new landmark
    AMBIGUOUS = 3  # between the update gate and the new-landmark gate: discarded
    DROPPED = 4  # a new landmark, but the map is full
    REJECTED = 5  # known association, outside the outlier gate
    DEFERRED = 6  # a new landmark whose initialisation waits (assoc.defer_new)


# the same values as plain ints, for the traced code (jnp.where of Python ints keeps weak types)
NONE, UPDATE, NEW, AMBIGUOUS, DROPPED, REJECTED, DEFERRED = (int(d) for d in Decision)
DECISION_NAMES = tuple(d.name.lower() for d in Decision)


class SlamState(NamedTuple):
    """Attributes:
    mean: (D,) joint mean, D = 3 + 2 N.
    cov: (D, D) joint covariance.
    active: (N,) bool slot in use.
    ids: (N,) int32 landmark id per slot (-1 = empty).
    fe: first estimates of the FEJ filter (``filter.fej``), laid out like ``mean``
        (D,): ``fe[:3]`` the pose propagated to the last frame (before its updates),
        ``fe[3:]`` each landmark where it was initialised; a (0,) placeholder (or
        None) for the standard EKF.
    """

    mean: jnp.ndarray
    cov: jnp.ndarray
    active: jnp.ndarray
    ids: jnp.ndarray
    fe: Any = None

    @property
    def capacity(self) -> int:
        return self.active.shape[-1]

    @property
    def pose(self):
        return self.mean[..., :3]

    @property
    def landmarks(self):
        """(N, 2) landmark means (zeros in inactive slots)."""
        return self.mean[..., 3:].reshape(self.mean.shape[:-1] + (-1, 2))


class StepOutputs(NamedTuple):
    """Per-step outputs, stacked over time by the scan (leading axis T).

    Attributes:
        pose: (3,) posterior pose mean after the step.
        pose_cov: (3, 3) posterior pose covariance.
        innov: (M, 2) innovation against the associated / nearest landmark.
        nis: (M,) normalised innovation squared for that landmark.
        innov_nll: (M,) Gaussian negative log-likelihood of the innovation
            (updates only, else 0): 0.5 (nis + log det S) + log(2 pi).
        decision: (M,) int32 association decision (NONE, UPDATE, NEW, AMBIGUOUS,
            DROPPED, REJECTED, DEFERRED).
        slot: (M,) int32 slot updated or created (-1 otherwise).
        cov: (D, D) full joint covariance, or a (0,) placeholder when not stored.
        iterated: (M,) int32, 1 where the update was iterated (``filter.iterations`` > 1,
            with ``filter.iterate_when`` only the poorly linearised ones), else 0; None
            where not given (a hand-made result).
        recovered: (T,) int32, 1 at the steps after whose frame the divergence recovery ran
            (``recover.enable``, :mod:`dslam.filter.recover`); None when recovery is off.
    """

    pose: jnp.ndarray
    pose_cov: jnp.ndarray
    innov: jnp.ndarray
    nis: jnp.ndarray
    innov_nll: jnp.ndarray
    decision: jnp.ndarray
    slot: jnp.ndarray
    cov: jnp.ndarray
    iterated: Optional[jnp.ndarray] = None
    recovered: Optional[jnp.ndarray] = None


class ObsOutputs(NamedTuple):
    """What one observation step gives out (:func:`dslam.filter.observe.make_observe`), stacked
    over a frame's M observations by the scan: innov (2,), nis (), innov_nll (), decision
    (int32, a :class:`Decision` value), slot (int32, -1 = none), iterated (int32, 0 or 1)."""

    innov: jnp.ndarray
    nis: jnp.ndarray
    innov_nll: jnp.ndarray
    decision: jnp.ndarray
    slot: jnp.ndarray
    iterated: jnp.ndarray


class FilterResult(NamedTuple):
    """``final``: the SlamState after the last step; ``out``: stacked StepOutputs (T, ...);
    ``aux``: the correction's recurrent state after the last step (``()`` if none)."""

    final: SlamState
    out: StepOutputs
    aux: Any = ()


def init_state(pose0, pose_cov0, capacity: int, dtype=jnp.float64, fej: bool = False) -> SlamState:
    """Empty map with the pose at ``pose0`` (3,) and covariance ``pose_cov0`` (3, 3);
    ``fej``: first estimates (D,) = the mean, else a (0,) placeholder."""
    D = 3 + 2 * capacity
    mean = jnp.zeros(D, dtype).at[:3].set(jnp.asarray(pose0, dtype))
    cov = jnp.zeros((D, D), dtype).at[:3, :3].set(jnp.asarray(pose_cov0, dtype))
    return SlamState(
        mean, cov, jnp.zeros(capacity, bool), -jnp.ones(capacity, jnp.int32), mean if fej else jnp.zeros((0,), dtype)
    )
