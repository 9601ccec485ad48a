"""Bias recovery on the simulator over many injected errors, not one.

    python scripts/studies/sim_recovery.py [--config configs/sim_learn.yaml] [--draws 8] [--set KEY=VALUE ...]

The issue's simulator target: the learned motion correction recovers the injected
steering bias and speed scale error to within 10 %. ``configs/sim_learn.yaml`` shows it
for one pair (+2 deg, +5 %) on one simulated drive. Here each draw ``i`` simulates
another drive (``sim.seed = 1000 + 10000 r + i`` for ``--rng-seed r``; validation, where the
config has one, on the drive 1000 seeds on) with a steering
bias of 1-5 deg and a speed scale error of 2-10 % (random signs, from
``numpy.random.default_rng(--rng-seed)``), trains the config on it, and reports the
recovered values and their relative errors. With ``train.val_data`` empty (``--set
'train.val_data=[]'``) there is no validation drive and the training loss is monitored.

Writes ``--out`` (default ``results/studies/sim_recovery/sim_recovery.md``) and ``<out>.json``; training runs go
to ``--runs`` (default ``results/studies/sim_recovery/sim_recovery/runs``, git-ignored).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def draws(n: int, rng_seed: int) -> list:
    """``n`` (sim seed, steering bias [deg], speed scale error) triples; another ``rng_seed``
    draws other errors on other drives (sim seeds ``1000 + 10000 rng_seed + i``)."""
    rng = np.random.default_rng(rng_seed)
    out = []
    for i in range(n):
        bias = float(rng.uniform(1.0, 5.0) * rng.choice([-1, 1]))
        scale = float(rng.uniform(0.02, 0.10) * rng.choice([-1, 1]))
        out.append((1000 + 10000 * rng_seed + i, round(bias, 3), round(scale, 4)))
    return out


def recovered(summary: dict) -> tuple[float, float]:
    """(steering bias [deg], speed scale error) the best checkpoint's correction stands for."""
    m = summary["learned_best"]["motion"]
    return m["steer"]["equiv_bias"], m["speed"]["equiv_scale_error"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/sim_learn.yaml")
    ap.add_argument("--draws", type=int, default=8)
    ap.add_argument("--rng-seed", type=int, default=0)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--out", default="results/studies/sim_recovery/sim_recovery.md")
    ap.add_argument("--runs", default="results/studies/sim_recovery/sim_recovery/runs")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    from dslam.config import config_hash, load_config
    from dslam.io import write_report
    from dslam.learn.train import train

    rows = []
    validated = bool(load_config(args.config, args.overrides).train.val_data)
    for seed, bias, scale in draws(args.draws, args.rng_seed):
        sets = args.overrides + [
            f"sim.seed={seed}",
            f"sim.steer_bias_deg={bias}",
            f"sim.speed_scale_error={scale}",
            "output.plots=false",
        ]
        if validated:  # another drive with the same injected errors
            sets.append(f'train.val_data=["sim:{seed + 1000}"]')
        cfg = load_config(args.config, sets)
        t0 = time.perf_counter()
        s = train(cfg, out_dir=Path(args.runs) / f"sim{seed}", log=lambda m: None)
        b, k = recovered(s)
        row = {
            "sim_seed": seed,
            "bias_deg": bias,
            "scale": scale,
            "recovered_bias_deg": b,
            "recovered_scale": k,
            "bias_rel_err": abs(b - bias) / abs(bias),
            "scale_rel_err": abs(k - scale) / abs(scale),
            "best_epoch": s["best_epoch"],
            "epochs_done": s["epochs_done"],
            "seconds": time.perf_counter() - t0,
        }
        rows.append(row)
        print(
            f"[sim_recovery] sim {seed}: bias {bias:+.3f} -> {b:+.3f} deg ({100 * row['bias_rel_err']:.1f} %), "
            f"scale {100 * scale:+.2f} -> {100 * k:+.2f} % ({100 * row['scale_rel_err']:.1f} %), "
            f"best epoch {s['best_epoch']}/{s['epochs_done']}",
            flush=True,
        )
    be, se = [r["bias_rel_err"] for r in rows], [r["scale_rel_err"] for r in rows]
    ok = sum(a <= 0.10 and c <= 0.10 for a, c in zip(be, se))
    lines = [
        "# Simulator: bias recovery over injected errors",
        "",
        f"Command: `python scripts/studies/sim_recovery.py --config {args.config} --draws {args.draws} "
        f"--rng-seed {args.rng_seed}" + "".join(f" --set {x}" for x in args.overrides) + "`. "
        f"Config hash {config_hash(load_config(args.config, args.overrides))} (before the per-draw "
        "sim.* overrides).",
        "",
        "| sim seed | injected bias [deg] | recovered | rel. error | injected scale error | recovered | "
        "rel. error | best epoch |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['sim_seed']} | {r['bias_deg']:+.3f} | {r['recovered_bias_deg']:+.3f} | "
            f"{100 * r['bias_rel_err']:.1f} % | {100 * r['scale']:+.2f} % | {100 * r['recovered_scale']:+.2f} % | "
            f"{100 * r['scale_rel_err']:.1f} % | {r['best_epoch']}/{r['epochs_done']} |"
        )
    lines += [
        "",
        f"Both within 10 %: **{ok}/{len(rows)}** draws. Relative error, worst: bias "
        f"{100 * max(be):.1f} %, scale {100 * max(se):.1f} %; median: bias {100 * float(np.median(be)):.1f} %, "
        f"scale {100 * float(np.median(se)):.1f} %.",
    ]
    write_report(args.out, lines, rows)
    print(f"[sim_recovery] {ok}/{len(rows)} draws within 10 %; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
