"""The optimiser of ``dslam train``: what is trained, the learning-rate schedule, the update.

What is trained: the noise parameters (``net.learn_noise``) and every array of the
:class:`~dslam.learn.correction.Correction` (``net.motion / lag / measurement / hetero``),
less the ``train.freeze`` groups; the association gates and all static structure are not.
The trainable part is split off with ``eqx.partition`` and the boolean filter spec of
:func:`trainable_spec`. The update is ``optax.clip_by_global_norm`` then Adam's scaling,
times the learning rate of :func:`lr_schedule` (evaluated on the host per step and passed
to the compiled step as a scalar, so that the step does not depend on the schedule).
"""

from __future__ import annotations

import math
from typing import Callable

import equinox as eqx
import jax
import optax

from dslam.models.base import has_correction


#: ``train.freeze`` groups -> the Correction fields they hold (``noise`` is the model's noise).
FREEZE_GROUPS = {
    "motion": ("u_gain", "u_offset", "u_net", "log_tau"),
    "measurement": ("z_gain", "z_offset", "z_net", "z_rb"),
    "hetero": ("q_net", "r_net"),
}


def trainable_spec(model, learn_noise: bool, freeze=()):
    """Boolean filter spec: the noise arrays (if ``learn_noise`` and not frozen) and the
    correction's arrays, less the ``freeze`` groups (see :data:`FREEZE_GROUPS`)."""
    spec = jax.tree_util.tree_map(lambda _: False, model)
    if learn_noise and "noise" not in freeze:
        spec = eqx.tree_at(lambda m: m.noise, spec, jax.tree_util.tree_map(eqx.is_inexact_array, model.noise))
    c = model.correction
    if has_correction(model):
        cs = jax.tree_util.tree_map(eqx.is_inexact_array, c)
        for g in freeze:
            for name in FREEZE_GROUPS.get(g, ()):
                if getattr(c, name) is not None:
                    cs = eqx.tree_at(
                        lambda x: getattr(x, name), cs, jax.tree_util.tree_map(lambda _: False, getattr(c, name))
                    )
        spec = eqx.tree_at(lambda m: m.correction, spec, cs)
    return spec


def lr_schedule(tc, total_steps: int) -> Callable:
    """Learning rate (a float) per optimiser step: linear warmup over ``warmup_steps``, then
    constant, cosine (to ``lr * lr_decay``) or exponential (``lr * lr_decay ** frac``)
    over the remaining steps of the whole run.

    Kept in float64 Python rather than built from ``optax`` schedules: the same curves built from
    ``optax.linear_schedule`` / ``cosine_decay_schedule`` / ``exponential_decay`` differ from these
    values in the last bit at 372 of 5526 steps checked (float64 rounding of other formulas), which
    would change the numbers of every committed checkpoint. The clipping and the global norm are
    optax's (``clip_by_global_norm``, ``optax.tree.norm``)."""
    lr, warm, d = float(tc.lr), int(tc.warmup_steps), float(tc.lr_decay)
    span = max(int(total_steps) - warm, 1)
    kind = tc.lr_schedule

    def schedule(count) -> float:
        c = float(count)
        w = min(1.0, (c + 1.0) / warm) if warm > 0 else 1.0
        frac = min(max((c - warm) / span, 0.0), 1.0)
        if kind == "constant":
            f = 1.0
        elif kind == "cosine":
            f = d + (1.0 - d) * 0.5 * (1.0 + math.cos(math.pi * frac))
        elif kind == "exponential":
            f = d**frac
        else:
            raise ValueError(f"train.lr_schedule: unknown schedule {kind!r}")
        return lr * w * f

    return schedule


def make_optimizer(clip_norm: float) -> optax.GradientTransformation:
    """clip_by_global_norm + Adam's scaling; the learning rate (:func:`lr_schedule`,
    evaluated on the host per step) multiplies the result in :func:`train_step`, so
    the compiled step does not depend on the schedule or the number of epochs."""
    return optax.chain(optax.clip_by_global_norm(float(clip_norm)), optax.scale_by_adam())


@eqx.filter_jit
def ema_update(ema, params, decay):
    """``decay * ema + (1 - decay) * params`` leaf by leaf (the trainable pytrees; ``decay`` a scalar)."""
    return jax.tree_util.tree_map(lambda e, p: decay * e + (1 - decay) * p, ema, params)
