"""Train the filter's parameters through the filter (``dslam train``, ``dslam eval``).

The code is in one module per job; every name stays importable from here:

* :mod:`dslam.learn.setup`: data, splits, the initial model, windows, validation sets
  (:func:`prepare` -> :class:`Setup`);
* :mod:`dslam.learn.optim`: what is trained (:func:`trainable_spec`), the learning-rate
  schedule, the optimiser, the parameter average;
* :mod:`dslam.learn.step`: the pure jit-compiled step (:func:`train_step`) and the loss of a
  forward run;
* :mod:`dslam.learn.loop`: the loop (:func:`train`), validation, early stopping, checkpoints
  and the run's files;
* :mod:`dslam.learn.evaluation`: a trained model from a checkpoint (:func:`eval_model`) and
  ``dslam eval`` (:func:`evaluate`).

Monkeypatching a name here does not reach the module that uses it: patch it there
(e.g. ``dslam.learn.step.train_step`` as the loop calls it is ``dslam.learn.loop.train_step``).
"""

from __future__ import annotations

from dslam.learn.checkpoint import optimiser_skeleton
from dslam.learn.correction import input_scales, key_values, learned_values, make_correction
from dslam.learn.evaluation import DATA_READING, FILTER_VARIANT, STRUCTURAL, eval_model, evaluate
from dslam.learn.losses import Truth, active_terms, combine, loss_terms, sum_terms
from dslam.learn.loop import RESUME_FREE, TrainingError, config_diff, plot_curve, train, validate, write_log
from dslam.learn.optim import FREEZE_GROUPS, ema_update, lr_schedule, make_optimizer, trainable_spec
from dslam.learn.setup import (
    Setup,
    ValSet,
    ValWindows,
    freeze_association,
    load_spec,
    make_batch,
    prepare,
    reference_poses,
    split_points,
    stream_for_filter,
    to_jax_steps,
    to_jax_truth,
    train_specs,
    zero_carry,
)
from dslam.learn.step import StepSettings, batch_loss, eval_terms, train_step, val_window_terms, window_terms
from dslam.learn.windows import (
    WindowSet,
    auto_chunk,
    batch_size_of,
    epoch_plan,
    gather,
    group_windows,
    make_windows,
    truth_arrays,
)

__all__ = [
    "DATA_READING",
    "FILTER_VARIANT",
    "FREEZE_GROUPS",
    "RESUME_FREE",
    "STRUCTURAL",
    "Setup",
    "StepSettings",
    "TrainingError",
    "Truth",
    "ValSet",
    "ValWindows",
    "WindowSet",
    "active_terms",
    "auto_chunk",
    "batch_loss",
    "batch_size_of",
    "combine",
    "config_diff",
    "ema_update",
    "epoch_plan",
    "eval_model",
    "eval_terms",
    "evaluate",
    "freeze_association",
    "gather",
    "group_windows",
    "input_scales",
    "key_values",
    "learned_values",
    "load_spec",
    "loss_terms",
    "lr_schedule",
    "make_batch",
    "make_correction",
    "make_optimizer",
    "make_windows",
    "optimiser_skeleton",
    "plot_curve",
    "prepare",
    "reference_poses",
    "split_points",
    "stream_for_filter",
    "sum_terms",
    "train",
    "train_specs",
    "train_step",
    "trainable_spec",
    "truth_arrays",
    "to_jax_steps",
    "to_jax_truth",
    "val_window_terms",
    "validate",
    "window_terms",
    "write_log",
    "zero_carry",
]

# the private helpers that tests and scripts import from here
from dslam.learn.loop import _finish, _fmt_values, _header  # noqa: E402,F401
from dslam.learn.setup import _val_set, _val_windows, _zero_carry_b  # noqa: E402,F401
from dslam.learn.step import _all_finite, _where_tree  # noqa: E402,F401
