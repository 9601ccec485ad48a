"""Engine benchmark: compile, forward, value_and_grad and the NumPy reference, in one run.

    python scripts/bench/bench.py [--config configs/sim.yaml] [--repeats 7] [--out results/bench/bench.json]

Runs on the simulator's car-park-length sequence (capacity 32 by default) and
writes ``results/bench/bench.json`` with ``compile_s``, ``forward_s`` (median after
compile), ``grad_s`` (``value_and_grad`` of a trajectory loss with respect to the
noise parameters, median), ``numpy_s`` (the float64 plain-loop reference) and
the ratios. Timings are whole calls with ``block_until_ready``.

The stream is prepared as ``dslam run`` prepares it (``noise.use_stream_cov``).
``--checkpoint`` times a trained model (its learned noise and correction, as
``dslam eval`` builds it). On a dataset without ground truth (Victoria Park) the
gradient's trajectory loss is the mean squared distance from the start pose (a loss
of the same cost; only its time is reported). ``--numpy-repeats 0`` skips the NumPy
reference (``numpy_s`` null).

    python scripts/bench/bench.py --config configs/victoria_park_learned.yaml \
        --checkpoint results/victoria_park_learned/checkpoint.eqx --numpy-repeats 0 --no-grad \
        --out /tmp/bench_vp.json
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import time

import numpy as np


#: Issue 28's targets by dataset: key -> (bound as written, test on the record). The UTIAS run is
#: compared with the tuned NumPy EKF-SLAM timed in the same run, the car park with the project's
#: NumPy reference.
TARGETS = {
    "utias": {
        "speedup_vs_tuned_numpy": (">= 50 (goal 150)", lambda v: v is not None and v >= 50.0),
        "grad_over_forward": ("<= 3", lambda v: v is not None and v <= 3.0),
    },
    "carpark": {
        "forward_s": ("<= 0.006", lambda v: v <= 0.006),
        "speedup_vs_numpy": (">= 150", lambda v: v is not None and v >= 150.0),
    },
    "victoria_park/full": {"forward_s": ("<= 0.3", lambda v: v <= 0.3)},  # known association only
}
COMMON_TARGETS = {"compile_s": ("<= 30", lambda v: v <= 30.0)}


def _targets(dataset: str) -> dict:
    family = next((k for k in TARGETS if dataset.startswith(k)), None)
    return {**TARGETS.get(family, {}), **COMMON_TARGETS}


def targets_for(dataset: str) -> dict[str, str]:
    """The targets that apply to ``dataset``'s record, as written in the issue."""
    return {k: bound for k, (bound, _) in _targets(dataset).items()}


def targets_met(out: dict) -> dict[str, bool]:
    """Whether each target of ``out['dataset']`` holds on the record ``out``."""
    return {k: bool(test(out[k])) for k, (_, test) in _targets(out["dataset"]).items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/sim.yaml")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--numpy-repeats", type=int, default=1)
    ap.add_argument("--out", default="results/bench/bench.json")
    ap.add_argument("--checkpoint", default=None, help="time this trained model (dslam eval's build)")
    ap.add_argument(
        "--tuned-numpy-repeats",
        type=int,
        default=1,
        help="repeats of the speed-tuned plain NumPy EKF-SLAM (dslam.reference.tuned_numpy; known "
        "association only, else skipped); 0 skips it",
    )
    ap.add_argument(
        "--loop",
        action="store_true",
        help="also time the step-by-step prediction loop (run_filter(preintegrate=False)), the "
        "filter before preintegration, in the same run",
    )
    ap.add_argument(
        "--no-grad",
        action="store_true",
        help="skip value_and_grad (a whole long run's gradient holds every step's covariance)",
    )
    from dslam.experiments.cpus import add_cpus_argument, pin_from_arg

    add_cpus_argument(ap)
    args = ap.parse_args(argv)
    cpus = pin_from_arg(args.cpus)  # before JAX starts (one XLA thread; see dslam.experiments.cpus)

    import equinox as eqx
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)

    from dslam.config import load_config
    from dslam.experiments.run import compile_filter, load_data, prepare_stream
    from dslam.filter.build import build_model, dtype_of, fit_known_capacity
    from dslam.filter.scan import run_filter
    from dslam.io import command_line, write_json
    from dslam.reference.models_np import meas_np_from_config, motion_np_from_config
    from dslam.reference.numpy_ekf import NumpyNoise, numpy_ekf_slam

    cfg = load_config(args.config, args.overrides)
    dtype = dtype_of(cfg)
    if args.checkpoint:  # as dslam eval: the checkpoint's calibration (if any) read into the data
        from dslam.learn.evaluation import calibrated_config
        from dslam.learn.train import eval_model

        model, header, _ = eval_model(cfg, args.checkpoint)
        model = model.astype(dtype)
        cfg = calibrated_config(cfg, header, print)
    else:
        model = build_model(cfg).astype(dtype)
    seq = load_data(cfg)
    model = fit_known_capacity(model, seq.steps.z_id, seq.steps.z_mask)  # as dslam run / eval do
    steps = prepare_stream(seq.steps, dtype, cfg.noise.use_stream_cov, grouped=not cfg.filter.full_cov)
    pose0 = jnp.asarray(seq.pose0, dtype)
    if seq.truth is not None:
        truth = jnp.asarray(seq.truth.pose[:, :2], dtype)
    else:  # no ground truth: a loss of the same cost (timing only)
        truth = jnp.broadcast_to(pose0[:2], (seq.steps.num_steps, 2))
    print(
        f"[bench] {seq.name}: T={seq.steps.num_steps} steps, M={seq.steps.max_obs}, "
        f"capacity={model.capacity} (config {cfg.filter.capacity}), {cfg.filter.dtype}",
        flush=True,
    )

    fwd, compile_s = compile_filter(model, steps, pose0, full_cov=cfg.filter.full_cov)
    print(f"[bench] compile {compile_s:.2f} s", flush=True)

    def timed(fn, n):
        ts = []
        for _ in range(n):
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts)), ts

    jax.block_until_ready(fwd(model, steps, pose0))
    forward_s, fwd_all = timed(lambda: fwd(model, steps, pose0), args.repeats)
    print(f"[bench] forward median {forward_s * 1e3:.1f} ms", flush=True)

    params, static = eqx.partition(model, eqx.is_array)

    def loss(noise, rest):
        full = eqx.tree_at(lambda mm: mm.noise, eqx.combine(rest, static), noise)
        res = run_filter(full, steps, pose0)
        return jnp.mean(jnp.sum((res.out.pose[:, :2] - truth) ** 2, axis=-1))

    grad_s, grad_all, grad_compile_s = None, [], None
    if not args.no_grad:
        vg = jax.jit(jax.value_and_grad(loss))
        t0 = time.perf_counter()
        jax.block_until_ready(vg(params.noise, params))
        grad_compile_s = time.perf_counter() - t0
        grad_s, grad_all = timed(lambda: vg(params.noise, params), args.repeats)
        print(f"[bench] value_and_grad median {grad_s * 1e3:.1f} ms (compile+first {grad_compile_s:.1f} s)", flush=True)

    loop_s = None
    if args.loop:
        params_l, static_l = eqx.partition(model, eqx.is_array)
        fl = jax.jit(lambda p, s, p0: run_filter(eqx.combine(p, static_l), s, p0, preintegrate=False))
        jax.block_until_ready(fl(params_l, steps, pose0))
        loop_s, _ = timed(lambda: fl(params_l, steps, pose0), args.repeats)
        print(f"[bench] step-by-step loop forward median {loop_s * 1e3:.1f} ms", flush=True)

    noise_np = NumpyNoise.from_params(model.noise)
    mnp, znp = motion_np_from_config(cfg.motion), meas_np_from_config(cfg.sensor)
    numpy_s, np_all = None, []
    if args.numpy_repeats > 0:
        numpy_s, np_all = timed(
            lambda: numpy_ekf_slam(
                seq.steps,
                seq.pose0,
                noise_np,
                mnp,
                znp,
                cfg.filter.capacity,
                assoc_mode=cfg.assoc.mode,
                gate=cfg.assoc.gate,
                new_gate=cfg.assoc.new_gate,
            ),
            args.numpy_repeats,
        )
        print(f"[bench] numpy reference {numpy_s:.2f} s", flush=True)

    tuned_s, tuned_all = None, []
    if args.tuned_numpy_repeats > 0 and cfg.assoc.mode == "known":
        from dslam.reference.tuned_numpy import tuned_ekf_slam

        tuned_s, tuned_all = timed(
            lambda: tuned_ekf_slam(
                seq.steps,
                seq.pose0,
                mnp,
                znp,
                noise_np.control_cov,
                noise_np.meas_cov,
                noise_np.pose_cov_rate,
                cfg.filter.capacity,
            ),
            args.tuned_numpy_repeats,
        )
        print(f"[bench] tuned NumPy EKF-SLAM {tuned_s:.2f} s ({tuned_s / forward_s:.1f}x the forward)", flush=True)

    out = {
        "compile_s": compile_s,
        "forward_s": forward_s,
        "grad_s": grad_s,
        "numpy_s": numpy_s,
        "speedup_vs_numpy": None if numpy_s is None else numpy_s / forward_s,
        "tuned_numpy_s": tuned_s,
        "speedup_vs_tuned_numpy": None if tuned_s is None else tuned_s / forward_s,
        "tuned_numpy_all_s": tuned_all,
        "loop_forward_s": loop_s,
        "preintegrated": bool(model.motion.se2_equivariant),
        "grad_over_forward": None if grad_s is None else grad_s / forward_s,
        "checkpoint": args.checkpoint,
        "use_stream_cov": cfg.noise.use_stream_cov,
        "fej": cfg.filter.fej,
        "grad_compile_s": grad_compile_s,
        "forward_all_s": fwd_all,
        "grad_all_s": grad_all,
        "numpy_all_s": np_all,
        "steps": seq.steps.num_steps,
        "max_obs": seq.steps.max_obs,
        "capacity": model.capacity,
        "config_capacity": cfg.filter.capacity,
        "dtype": cfg.filter.dtype,
        "dataset": seq.name,
        "repeats": args.repeats,
        "targets": targets_for(seq.name),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "pinned_cpus": cpus,
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "jax": jax.__version__,
            "platform": platform.platform(),
        },
        "command": command_line("python " + sys.argv[0], argv),
    }
    out["targets_met"] = targets_met(out)
    write_json(args.out, out)
    sp = "-" if numpy_s is None else f"{out['speedup_vs_numpy']:.1f}x"
    st = "-" if out.get("speedup_vs_tuned_numpy") is None else f"{out['speedup_vs_tuned_numpy']:.1f}x"
    gf = "-" if grad_s is None else f"{out['grad_over_forward']:.2f}"
    print(
        f"[bench] forward {forward_s * 1e3:.1f} ms; speedup vs the tuned NumPy EKF-SLAM {st}; "
        f"vs the NumPy reference {sp}; grad/forward {gf}; compile {compile_s:.2f} s"
    )
    for key, met in out["targets_met"].items():
        print(f"[bench] target {key} {out['targets'][key]}: {'met' if met else 'NOT met'}")
    print(f"[bench] wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
