"""vmap-batched evaluation of many numeric parameter sets of one filter structure.

A sweep over noise standard deviations and association gates does not change
the filter's structure (motion/measurement models, association mode, capacity,
dtype): only the array leaves of :class:`dslam.filter.model.SlamModel`
(``noise``: :class:`NoiseParams`, ``gates``: (3,)) differ. :class:`BatchEvaluator`
stacks those leaves along a new axis 0 and runs ::

    jax.vmap(lambda params: run_filter(eqx.combine(params, static), steps, pose0))

as ONE jit-compiled call per chunk of points, with the static part shared. The
batch axis is sharded over all visible JAX devices (a 1-D ``Mesh`` named
``"batch"``, ``NamedSharding``, ``shard_map`` so that every device runs the
vmapped scan on its own slice with no communication); the batch is padded to a
multiple of the device count (and to the evaluator's fixed batch size, so one
compile serves every chunk). Several processes (``jax.distributed``) share one
global mesh in the same way: see ``docs/sweeps.md``.

Only what :func:`dslam.experiments.run.summarize` needs comes back to the host:
the per-step ``pose``, ``pose_cov``, ``nis``, ``decision``, ``iterated``, ``recovered``
(with ``recover.enable``) and the final :class:`SlamState` (see :data:`SUMMARY_OUTPUTS`); :meth:`BatchOutputs.result`
turns row ``i`` into a :class:`FilterResult` for ``summarize``.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Optional, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from dslam.filter.model import SlamModel
from dslam.filter.scan import run_filter
from dslam.filter.state import FilterResult, SlamState, StepOutputs
from dslam.pipeline.execute import prepare_stream

#: Config keys whose values only change the SlamModel's array leaves (batchable).
NUMERIC_KEYS = frozenset(
    {
        "noise.control_std",
        "noise.pose_std",
        "noise.range_std_m",
        "noise.bearing_std_deg",
        "noise.init_std",
        "assoc.gate",
        "assoc.new_gate",
        "assoc.outlier_gate",
    }
)

#: Per-step outputs brought back to the host (``summarize`` needs these and the final state).
SUMMARY_OUTPUTS = ("pose", "pose_cov", "nis", "decision", "iterated", "recovered")

BATCH_AXIS = "batch"

#: XLA:CPU flag that turns off the experimental YNNPACK fusions. Measured on jaxlib 0.10.2
#: (2-core CPU, car park, float64): the vmap-batched filter runs ~2.5x faster and
#: compiles in about half the time; the single run is unaffected.
CPU_TUNING_FLAG = "--xla_cpu_experimental_ynn_fusion_type="
#: jaxlib versions on which the flag was checked to exist (XLA aborts on unknown flags).
CPU_TUNING_JAXLIB = ("0.10.",)


def xla_cpu_tuning(environ=None) -> Optional[str]:
    """Add :data:`CPU_TUNING_FLAG` to ``XLA_FLAGS`` (call before JAX starts its backend).

    Skipped (returns None) when ``DSLAM_XLA_TUNING=0``, when JAX's backend is already
    initialised (too late), when ``XLA_FLAGS`` already sets a YNN fusion type, or when the
    installed jaxlib is not one the flag was checked on. Results are unchanged (checked
    bitwise on the sim sweep); only speed and compile time differ.
    Returns the flag when added.
    """
    env = os.environ if environ is None else environ
    if env.get("DSLAM_XLA_TUNING", "1").strip() == "0":
        return None
    if environ is None:
        try:
            from jax._src import xla_bridge

            if xla_bridge.backends_are_initialized():
                return None  # too late to take effect
        except (ImportError, AttributeError):
            pass
    flags = env.get("XLA_FLAGS", "")
    if "ynn_fusion_type" in flags:
        return None
    try:
        from importlib.metadata import version

        jaxlib = version("jaxlib")
    except Exception:  # noqa: BLE001 - no metadata: do not guess
        return None
    if not jaxlib.startswith(CPU_TUNING_JAXLIB):
        return None
    env["XLA_FLAGS"] = f"{flags} {CPU_TUNING_FLAG}".strip()
    return CPU_TUNING_FLAG


def is_numeric_key(path: str) -> bool:
    """True if the dotted config key (no ``[i]``) only changes the model's array leaves."""
    return path in NUMERIC_KEYS


def split_model(model: SlamModel):
    """(array leaves, static rest) of a model (``eqx.partition(model, eqx.is_array)``)."""
    return eqx.partition(model, eqx.is_array)


def structure_of(model: SlamModel):
    """Hashable description of everything that must be shared inside one batch:
    the static part's tree (static fields compare by value) and the leaves' shapes/dtypes."""
    params, static = split_model(model)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    return (jax.tree_util.tree_structure(static), treedef, tuple((tuple(x.shape), str(x.dtype)) for x in leaves))


def stack_params(models: Sequence[SlamModel]):
    """(stacked array leaves with a new axis 0, shared static part) of models of one structure.

    Raises ValueError naming the first model whose structure differs from the first.
    """
    if not models:
        raise ValueError("stack_params: no models")
    ref = structure_of(models[0])
    for i, m in enumerate(models[1:], 1):
        if structure_of(m) != ref:
            raise ValueError(
                f"stack_params: model {i} differs in structure (static fields, leaf shapes or "
                f"dtypes) from model 0; only numeric parameters may differ inside a batch"
            )
    params = [split_model(m)[0] for m in models]
    static = split_model(models[0])[1]
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *params)
    return stacked, static


def stack_models(models: Sequence[SlamModel]) -> SlamModel:
    """One SlamModel whose array leaves carry a leading batch axis."""
    stacked, static = stack_params(models)
    return eqx.combine(jax.tree_util.tree_map(jnp.asarray, stacked), static)


@dataclass
class BatchOutputs:
    """Host (NumPy) outputs of one batched call, ``n`` real rows (padding removed).

    ``out``: dict name -> (n, T, ...) per-step outputs (:data:`SUMMARY_OUTPUTS`);
    ``final``: SlamState of (n, ...) arrays.
    """

    out: dict
    final: SlamState
    n: int

    def result(self, i: int) -> FilterResult:
        """Row ``i`` as a FilterResult (StepOutputs fields not brought back are None)."""
        fields = {k: (self.out[k][i] if k in self.out else None) for k in StepOutputs._fields}
        final = SlamState(*(a[i] for a in self.final))
        return FilterResult(final, StepOutputs(**fields), ())

    def finite(self, i: int) -> Optional[int]:
        """None if row ``i``'s poses and pose covariances are finite, else the first bad step."""
        pose = self.out["pose"][i]
        ok = np.isfinite(pose).all(1)
        if "pose_cov" in self.out:
            ok &= np.isfinite(self.out["pose_cov"][i].reshape(pose.shape[0], -1)).all(1)
        return None if ok.all() else int(np.argmax(~ok))


def device_stream(steps, dtype, use_stream_cov: bool = True, whole_frames: bool = False):
    """NumPy :class:`Steps` -> what ``run_filter`` scans, exactly as ``dslam run`` prepares it
    (:func:`dslam.pipeline.execute.prepare_stream`, grouped layout); ``whole_frames``: every
    frame in one group, as ``assoc.mode: jcbb`` needs (``dslam run`` sets it for jcbb too)."""
    return prepare_stream(steps, dtype, use_stream_cov, grouped=True, whole_frames=whole_frames)


def batch_mesh(devices=None) -> Mesh:
    """1-D mesh named ``"batch"`` over ``devices`` (default: every device, all processes)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices, dtype=object), (BATCH_AXIS,))


def round_up(n: int, k: int) -> int:
    return -(-int(n) // int(k)) * int(k)


class BatchEvaluator:
    """Compiled ``vmap(run_filter)`` over a fixed-size batch of parameter sets.

    Args:
        template: a SlamModel of the structure every batch element shares.
        steps: a :class:`dslam.data.stream.Steps` of JAX arrays (shared, replicated).
        pose0: (3,) initial pose (shared).
        batch_size: points per call; rounded up to a multiple of the device count.
            Calls with fewer models are padded (the last model repeated) and the
            padding is dropped from the outputs.
        devices: the devices of the batch mesh (default ``jax.devices()``: all
            devices of all processes).
        outputs: per-step output fields to bring back (default :data:`SUMMARY_OUTPUTS`).

    ``evaluator(models) -> BatchOutputs``; ``evaluator.compile_s`` is the compile time
    (compiled lazily on the first call, or with :meth:`compile`).
    """

    def __init__(
        self, template: SlamModel, steps, pose0, batch_size: int, devices=None, outputs: Sequence[str] = SUMMARY_OUTPUTS
    ):
        self.mesh = batch_mesh(devices)
        self.num_devices = int(self.mesh.devices.size)
        self.batch_size = round_up(max(1, int(batch_size)), self.num_devices)
        self.outputs = tuple(outputs)
        unknown = [k for k in self.outputs if k not in StepOutputs._fields]
        if unknown:
            raise ValueError(f"BatchEvaluator: unknown output fields {unknown}; choose from {StepOutputs._fields}")
        self.template = template
        self.structure = structure_of(template)
        _, self.static = split_model(template)
        self.steps, self.pose0 = steps, pose0
        self.compile_s: Optional[float] = None
        self._compiled = None
        self.calls = 0
        self.evaluated = 0

        static, fields = self.static, self.outputs

        def one(params, steps, pose0):
            res = run_filter(eqx.combine(params, static), steps, pose0)
            # a field the filter does not give (``recovered`` without recover.enable) stays None
            return {k: getattr(res.out, k) for k in fields if getattr(res.out, k) is not None}, res.final

        batched = jax.vmap(one, in_axes=(0, None, None))
        if self.num_devices > 1:
            batched = jax.shard_map(
                batched, mesh=self.mesh, in_specs=(P(BATCH_AXIS), P(), P()), out_specs=P(BATCH_AXIS), check_vma=False
            )
        self._batch_sharding = NamedSharding(self.mesh, P(BATCH_AXIS))
        self._replicated = NamedSharding(self.mesh, P())
        self._fn = jax.jit(
            batched,
            in_shardings=(self._batch_sharding, self._replicated, self._replicated),
            out_shardings=self._batch_sharding,
        )

    # ------------------------------------------------------------------ placement

    def _global(self, host: np.ndarray, sharding: NamedSharding):
        """A global jax.Array from a host array every process holds in full."""
        if jax.process_count() == 1:
            return jax.device_put(host, sharding)
        return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])

    def _place(self, stacked_params):
        params = jax.tree_util.tree_map(lambda a: self._global(np.asarray(a), self._batch_sharding), stacked_params)
        rep = lambda a: self._global(np.asarray(a), self._replicated)  # noqa: E731
        return params, jax.tree_util.tree_map(rep, self.steps), rep(self.pose0)

    def _pad(self, models: Sequence[SlamModel]):
        if not models:
            raise ValueError("BatchEvaluator: empty batch")
        if len(models) > self.batch_size:
            raise ValueError(f"BatchEvaluator: {len(models)} models exceed the batch size {self.batch_size}")
        for i, m in enumerate(models):
            if structure_of(m) != self.structure:
                raise ValueError(
                    f"BatchEvaluator: model {i} differs in structure from the template; "
                    f"only numeric parameters may differ inside a batch"
                )
        models = list(models) + [models[-1]] * (self.batch_size - len(models))
        stacked, _ = stack_params(models)
        return stacked

    # ------------------------------------------------------------------ running

    def compile(self, example_models: Optional[Sequence[SlamModel]] = None) -> float:
        """Compile for the batch shape (if not done yet; default example: the template).
        Returns the compile seconds."""
        if self._compiled is None:
            self._compile(self._place(self._pad(list(example_models or [self.template]))))
        return self.compile_s

    def _compile(self, args) -> None:
        t0 = time.perf_counter()
        self._compiled = self._fn.lower(*args).compile()
        self.compile_s = time.perf_counter() - t0

    def __call__(self, models: Sequence[SlamModel]) -> BatchOutputs:
        n = len(models)
        stacked = self._pad(models)
        args = self._place(stacked)
        if self._compiled is None:
            self._compile(args)
        out, final = self._compiled(*args)
        out, final = self._to_host((out, final))
        self.calls += 1
        self.evaluated += n
        return BatchOutputs(out={k: v[:n] for k, v in out.items()}, final=SlamState(*(a[:n] for a in final)), n=n)

    def _to_host(self, tree):
        if jax.process_count() == 1:
            return jax.tree_util.tree_map(np.asarray, jax.block_until_ready(tree))
        from jax.experimental import multihost_utils

        return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def evaluate_models(
    models: Sequence[SlamModel],
    steps,
    pose0,
    batch_size: Optional[int] = None,
    devices=None,
    outputs: Sequence[str] = SUMMARY_OUTPUTS,
) -> list[FilterResult]:
    """Convenience: run ``models`` (one structure) in chunks of ``batch_size``; one FilterResult each."""
    models = list(models)
    ev = BatchEvaluator(models[0], steps, pose0, batch_size or len(models), devices=devices, outputs=outputs)
    results = []
    for start in range(0, len(models), ev.batch_size):
        chunk = ev(models[start : start + ev.batch_size])
        results.extend(chunk.result(i) for i in range(chunk.n))
    return results
