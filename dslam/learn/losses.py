"""Training losses: pure functions of a :class:`~dslam.filter.state.FilterResult` and
ground truth as JAX arrays (:class:`Truth`), differentiable through the filter.

Every term is returned as a ``(sum, count)`` pair so that windows and minibatches
combine exactly (sum the sums and the counts, then divide); :func:`combine` weights
the means with :class:`dslam.config.schema.LossConfig`:

* ``pose``: squared position error ``|p_hat - p|^2`` [m^2] per step with ``pose_mask``;
* ``heading``: squared wrapped heading error [rad^2] per step with ``heading_mask``;
* ``landmark``: squared landmark position error [m^2] per landmark, only where the
  truth has landmarks (``landmark_mask``). Known association: the final map's slot
  with the truth's id (slots with ids not in the truth are ignored). NN association
  (slot ids carry no truth correspondence): every active slot against its nearest
  true landmark, the nearest chosen without gradient (a differentiable distance to a
  discrete match); spurious landmarks are thus pulled toward their nearest beacon;
* ``nll``: Gaussian negative log-likelihood of the true pose under the filter's
  posterior ``N(pose, pose_cov + NLL_JITTER I)``, 3-D (x, y, wrapped heading) where
  ``heading_mask``, else 2-D position, per step with ``pose_mask``;
* ``innovation_nll``: the prediction-error decomposition, ``sum innov_nll`` over the
  updates (``StepOutputs.innov_nll``) per update; needs no ground truth. With
  ``loss.innovation_outlier_nll`` = C0 set, the robust version
  (:func:`robust_innovation_nll`): a contaminated Gaussian, each update's NLL
  ``-log(exp(-innov_nll) + exp(-C0))``, and every observation of a mapped landmark the
  filter did not use (rejected, ambiguous, dropped, deferred) charged C0, per observation.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

from dslam.filter.state import NEW, NONE, UPDATE, FilterResult
from dslam.models.geometry import wrap_angle

LOG_2PI = 1.8378770664093453
#: Added to the posterior covariance in the NLL [m^2, rad^2]: keeps a (near-)singular
#: early-sequence covariance from dominating the loss.
NLL_JITTER = 1e-6
TERMS = ("pose", "heading", "landmark", "nll", "innovation_nll")


class Truth(NamedTuple):
    """Ground truth of one window / sequence as JAX arrays.

    pose (T, 3), pose_mask (T,) bool, heading_mask (T,) bool, landmarks (L, 2),
    landmark_ids (L,) int32, landmark_mask (L,) bool (False for padding), obs_mask (T,) bool:
    the steps whose observations the innovation NLL counts (it needs no truth, so this is the
    part of the stream the loss may read: a validation set's own segment, never a held-out one).
    """

    pose: jnp.ndarray
    pose_mask: jnp.ndarray
    heading_mask: jnp.ndarray
    landmarks: jnp.ndarray
    landmark_ids: jnp.ndarray
    landmark_mask: jnp.ndarray
    obs_mask: jnp.ndarray


def _safe_sum(x, mask):
    return jnp.sum(jnp.where(mask, x, 0.0))


def pose_terms(pose, truth: Truth):
    """``(pose, heading)`` (sum, count) pairs from estimated poses (T, 3)."""
    pm, hm = truth.pose_mask, truth.pose_mask & truth.heading_mask
    e = pose[:, :2] - truth.pose[:, :2]
    eh = wrap_angle(pose[:, 2] - truth.pose[:, 2])
    pos = (_safe_sum(jnp.sum(e**2, axis=1), pm), jnp.sum(pm).astype(pose.dtype))
    head = (_safe_sum(eh**2, hm), jnp.sum(hm).astype(pose.dtype))
    return pos, head


def landmark_term(final, truth: Truth, mode: str):
    """Squared landmark error (sum, count) of the final map (see the module docstring)."""
    N = final.active.shape[0]
    lms = final.mean[3:].reshape(N, 2)
    dtype = lms.dtype
    if truth.landmarks.shape[0] == 0:
        z = jnp.zeros((), dtype)
        return z, z
    if mode == "known":
        match = final.active[None, :] & (final.ids[None, :] == truth.landmark_ids[:, None])  # (L, N)
        found = jnp.any(match, axis=1) & truth.landmark_mask
        j = jnp.argmax(match, axis=1)
        err = jnp.sum((lms[j] - truth.landmarks) ** 2, axis=1)
        return _safe_sum(err, found), jnp.sum(found).astype(dtype)
    d2 = jnp.sum((lms[:, None, :] - truth.landmarks[None, :, :]) ** 2, axis=2)  # (N, L)
    d2m = jnp.where(truth.landmark_mask[None, :], d2, jnp.inf)
    k = jnp.argmin(lax.stop_gradient(d2m), axis=1)
    err = jnp.take_along_axis(d2, k[:, None], axis=1)[:, 0]
    use = final.active & jnp.any(truth.landmark_mask)
    return _safe_sum(err, use), jnp.sum(use).astype(dtype)


def _whiten(e, P) -> tuple:
    """``(y, log_d)`` for e (..., k), P (..., k, k), small k: lists of k arrays (...,) with
    ``L y = e`` and ``log_d[j] = log L_jj^2``, L the Cholesky factor of P. The leading m
    entries of both lists are those of the leading m x m block of P (:func:`_nll_of`).

    The factor and the forward substitution are written out entry by entry (elementwise
    array operations over the batch), not ``jnp.linalg.cholesky`` / ``solve_triangular``:
    those are LAPACK calls that split a batch over XLA's CPU thread pool and wait for it,
    and two of them running side by side have deadlocked that pool (README, Known
    problems). Same algorithm, so the same numbers to rounding (tests/learn/test_learn_losses.py)."""
    k = e.shape[-1]
    if k > 4:
        raise ValueError(f"_whiten: written out for k <= 4, got k = {k}")
    L = [[None] * k for _ in range(k)]
    y, log_d = [], []
    for j in range(k):
        d = P[..., j, j] - sum(L[j][m] ** 2 for m in range(j))
        L[j][j] = jnp.sqrt(d)
        log_d.append(jnp.log(d))
        for i in range(j + 1, k):
            L[i][j] = (P[..., i, j] - sum(L[i][m] * L[j][m] for m in range(j))) / L[j][j]
        y.append((e[..., j] - sum(L[j][m] * y[m] for m in range(j))) / L[j][j])
    return y, log_d


def _nll_of(y, log_d, m: int):
    """Gaussian NLL of the first ``m`` components from :func:`_whiten`'s output."""
    return 0.5 * (sum(v**2 for v in y[:m]) + sum(log_d[:m]) + m * LOG_2PI)


def _gauss_nll(e, P):
    """0.5 (e^T P^-1 e + log det P + k log 2 pi) for e (..., k), P (..., k, k), small k."""
    y, log_d = _whiten(e, P)
    return _nll_of(y, log_d, e.shape[-1])


def pose_nll_term(pose, pose_cov, truth: Truth):
    """NLL of the true pose under the posterior (sum, count); 3-D with heading, else 2-D."""
    dtype = pose.dtype
    pm = truth.pose_mask
    hm = pm & truth.heading_mask
    e = jnp.concatenate([truth.pose[:, :2] - pose[:, :2], wrap_angle(truth.pose[:, 2] - pose[:, 2])[:, None]], axis=1)
    eye3 = jnp.eye(3, dtype=dtype)
    P = pose_cov + NLL_JITTER * eye3
    # masked rows: a harmless stand-in, so no NaN reaches the gradient through where()
    P = jnp.where(pm[:, None, None], P, eye3)
    e = jnp.where(pm[:, None], e, 0.0)
    e = e.at[:, 2].set(jnp.where(hm, e[:, 2], 0.0))  # no heading truth: a harmless stand-in
    y, log_d = _whiten(e, P)  # one factorisation for the 3-D and 2-D NLL
    nll = jnp.where(hm, _nll_of(y, log_d, 3), _nll_of(y, log_d, 2))
    return _safe_sum(nll, pm), jnp.sum(pm).astype(dtype)


def robust_innovation_nll(decision, innov_nll, obs_mask, outlier_nll: float):
    """Contaminated-Gaussian innovation NLL (sum, count) over the steps of ``obs_mask``.

    decision, innov_nll: (T, M) (``StepOutputs``); obs_mask (T,) bool; ``outlier_nll`` C0 > 0
    the NLL of an outlier (``-log(eps / A)``: a mass ``eps`` spread uniformly over a measurement
    space of volume ``A``). An update costs ``-log(exp(-innov_nll) + exp(-C0))`` (the NLL under
    the Gaussian plus the outlier density, a smooth minimum of the two); an observation of a
    mapped landmark that was not used (any decision but UPDATE, NEW and NONE) costs C0; the
    count is both. Works on NumPy and JAX arrays; differentiable."""
    dt = innov_nll.dtype
    counted = (decision != NONE) & (decision != NEW) & obs_mask[:, None]
    upd = (decision == UPDATE) & counted
    c0 = jnp.asarray(outlier_nll, dt)
    cost = -jnp.logaddexp(-jnp.where(upd, innov_nll, 0.0), -c0)
    return jnp.sum(jnp.where(upd, cost, jnp.where(counted, c0, 0.0))), jnp.sum(counted).astype(dt)


def innovation_nll_term(out, truth: Truth, outlier_nll=None):
    """Innovation NLL summed over the updates at the steps of ``truth.obs_mask`` (sum, count);
    with ``outlier_nll`` (C0) the robust version, :func:`robust_innovation_nll`."""
    if outlier_nll is not None:
        return robust_innovation_nll(out.decision, out.innov_nll, truth.obs_mask, outlier_nll)
    upd = (out.decision == UPDATE) & truth.obs_mask[:, None]
    return jnp.sum(jnp.where(upd, out.innov_nll, 0.0)), jnp.sum(upd).astype(out.innov_nll.dtype)


def loss_terms(result: FilterResult, truth: Truth, mode: str = "known", terms=TERMS, outlier_nll=None) -> dict:
    """The requested terms (default all, see :data:`TERMS`) as (sum, count) pairs;
    ``outlier_nll``: ``loss.innovation_outlier_nll`` (None: the plain innovation NLL)."""
    out = result.out
    fns = {
        "landmark": lambda: landmark_term(result.final, truth, mode),
        "nll": lambda: pose_nll_term(out.pose, out.pose_cov, truth),
        "innovation_nll": lambda: innovation_nll_term(out, truth, outlier_nll),
    }
    res = {}
    if "pose" in terms or "heading" in terms:
        pos, head = pose_terms(out.pose, truth)
        res.update(pose=pos, heading=head)
    for k in terms:
        if k in fns:
            res[k] = fns[k]()
    return {k: res[k] for k in terms}


def active_terms(loss_cfg) -> tuple:
    """The terms with a non-zero weight (at least ``pose``, so a loss always exists)."""
    t = tuple(k for k in TERMS if float(getattr(loss_cfg, k)) != 0.0)
    return t or ("pose",)


def sum_terms(terms: dict, axis=0) -> dict:
    """Sum batched (sum, count) pairs over ``axis``."""
    return {k: (jnp.sum(s, axis=axis), jnp.sum(c, axis=axis)) for k, (s, c) in terms.items()}


def means(terms: dict) -> dict:
    """{name: sum / max(count, 1)}."""
    return {k: s / jnp.maximum(c, 1.0) for k, (s, c) in terms.items()}


def weights(loss_cfg) -> dict:
    return {k: float(getattr(loss_cfg, k)) for k in TERMS}


def combine(terms: dict, loss_cfg) -> tuple:
    """(weighted total, {name: mean}) from (sum, count) pairs; zero-weight terms add nothing."""
    m = means(terms)
    w = weights(loss_cfg)
    total = sum(w[k] * m[k] for k in TERMS if w[k] != 0.0 and k in m)
    if not isinstance(total, jnp.ndarray):
        total = jnp.zeros((), next(iter(m.values())).dtype)
    return total, m


def total_loss(result: FilterResult, truth: Truth, loss_cfg, mode: str = "known"):
    """Weighted loss of one run: ``combine(loss_terms(...))[0]``."""
    return combine(loss_terms(result, truth, mode, outlier_nll=loss_cfg.innovation_outlier_nll), loss_cfg)[0]
