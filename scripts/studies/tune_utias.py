"""Hand-tuning grid for configs/utias.yaml on MRCLAM Dataset1 robots 1-3 only.

    DSLAM_DATA=../shared/datasets python scripts/studies/tune_utias.py [--robots 1 2 3]

Prints mean ATE (unaligned and aligned) per grid point, best first; writes
results/studies/utias_baseline/utias_tuning.csv. Robots 4 and 5 are never used here (they are the
learning issue's selection and test robots).
"""

from __future__ import annotations

import argparse
import itertools
import sys

import jax
import jax.numpy as jnp
import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="configs/utias.yaml")
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--out", default="results/studies/utias_baseline/utias_tuning.csv")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from dslam import metrics
    from dslam.config import load_config, replace_path
    from dslam.experiments.run import compile_filter, load_data, prepare_stream
    from dslam.filter.build import build_model
    from dslam.io import write_text

    base = load_config(args.config)
    grid = {
        "noise.control_std": [(0.03, 3.0), (0.05, 5.0), (0.1, 10.0), (0.05, 10.0), (0.1, 5.0)],
        "noise.pose_std": [(0.0, 0.0, 0.0), (0.02, 0.02, 1.0), (0.05, 0.05, 2.0)],
        "assoc.outlier_gate": [9.0, 16.0, 36.0],
    }
    keys = list(grid)
    points = [dict(zip(keys, vals)) for vals in itertools.product(*grid.values())]
    results = {i: [] for i in range(len(points))}
    for r in args.robots:
        spec = f"utias/MRCLAM_Dataset1/Robot{r}"
        seq = load_data(base, spec)
        steps = prepare_stream(seq.steps, jnp.float64)
        p0 = jnp.asarray(seq.pose0)
        fn = None
        for i, pt in enumerate(points):
            cfg = base
            for k, v in pt.items():
                cfg = replace_path(cfg, k, v)
            model = build_model(cfg)
            if fn is None:
                fn, _ = compile_filter(model, steps, p0)
            res = fn(model, steps, p0)
            rep = metrics.ate_report(np.asarray(res.out.pose), seq.truth)
            results[i].append((rep["ate_rmse_m"], rep["ate_aligned_rmse_m"]))
        print(f"[tune] robot {r} done", flush=True)
    rows = []
    for i, pt in enumerate(points):
        a = np.array(results[i])
        rows.append((a[:, 0].mean(), a[:, 1].mean(), pt))
    rows.sort(key=lambda x: x[0])
    lines = ["mean_ate_m,mean_ate_aligned_m," + ",".join(keys)]
    for ate, al, pt in rows:
        lines.append(
            f"{ate:.4f},{al:.4f},"
            + ",".join(";".join(map(str, v)) if isinstance(v, tuple) else str(v) for v in pt.values())
        )
    write_text(args.out, "\n".join(lines) + "\n")
    for ate, al, pt in rows[:8]:
        print(f"ATE {ate:.3f} m  aligned {al:.3f} m  {pt}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
