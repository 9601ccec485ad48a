"""Time of one training step of a shipped config, as ``dslam train`` runs it.

    DSLAM_DATA=../shared/datasets python scripts/bench/train_step.py \\
        --config configs/utias_learned.yaml [--config configs/carpark_learned.yaml] \\
        [--repeats 5] [--set KEY=VALUE ...] [--out results/bench/train_step.json]

For every config: the training setup of ``dslam train`` (:func:`dslam.learn.train.prepare`:
its data, windows, correction and loss), :func:`dslam.learn.train.train_step` compiled for
the first minibatch of the first epoch, then ``--repeats`` steps on that minibatch
(median reported, with ``block_until_ready``). One CPU, like the ``dslam`` command.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time


def measure(path: str, overrides: list, repeats: int) -> dict:
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    from dslam.config import load_config
    from dslam.learn import train as T

    cfg = load_config(path, ["output.plots=false"] + list(overrides))
    t0 = time.perf_counter()
    setup = T.prepare(cfg, log=lambda *a: None)
    prepare_s = time.perf_counter() - t0
    trainable, static = eqx.partition(setup.model, setup.spec)
    opt_state = T.make_optimizer(cfg.train.clip_norm).init(trainable)
    ws = setup.windows
    n_perm = len(ws.per_seq) if cfg.train.carry_state else ws.null
    idx, reinit, _ = T.epoch_plan(ws, cfg.train.batch_size, cfg.train.carry_state, np.arange(n_perm))[0]
    batch = T.make_batch(setup, idx, reinit)
    carry = T.zero_carry(setup, setup.model)
    lr = jnp.asarray(cfg.train.lr, setup.dtype)
    t0 = time.perf_counter()
    step = T.train_step.lower(trainable, static, opt_state, batch, carry, lr, setup.settings).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(step(trainable, static, opt_state, batch, carry, lr, setup.settings))
        times.append(time.perf_counter() - t0)
    return {
        "config": path,
        "overrides": list(overrides),
        "window_steps": setup.window,
        "batch_lanes": setup.batch_size,
        "prepare_s": prepare_s,
        "compile_s": compile_s,
        "step_s": float(np.median(times)),
        "step_all_s": times,
        "loss": float(out[2]),
        "jax": jax.__version__,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", action="append", default=None)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="results/bench/train_step.json")
    from dslam.experiments.cpus import add_cpus_argument, pin_from_arg

    add_cpus_argument(ap)
    args = ap.parse_args(argv)
    cpus = pin_from_arg(args.cpus)
    import jax

    jax.config.update("jax_enable_x64", True)
    from dslam.io import command_line, write_json

    rows = []
    for path in args.config or ["configs/utias_learned.yaml", "configs/carpark_learned.yaml"]:
        r = measure(path, args.overrides, args.repeats)
        print(f"[train_step] {path}: step {r['step_s'] * 1e3:.1f} ms (compile {r['compile_s']:.1f} s)", flush=True)
        rows.append(r)
    write_json(
        args.out,
        {
            "rows": rows,
            "pinned_cpus": cpus,
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
            "command": command_line("python " + sys.argv[0], argv),
        },
    )
    print(f"[train_step] wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
