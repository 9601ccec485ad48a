"""The engine's input: one time-ordered event stream, plus ground truth.

Every data source (simulator, car park, Victoria Park, UTIAS) produces a
:class:`Sequence`. Its :class:`Steps` are what the filter scans over; its
:class:`GroundTruth` is for evaluation and supervised losses only.

Step semantics (step ``k``): predict over ``dt[k]`` with the control ``u[k]``
in force during ``(t[k] - dt[k], t[k]]``, then process the observation frame
``z[k]`` taken at ``t[k]``, one observation after another. A step with
``dt == 0`` and an empty frame is an exact no-op (used for padding).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Optional, Sequence as Seq

import numpy as np

from dslam.errors import DataError  # noqa: F401  (re-exported: dslam.data.stream.DataError)

#: Value written into padded observation slots: finite and harmless (range 1 m, bearing 0).
PAD_RANGE = 1.0


class Steps(NamedTuple):
    """Event stream of ``T`` steps with up to ``M`` observations per step.

    Attributes:
        t: (T,) time at the end of each step [s].
        dt: (T,) step duration [s] (>= 0).
        u: (T, U) control in force over the step (model-specific units).
        z: (T, M, 2) observations: range [m], bearing [rad]; padded slots hold (1, 0).
        z_mask: (T, M) bool, True for a real observation.
        z_id: (T, M) int32 known landmark id, -1 = unknown.
        u_cov: (T, U, U) per-step control covariance, or None (use the noise parameters).
        z_cov: (T, M, 2, 2) per-observation measurement covariance, or None.
    """

    t: np.ndarray
    dt: np.ndarray
    u: np.ndarray
    z: np.ndarray
    z_mask: np.ndarray
    z_id: np.ndarray
    u_cov: Optional[np.ndarray] = None
    z_cov: Optional[np.ndarray] = None

    @property
    def num_steps(self) -> int:
        return int(self.dt.shape[0])

    @property
    def max_obs(self) -> int:
        return int(self.z.shape[1])

    def slice(self, start: int, stop: int) -> "Steps":
        """Steps ``start:stop`` (all fields sliced along time)."""
        return Steps(*[None if a is None else a[start:stop] for a in self])


class GroundTruth(NamedTuple):
    """Ground truth aligned with the steps (NumPy, evaluation and losses only).

    Attributes:
        pose: (T, 3) true pose at the end of each step; rows without truth hold 0.
        pose_mask: (T,) bool, True where ``pose[:, :2]`` is known.
        heading_mask: (T,) bool, True where ``pose[:, 2]`` is known too (GPS has no heading).
        landmarks: (L, 2) true landmark positions, or an empty (0, 2) array.
        landmark_ids: (L,) int ids matching the observations' ``z_id`` (-1 where none).
    """

    pose: np.ndarray
    pose_mask: np.ndarray
    heading_mask: np.ndarray
    landmarks: np.ndarray
    landmark_ids: np.ndarray


@dataclasses.dataclass
class Sequence:
    """A loaded dataset: event stream, initial pose, truth and the loader's report.

    Attributes:
        name: dataset spec, e.g. ``"carpark"``.
        steps: the event stream.
        pose0: (3,) initial pose estimate.
        control: the control convention of ``steps.u``: ``"ackermann"``,
            ``"unicycle"`` or ``"se2"``; the filter's motion model must match.
        truth: ground truth, or None.
        report: loader counts (dropped, kept, ...) - nothing is dropped uncounted.
        reference_landmarks: (K, 2) an external reference map that is not ground
            truth (e.g. a batch smoother's solution), or None.
        reference: a reference aligned with the steps that is not ground truth (e.g.
            Victoria Park's batch maximum a posteriori solution): ``pose`` (T, 3) at the
            end of each step with ``pose_mask`` / ``heading_mask``, ``landmarks`` (K, 2)
            with ``landmark_ids`` (K,) in the observations' ``z_id`` space. For
            evaluation only (``summary.json``'s ``reference_*`` keys): training never
            reads it. None where there is none.
        meta: free-form extra information (vehicle parameters, files read, ...).
    """

    name: str
    steps: Steps
    pose0: np.ndarray
    control: str
    truth: Optional[GroundTruth] = None
    report: dict = dataclasses.field(default_factory=dict)
    reference_landmarks: Optional[np.ndarray] = None
    meta: dict = dataclasses.field(default_factory=dict)
    reference: Optional[GroundTruth] = None


# DataError lives in dslam.errors (the lowest layer); importable from here.


def merge_events(
    odom_t: np.ndarray,
    odom_u: np.ndarray,
    frame_t: np.ndarray,
    frames: Seq[np.ndarray],
    frame_ids: Optional[Seq[np.ndarray]] = None,
    extra_t: Optional[np.ndarray] = None,
    t0: Optional[float] = None,
    max_obs: Optional[int] = None,
    odom_cov: Optional[np.ndarray] = None,
    frame_covs: Optional[Seq[np.ndarray]] = None,
) -> tuple[Steps, dict]:
    """Merge multi-rate sensors into one :class:`Steps` stream.

    Every distinct event time becomes one step; events at the same time share it.
    The control in force over step k is the last odometry sample at or before the
    step's start (zero-order hold); before the first sample it is zero.

    Args:
        odom_t: (No,) odometry times, non-decreasing.
        odom_u: (No, U) odometry controls.
        frame_t: (Nf,) observation frame times.
        frames: Nf arrays (k_i, 2) of (range, bearing) observations.
        frame_ids: Nf int arrays (k_i,) of landmark ids, or None (all unknown).
        extra_t: (Ne,) further event times that need a step (e.g. GPS fixes).
        t0: time of the initial pose; default: the first event time.
        max_obs: M; default the most observations a step gets (frames at one time share
            it), or the largest frame if that is more. More raise.
        odom_cov: (No, U, U) per-sample control covariance, or None.
        frame_covs: Nf arrays (k_i, 2, 2) of per-observation covariances, or None.

    Returns:
        (steps, info) where info maps ``"frame_step"`` (Nf,) and ``"extra_step"``
        (Ne,) to the step index of each frame / extra event.
    """
    odom_t = np.asarray(odom_t, dtype=np.float64)
    odom_u = np.asarray(odom_u, dtype=np.float64)
    frame_t = np.asarray(frame_t, dtype=np.float64)
    extra_t = np.zeros(0) if extra_t is None else np.asarray(extra_t, dtype=np.float64)
    if odom_u.ndim != 2 or odom_u.shape[0] != odom_t.shape[0]:
        raise ValueError(f"odom_u must be (No, U) with No={odom_t.shape[0]}, got {odom_u.shape}")
    if len(frames) != frame_t.shape[0]:
        raise ValueError(f"{len(frames)} frames but {frame_t.shape[0]} frame times")
    for name, arr in (("odom_t", odom_t), ("frame_t", frame_t), ("extra_t", extra_t)):
        bad = np.nonzero(np.diff(arr) < 0)[0]
        if bad.size:
            raise ValueError(f"{name} is not non-decreasing at index {bad[0] + 1}")

    all_t = np.concatenate([odom_t, frame_t, extra_t])
    if all_t.size == 0:
        raise ValueError("no events to merge")
    if t0 is None:
        t0 = float(all_t.min())
    times = np.unique(all_t[all_t > t0])
    T = times.shape[0]
    t_prev = np.concatenate([[t0], times[:-1]])
    # control in force over (t_prev, t]: last odometry with time <= t_prev
    idx = np.searchsorted(odom_t, t_prev, side="right") - 1
    U = odom_u.shape[1]
    u = np.where((idx >= 0)[:, None], odom_u[np.clip(idx, 0, None)], 0.0) if odom_t.size else np.zeros((T, U))
    u_cov = None
    if odom_cov is not None:
        odom_cov = np.asarray(odom_cov, dtype=np.float64)
        u_cov = np.where((idx >= 0)[:, None, None], odom_cov[np.clip(idx, 0, None)], 0.0)

    sizes = [np.asarray(f).reshape(-1, 2).shape[0] for f in frames]
    frame_step = np.searchsorted(times, frame_t)
    after = frame_t > t0
    per_step = (
        np.bincount(frame_step[after], weights=np.asarray(sizes, float)[after], minlength=T)
        if after.any()
        else np.zeros(1)
    )
    M = max([1] + sizes + [int(per_step.max())]) if max_obs is None else int(max_obs)
    if sizes and max(sizes) > M:
        raise ValueError(f"a frame has {max(sizes)} observations, more than max_obs={M}")
    z = np.zeros((T, M, 2))
    z[..., 0] = PAD_RANGE
    z_mask = np.zeros((T, M), dtype=bool)
    z_id = -np.ones((T, M), dtype=np.int32)
    z_cov = None
    if frame_covs is not None:
        z_cov = np.tile(np.eye(2), (T, M, 1, 1))
    fill = np.zeros(T, dtype=np.int64)
    for i, (k, f) in enumerate(zip(frame_step, frames)):
        f = np.asarray(f, dtype=np.float64).reshape(-1, 2)
        if frame_t[i] <= t0 or f.shape[0] == 0:
            continue
        n0 = fill[k]
        n = f.shape[0]
        if n0 + n > M:
            raise ValueError(f"frames at t={frame_t[i]} exceed max_obs={M}")
        z[k, n0 : n0 + n] = f
        z_mask[k, n0 : n0 + n] = True
        if frame_ids is not None:
            z_id[k, n0 : n0 + n] = np.asarray(frame_ids[i], dtype=np.int32)
        if frame_covs is not None:
            z_cov[k, n0 : n0 + n] = np.asarray(frame_covs[i], dtype=np.float64)
        fill[k] += n
    steps = Steps(t=times, dt=times - t_prev, u=u, z=z, z_mask=z_mask, z_id=z_id, u_cov=u_cov, z_cov=z_cov)
    info = {"frame_step": frame_step, "extra_step": np.searchsorted(times, extra_t), "t0": t0}
    return steps, info


def validate_steps(steps: Steps, where: str = "steps") -> None:
    """Raise :class:`DataError` naming the field and step index of any bad value.

    Checks shapes, NaN/inf in every field, negative ``dt`` and empty streams.
    """
    T = steps.dt.shape[0] if steps.dt.ndim == 1 else -1
    if T <= 0:
        raise DataError(f"{where}: the event stream is empty (dt has shape {steps.dt.shape})")
    expect = {"t": (T,), "dt": (T,), "z_mask": (T, steps.z.shape[1]), "z_id": (T, steps.z.shape[1])}
    for name, shape in expect.items():
        if getattr(steps, name).shape != shape:
            raise DataError(f"{where}: field '{name}' has shape {getattr(steps, name).shape}, expected {shape}")
    if steps.u.ndim != 2 or steps.u.shape[0] != T:
        raise DataError(f"{where}: field 'u' has shape {steps.u.shape}, expected (T={T}, U)")
    if steps.z.ndim != 3 or steps.z.shape[0] != T or steps.z.shape[2] != 2:
        raise DataError(f"{where}: field 'z' has shape {steps.z.shape}, expected (T={T}, M, 2)")
    for name in ("t", "dt", "u", "z", "u_cov", "z_cov"):
        a = getattr(steps, name)
        if a is None:
            continue
        a = np.asarray(a)
        bad = ~np.isfinite(a.reshape(T, -1)).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise DataError(f"{where}: field '{name}' has NaN or inf at step {k} (t={steps.t[k]!r}): {a[k].tolist()}")
    neg = np.nonzero(steps.dt < 0)[0]
    if neg.size:
        k = int(neg[0])
        raise DataError(f"{where}: field 'dt' is negative at step {k} ({steps.dt[k]}): timestamps go backwards")


def pad_steps(steps: Steps, length: int) -> Steps:
    """Append no-op steps (dt = 0, empty frames) so that the stream has ``length`` steps."""
    T = steps.num_steps
    if length < T:
        raise ValueError(f"cannot pad {T} steps down to {length}")
    n = length - T
    if n == 0:
        return steps

    def pad(a, fill):
        if a is None:
            return None
        tail = np.broadcast_to(np.asarray(fill, dtype=a.dtype), (n,) + a.shape[1:])
        return np.concatenate([a, tail], axis=0)

    last_t = steps.t[-1] if T else 0.0
    zpad = np.zeros(steps.z.shape[1:])
    zpad[..., 0] = PAD_RANGE
    ucov = None if steps.u_cov is None else np.zeros(steps.u_cov.shape[1:])
    zcov = None if steps.z_cov is None else np.broadcast_to(np.eye(2), steps.z_cov.shape[1:])
    return Steps(
        t=pad(steps.t, last_t),
        dt=pad(steps.dt, 0.0),
        u=pad(steps.u, 0.0),
        z=pad(steps.z, zpad),
        z_mask=pad(steps.z_mask, False),
        z_id=pad(steps.z_id, -1),
        u_cov=pad(steps.u_cov, ucov) if ucov is not None else None,
        z_cov=pad(steps.z_cov, zcov) if zcov is not None else None,
    )


def gate_ranges(steps: Steps, range_min: float, range_max: float) -> tuple[Steps, int]:
    """Drop the observations whose range lies outside ``[range_min, range_max]`` (the
    sensor's usable span, ``sensor.range_min_m`` / ``range_max_m``): their slots become
    padding (masked, range :data:`PAD_RANGE`, bearing 0, id -1, identity covariance).
    Returns ``(steps, number dropped)``; the steps are unchanged (the same object) if
    none is."""
    r = steps.z[..., 0]
    drop = steps.z_mask & ((r < range_min) | (r > range_max))
    n = int(drop.sum())
    if n == 0:
        return steps, 0
    z = steps.z.copy()
    z[drop] = (PAD_RANGE, 0.0)
    z_id = np.where(drop, -1, steps.z_id).astype(steps.z_id.dtype)
    z_cov = None
    if steps.z_cov is not None:
        z_cov = steps.z_cov.copy()
        z_cov[drop] = np.eye(2)
    return steps._replace(z=z, z_mask=steps.z_mask & ~drop, z_id=z_id, z_cov=z_cov), n


def set_max_obs(steps: Steps, max_obs: int, where: str = "steps") -> Steps:
    """The stream with exactly ``max_obs`` observation slots per step (``filter.max_obs``):
    each step's real observations move to the front, in their order, and the rest is
    padding. Raises :class:`DataError` (naming ``where``, the step and its time) if a step
    has more real observations than that."""
    M = int(max_obs)
    counts = steps.z_mask.sum(axis=1)
    if counts.size and counts.max() > M:
        k = int(np.argmax(counts))
        raise DataError(
            f"{where}: step {k} (t = {steps.t[k]:.3f} s) has {int(counts[k])} observations, more than "
            f"filter.max_obs={M}: raise filter.max_obs or leave it null (the largest frame)"
        )
    order = np.argsort(~steps.z_mask, axis=1, kind="stable")  # real observations first, in order
    take = lambda a: np.take_along_axis(a, order.reshape(order.shape + (1,) * (a.ndim - 2)), axis=1)  # noqa: E731
    z, z_mask, z_id = take(steps.z), take(steps.z_mask), take(steps.z_id)
    z_cov = None if steps.z_cov is None else take(steps.z_cov)
    W = z.shape[1]
    if M <= W:
        z, z_mask, z_id = z[:, :M], z_mask[:, :M], z_id[:, :M]
        z_cov = None if z_cov is None else z_cov[:, :M]
    else:
        T, n = z.shape[0], M - W
        zpad = np.zeros((T, n, 2))
        zpad[..., 0] = PAD_RANGE
        z = np.concatenate([z, zpad], axis=1)
        z_mask = np.concatenate([z_mask, np.zeros((T, n), bool)], axis=1)
        z_id = np.concatenate([z_id, -np.ones((T, n), z_id.dtype)], axis=1)
        if z_cov is not None:
            z_cov = np.concatenate([z_cov, np.broadcast_to(np.eye(2), (T, n, 2, 2))], axis=1)
    return steps._replace(z=z, z_mask=z_mask, z_id=z_id, z_cov=z_cov)
