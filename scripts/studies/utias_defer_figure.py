"""UTIAS: what deferred landmark initialisation changes, on one robot, with one checkpoint.

    DSLAM_DATA=../shared/datasets python scripts/studies/utias_defer_figure.py
        [--robot 5] [--checkpoint results/utias_learned/checkpoint.eqx] [--until 200] [--out results/studies/utias_defer]

Runs the committed learned model twice, with ``assoc.defer_new`` as in
``configs/utias_learned.yaml`` and off (``null``), and plots the heading error with the
filter's 2-sigma band, the position error and when each landmark was first mapped (dots) or
deferred (crosses). A figure for reading the failure, not a selection: robot 5 is the test.
Writes ``results/studies/utias_defer/utias_defer_r<N>.png``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

CONFIG = "configs/utias_learned.yaml"


def run(robot: int, checkpoint: str, overrides: list):
    from dslam.config import load_config
    from dslam.data.registry import load_sequence
    from dslam.experiments.run import execute
    from dslam.learn.train import eval_model

    cfg = load_config(CONFIG, overrides + ["output.plots=false"])
    seq = load_sequence(f"utias/MRCLAM_Dataset1/Robot{robot}", cfg.data)
    model, _, _ = eval_model(cfg, checkpoint)
    res, _, _ = execute(cfg, seq, model=model)
    return cfg, seq, res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot", type=int, default=5)
    ap.add_argument("--checkpoint", default="results/utias_learned/checkpoint.eqx")
    ap.add_argument("--until", type=float, default=200.0, help="seconds shown")
    ap.add_argument("--out", default="results/studies/utias_defer")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dslam.filter.state import DEFERRED, NEW
    from dslam.io import save_figure
    from dslam.metrics import wrap_angle

    runs = {}
    for label, ov in (("deferred initialisation", []), ("off", ["assoc.defer_new=null"])):
        cfg, seq, res = run(args.robot, args.checkpoint, ov)
        runs[label] = (cfg.assoc.defer_new, seq, res)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    for (label, (f, seq, res)), colour in zip(runs.items(), ("tab:blue", "tab:red")):
        t, g = seq.steps.t, seq.truth.pose
        keep = t <= args.until
        pose = np.asarray(res.out.pose)
        err = np.degrees(wrap_angle(pose[:, 2] - g[:, 2]))
        sd = 2 * np.degrees(np.sqrt(np.asarray(res.out.pose_cov)[:, 2, 2]))
        name = f"{label} (assoc.defer_new={f})"
        ax1.plot(t[keep], err[keep], color=colour, lw=1.2, label=name)
        ax1.fill_between(t[keep], -sd[keep], sd[keep], color=colour, alpha=0.12)
        ax2.plot(t[keep], np.hypot(*(pose[:, :2] - g[:, :2]).T)[keep], color=colour, lw=1.2, label=name)
        dec = np.asarray(res.out.decision)
        for code, marker in ((NEW, "o"), (DEFERRED, "x")):
            k = np.nonzero((dec == code).any(1) & keep)[0]
            ax1.plot(t[k], err[k], marker, color=colour, ms=5, mfc="none" if code == NEW else colour, ls="none")
    ax1.axhline(0.0, color="k", lw=0.5)
    ax1.set_ylabel("heading error [deg]\n(band: filter's 2 sigma)")
    ax1.set_title(f"UTIAS Dataset1 robot {args.robot}, learned model: o = landmark initialised, x = deferred")
    ax1.legend(loc="lower left", fontsize=8)
    ax2.set_ylabel("position error [m]")
    ax2.set_xlabel("time [s]")
    out = Path(args.out) / f"utias_defer_r{args.robot}.png"
    save_figure(fig, out)
    print(f"[utias_defer_figure] wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
