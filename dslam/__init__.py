"""dslam: differentiable EKF-SLAM in JAX.

The public API (``dslam.<name>``; each is also importable from the module that defines it):

* configs: :func:`load_config` -> :class:`Config` (frozen dataclasses; bad input raises
  :class:`ConfigError`);
* data: :func:`load_data` (the simulator or a dataset, by ``data.spec``) -> :class:`Sequence`
  of NumPy arrays (:class:`DataError` for a dataset that cannot be used);
* model: :func:`build_model` -> :class:`SlamModel` (noise parameters, motion and measurement
  models, association; a pytree to ``jax.grad`` / ``jax.vmap`` over); the plug-in interfaces
  :class:`AbstractMotionModel`, :class:`AbstractMeasurementModel`, :class:`AbstractCorrection`;
* filter: :func:`prepare_stream` puts a stream on the device, :func:`run_filter` runs the
  filter over it (one ``lax.scan``; jit / vmap / grad compatible) -> :class:`FilterResult`
  (association decisions: :class:`Decision`);
  :func:`execute` compiles and runs the filter of a config, :func:`run_config` is ``dslam run``;
* learning: :func:`train` (``dslam train``), :func:`eval_model` / :func:`evaluate` (``dslam eval``);
* evaluation: :func:`summarize` (``summary.json``'s numbers) and :mod:`metrics` (ATE, RPE,
  landmark errors, NEES).

Layers (lowest first; a module imports only its own layer or lower ones, checked by
``tests/test_layers.py``): ``io`` (io, errors, device) -> ``config`` -> ``models`` ->
``filter`` -> ``reference`` -> ``data`` -> ``metrics`` -> ``pipeline`` -> ``learn`` ->
``experiments`` -> ``cli``; this package entry sits above them all.

Importing dslam switches on JAX's float64 mode (:func:`dslam.device.enable_x64`, the one
place that does): float64 configs need it, float32 configs cast explicitly.
"""

from dslam.device import enable_x64 as _enable_x64

_enable_x64()

from dslam import metrics  # noqa: E402
from dslam.config import Config, ConfigError, load_config  # noqa: E402
from dslam.data.stream import DataError, Sequence, Steps  # noqa: E402
from dslam.device import to_device  # noqa: E402
from dslam.experiments.run import run_config  # noqa: E402
from dslam.filter.build import build_model  # noqa: E402
from dslam.filter.model import SlamModel  # noqa: E402
from dslam.filter.scan import run_filter  # noqa: E402
from dslam.filter.state import Decision, FilterResult  # noqa: E402
from dslam.learn.evaluation import eval_model, evaluate  # noqa: E402
from dslam.learn.loop import train  # noqa: E402
from dslam.models.base import (  # noqa: E402
    AbstractCorrection,
    AbstractMeasurementModel,
    AbstractMotionModel,
    NoCorrection,
)
from dslam.models.noise import NoiseParams  # noqa: E402
from dslam.pipeline.execute import execute, prepare_stream  # noqa: E402
from dslam.pipeline.load import load_data  # noqa: E402
from dslam.pipeline.summary import summarize  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "__version__",
    # configs
    "Config",
    "ConfigError",
    "load_config",
    # data
    "DataError",
    "Sequence",
    "Steps",
    "load_data",
    # the model and its plug-in interfaces
    "AbstractCorrection",
    "AbstractMeasurementModel",
    "AbstractMotionModel",
    "NoCorrection",
    "NoiseParams",
    "SlamModel",
    "build_model",
    # the filter
    "Decision",
    "FilterResult",
    "execute",
    "prepare_stream",
    "run_config",
    "run_filter",
    "to_device",
    # learning
    "eval_model",
    "evaluate",
    "train",
    # evaluation
    "metrics",
    "summarize",
]
