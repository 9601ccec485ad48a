"""The pure, jit-compiled functions of training: one optimiser step and the loss of a forward run.

One optimiser step = one minibatch of windows (:mod:`dslam.learn.windows`) run through
``run_filter(..., chunk=...)`` under ``jax.vmap``, ``eqx.filter_value_and_grad`` of the
weighted loss (:mod:`dslam.learn.losses`), the update of :mod:`dslam.learn.optim` times the
learning rate, all in ONE ``eqx.filter_jit`` function (:func:`train_step`). With
``train.carry_state`` the filter state (and the correction's aux) flows from each window into
the next one of the same sequence under ``stop_gradient`` (truncated back-propagation through
time); otherwise every window restarts at the reference pose with an empty map.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import optax

from dslam.config import LossConfig
from dslam.filter.scan import run_filter
from dslam.filter.state import init_state
from dslam.learn.losses import combine, loss_terms, sum_terms
from dslam.learn.optim import make_optimizer


@dataclasses.dataclass(frozen=True)
class StepSettings:
    """Static (hashable) settings of the jitted step."""

    loss: LossConfig
    clip_norm: float
    chunk: Optional[int]
    mode: str
    terms: tuple  # loss terms with a non-zero weight


def _where_tree(c, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)


def window_terms(model, steps, truth, pose0, state0, aux0, reinit, chunk, mode, terms, outlier_nll=None):
    """Loss terms of one window: re-initialised at ``pose0`` (empty map) if ``reinit``,
    else continuing from ``(state0, aux0)`` (under stop_gradient)."""
    dtype = model.noise.log_init_std.dtype
    fresh = init_state(pose0, model.noise.init_cov(), model.capacity, dtype, model.fej)
    s0 = _where_tree(reinit, fresh, jax.lax.stop_gradient(state0))
    a0 = _where_tree(reinit, model.init_aux(dtype), jax.lax.stop_gradient(aux0))
    res = run_filter(model, steps, pose0, state0=s0, chunk=chunk, aux0=a0)
    return loss_terms(res, truth, mode, terms, outlier_nll), (res.final, res.aux)


def batch_loss(trainable, static, batch, carry, settings: StepSettings):
    model = eqx.combine(trainable, static)
    steps, truth, pose0, reinit = batch
    state0, aux0 = carry
    fn = lambda st, tr, p0, s0, a0, ri: window_terms(
        model,
        st,
        tr,
        p0,
        s0,
        a0,
        ri,  # noqa: E731
        settings.chunk,
        settings.mode,
        settings.terms,
        settings.loss.innovation_outlier_nll,
    )
    args = (steps, truth, pose0, state0, aux0, reinit)
    if pose0.shape[0] == 1:  # one lane: no vmap (same numbers, a smaller program to compile)
        sq = lambda t: jax.tree_util.tree_map(lambda a: a[0], t)  # noqa: E731
        terms, finals = fn(*[sq(a) for a in args])
        finals = jax.tree_util.tree_map(lambda a: a[None], finals)
    else:
        terms, finals = jax.vmap(fn)(*args)
        terms = sum_terms(terms)
    total, parts = combine(terms, settings.loss)
    return total, (terms, parts, finals)


def _all_finite(tree):
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree) if eqx.is_inexact_array(x)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


@eqx.filter_jit
def train_step(trainable, static, opt_state, batch, carry, lr, settings: StepSettings):
    """One optimiser step on one minibatch with learning rate ``lr`` (a scalar array).
    Returns (trainable', opt_state', loss, term sums/counts, term means, final
    (state, aux) per lane, gradient norm, state finite)."""
    (loss, (terms, parts, finals)), grads = eqx.filter_value_and_grad(batch_loss, has_aux=True)(
        trainable, static, batch, carry, settings
    )
    opt = make_optimizer(settings.clip_norm)
    updates, opt_state = opt.update(grads, opt_state, trainable)
    updates = jax.tree_util.tree_map(lambda u: -lr * u, updates)
    new = eqx.apply_updates(trainable, updates)
    gnorm = optax.tree.norm(eqx.filter(grads, eqx.is_inexact_array))  # the global norm clip_by_global_norm clips
    ok = _all_finite(finals[0].mean) & _all_finite(finals[0].cov)
    return new, opt_state, loss, terms, parts, jax.lax.stop_gradient(finals), gnorm, ok


def _psd(covs):
    """Scalar bool: every (..., n, n) covariance in ``covs`` has no negative variance and no eigenvalue
    below ``-sqrt(eps) * max|eigenvalue|`` (as :mod:`dslam.pipeline.health` checks a run)."""
    covs = jax.lax.stop_gradient(covs)
    tol = jnp.sqrt(jnp.finfo(covs.dtype).eps)
    ev = jnp.linalg.eigvalsh(0.5 * (covs + jnp.swapaxes(covs, -1, -2)))
    diag = jnp.diagonal(covs, axis1=-2, axis2=-1)
    return jnp.all(diag >= 0) & jnp.all(ev.min(-1) >= -tol * jnp.abs(ev).max(-1))


@eqx.filter_jit
def eval_terms(model, steps, truth, pose0, mode: str, terms: tuple, outlier_nll=None):
    """Forward run of a whole sequence: (loss terms, all poses finite and pose covariances
    positive semi-definite); ``outlier_nll``: ``loss.innovation_outlier_nll``."""
    res = run_filter(model, steps, pose0)
    return (
        loss_terms(res, truth, mode, terms, outlier_nll),
        _all_finite(res.out.pose) & _all_finite(res.out.pose_cov) & _psd(res.out.pose_cov),
    )


@eqx.filter_jit
def val_window_terms(model, batch, carry, settings: StepSettings):
    """Loss-term sums / counts of one batch of re-initialised validation windows, and
    whether every final state is finite."""
    trainable, static = eqx.partition(model, eqx.is_inexact_array)
    _, (terms, _, finals) = batch_loss(trainable, static, batch, carry, settings)
    return terms, _all_finite(finals[0].mean) & _all_finite(finals[0].cov) & _psd(finals[0].cov[..., :3, :3])
