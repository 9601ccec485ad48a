"""Peak memory (and time) of ONE training step through the filter, per dataset.

    DSLAM_DATA=../shared/datasets .venv/bin/python scripts/bench/train_memory.py \\
        [--spec carpark --spec victoria_park/full ...] [--window 2000 --window 0] \\
        [--batch-size 1] [--no-carry] [--set KEY=VALUE ...] [--out results/bench/train_memory.json]

For every (spec, window) a fresh Python process builds the training setup of the
spec's config (``configs/carpark_thesis.yaml``, ``configs/victoria_park.yaml``,
``configs/utias.yaml``, ``configs/sim_learn.yaml`` for ``sim``) with a learned motion
+ measurement correction, lowers and compiles :func:`dslam.learn.train.train_step`
for one minibatch and runs it twice. Reported: XLA's ``memory_analysis()`` of the
compiled step (argument / output / temporary buffers; temp is the working memory
of the forward + backward pass), the process's peak RSS (``resource.getrusage``:
before compiling, after compiling, after the steps), compile and step times.
``--window 0`` = the whole sequence as one window. Writes ``results/bench/train_memory.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = {
    "carpark": "configs/carpark_thesis.yaml",
    "victoria_park": "configs/victoria_park.yaml",
    "utias": "configs/utias.yaml",
    "sim": "configs/sim_learn.yaml",
}
#: the trained parts used for the measurement (a realistic model: correction + noise)
NET = ["net.motion=true", "net.measurement=true", "net.residual=true", "net.learn_noise=true"]
LOSS = {
    "carpark": ["loss.pose=1.0", "loss.innovation_nll=0.01"],
    "victoria_park": ["loss.pose=0.0", "loss.heading=0.0", "loss.innovation_nll=1.0"],  # no truth in the g2o
    "utias": ["loss.pose=1.0", "loss.heading=1.0"],
    "sim": [],
}


def rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def measure(spec: str, window: int, batch_size: int, carry: bool, overrides: list) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import equinox as eqx
    import jax.numpy as jnp
    import numpy as np

    from dslam.config import load_config
    from dslam.learn import train as T

    family = spec.split("/")[0].split(":")[0]
    cfg_path = ROOT / CONFIGS[family]
    ov = (
        [
            f"data.spec={spec}",
            f"train.train_data=[{json.dumps(spec)}]",
            "train.val_data=[]",
            "train.val_fraction=0.0",
            f"train.batch_size={batch_size}",
            f"train.carry_state={str(carry).lower()}",
            "output.plots=false",
        ]
        + NET
        + LOSS[family]
        + list(overrides)
    )
    if window > 0:
        ov.append(f"train.window={window}")
    else:
        ov.append("train.window=10000000")
    cfg = load_config(cfg_path, ov)
    rss0 = rss_mib()
    t0 = time.perf_counter()
    setup = T.prepare(cfg, log=lambda *a: None)
    prep_s = time.perf_counter() - t0
    trainable, static = eqx.partition(setup.model, setup.spec)
    opt_state = T.make_optimizer(cfg.train.clip_norm).init(trainable)
    ws = setup.windows
    n_perm = len(ws.per_seq) if cfg.train.carry_state else ws.null
    plan = T.epoch_plan(ws, cfg.train.batch_size, cfg.train.carry_state, np.arange(n_perm))
    idx, reinit, _ = plan[0]
    batch = T.make_batch(setup, idx, reinit)
    carry_state = T.zero_carry(setup, setup.model)
    lr = jnp.asarray(cfg.train.lr, setup.dtype)
    rss_data = rss_mib()
    t0 = time.perf_counter()
    lowered = T.train_step.lower(trainable, static, opt_state, batch, carry_state, lr, setup.settings)
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    ma = compiled.compiled.memory_analysis()
    rss_compiled = rss_mib()
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        out = compiled(trainable, static, opt_state, batch, carry_state, lr, setup.settings)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    loss = float(out[2])
    mib = lambda b: None if b is None else float(b) / 2**20  # noqa: E731
    return {
        "spec": spec,
        "config": str(CONFIGS[family]),
        "overrides": ov,
        "window_steps": setup.window,
        "scan_iterations_per_window": setup.n_iter,
        "grouped": cfg.train.group,
        "chunk": setup.settings.chunk,
        "batch_lanes": setup.batch_size,
        "capacity": cfg.filter.capacity,
        "state_dim": 3 + 2 * cfg.filter.capacity,
        "max_obs": int(np.asarray(ws.steps.z).shape[-2]),
        "windows": int(ws.null),
        "trainable_parameters": int(sum(x.size for x in jax.tree_util.tree_leaves(trainable))),
        "loss": loss,
        "finite": bool(np.isfinite(loss)),
        "xla_argument_mib": mib(ma.argument_size_in_bytes),
        "xla_output_mib": mib(ma.output_size_in_bytes),
        "xla_temp_mib": mib(ma.temp_size_in_bytes),
        "xla_alias_mib": mib(ma.alias_size_in_bytes),
        "xla_total_mib": mib(
            ma.argument_size_in_bytes + ma.output_size_in_bytes + ma.temp_size_in_bytes - ma.alias_size_in_bytes
        ),
        "peak_rss_mib_start": rss0,
        "peak_rss_mib_after_data": rss_data,
        "peak_rss_mib_after_compile": rss_compiled,
        "peak_rss_mib_after_steps": rss_mib(),
        "prepare_s": prep_s,
        "compile_s": compile_s,
        "step_s": min(times),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--spec", action="append", default=None)
    p.add_argument(
        "--window",
        action="append",
        type=int,
        default=None,
        help="window length in steps (repeatable; 0 = whole sequence)",
    )
    p.add_argument("--batch-size", type=int, default=1)
    p.add_argument("--no-carry", action="store_true", help="re-initialise every window (train.carry_state=false)")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--out", default=str(ROOT / "results" / "bench" / "train_memory.json"))
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    sys.path.insert(0, str(ROOT))
    from dslam.experiments.cpus import add_cpus_argument, pin_from_arg

    add_cpus_argument(p)
    a = p.parse_args(argv)
    cpus = None if a.child else pin_from_arg(a.cpus)  # the children inherit it (before JAX starts)
    specs = a.spec or ["carpark", "victoria_park/full"]
    windows = a.window or [2000]
    if a.child:
        print("RESULT " + json.dumps(measure(specs[0], windows[0], a.batch_size, not a.no_carry, a.overrides)))
        return 0
    results = []
    for spec in specs:
        for w in windows:
            cmd = [
                sys.executable,
                __file__,
                "--child",
                "--spec",
                spec,
                "--window",
                str(w),
                "--batch-size",
                str(a.batch_size),
            ] + (["--no-carry"] if a.no_carry else [])
            for o in a.overrides:
                cmd += ["--set", o]
            print(f"[train_memory] {spec} window={w or 'all'} batch={a.batch_size} ...", flush=True)
            r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
            line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")]
            if r.returncode != 0 or not line:
                err = (r.stderr.strip().splitlines() or ["?"])[-1]
                print(f"[train_memory]   failed: {err}")
                results.append({"spec": spec, "window_steps": w, "error": err})
                continue
            res = json.loads(line[0][len("RESULT ") :])
            results.append(res)
            print(
                f"[train_memory]   {res['window_steps']} steps ({res['scan_iterations_per_window']} iterations, "
                f"chunk {res['chunk']}), D={res['state_dim']}: XLA temp {res['xla_temp_mib']:.1f} MiB, "
                f"total {res['xla_total_mib']:.1f} MiB; peak RSS {res['peak_rss_mib_after_steps']:.0f} MiB; "
                f"compile {res['compile_s']:.1f} s, step {res['step_s']:.3f} s",
                flush=True,
            )
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(
        json.dumps({"data_root": os.environ.get("DSLAM_DATA"), "pinned_cpus": cpus, "results": results}, indent=2)
        + "\n"
    )
    os.replace(tmp, out)
    print(f"[train_memory] wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
