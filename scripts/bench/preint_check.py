"""Preintegrated predictions against the step-by-step loop on real logs: ATE and largest differences.

    DSLAM_DATA=../shared/datasets python scripts/bench/preint_check.py \\
        [--spec utias/MRCLAM_Dataset1/Robot1 ...] [--out results/bench/preint_check.json]

For each log: ``configs/utias.yaml`` (or ``--config``) run twice with the same compiled
inputs, ``run_filter(preintegrate=False)`` and ``(preintegrate=True)``; reports both ATEs
(unaligned, over the steps with truth), the largest pose / pose-covariance / NIS
differences and whether every association decision is the same.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/utias.yaml")
    ap.add_argument("--spec", action="append", default=None)
    ap.add_argument("--out", default="results/bench/preint_check.json")
    from dslam.experiments.cpus import add_cpus_argument, pin_from_arg

    add_cpus_argument(ap)
    args = ap.parse_args(argv)
    pin_from_arg(args.cpus)
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from dslam.config import load_config
    from dslam.experiments.run import load_data, prepare_stream
    from dslam.filter.build import build_model, dtype_of, fit_known_capacity
    from dslam.filter.scan import run_filter
    from dslam.io import command_line, write_json

    specs = args.spec or [f"utias/MRCLAM_Dataset1/Robot{k}" for k in range(1, 6)]
    rows = []
    for spec in specs:
        cfg = load_config(args.config, [f"data.spec={spec}"])
        seq = load_data(cfg)
        dtype = dtype_of(cfg)
        model = fit_known_capacity(build_model(cfg), seq.steps.z_id, seq.steps.z_mask).astype(dtype)
        steps = prepare_stream(seq.steps, dtype, cfg.noise.use_stream_cov)
        p0 = jnp.asarray(seq.pose0, dtype)
        f = eqx.filter_jit(lambda m, s, p, pre: run_filter(m, s, p, preintegrate=pre))
        a, b = (jax.block_until_ready(f(model, steps, p0, pre)) for pre in (False, True))

        def ate(r):
            e = np.asarray(r.out.pose)[:, :2] - seq.truth.pose[:, :2]
            ok = np.isfinite(e).all(1)
            return float(np.sqrt(np.mean(np.sum(e[ok] ** 2, 1))))

        diff = {
            n: float(np.max(np.abs(np.asarray(getattr(a.out, n)) - np.asarray(getattr(b.out, n)))))
            for n in ("pose", "pose_cov", "nis")
        }
        row = {
            "spec": spec,
            "ate_loop_m": ate(a),
            "ate_preintegrated_m": ate(b),
            "max_abs_diff": diff,
            "decisions_equal": bool(np.array_equal(np.asarray(a.out.decision), np.asarray(b.out.decision))),
        }
        print(
            f"[preint_check] {spec}: ATE {row['ate_loop_m']:.6f} / {row['ate_preintegrated_m']:.6f} m, max |dpose| {diff['pose']:.1e}, decisions equal {row['decisions_equal']}",
            flush=True,
        )
        rows.append(row)
    write_json(args.out, {"config": args.config, "rows": rows, "command": command_line("python " + sys.argv[0], argv)})
    print(f"[preint_check] wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
