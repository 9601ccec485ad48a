"""Running a study's commands side by side, one CPU each, with a retry (used by
``scripts/studies/utias_select.py`` and ``utias_cv.py``)."""

from __future__ import annotations

import argparse
import os
import queue
import subprocess
import threading
import time
from pathlib import Path


def _log(msg):
    print(f"[study] {msg}", flush=True)


def run_pinned(cmds: list, run_dir: Path, cpu, timeout, label: str, say=None) -> bool:
    """Run ``cmds`` (argument lists) one after another in ``run_dir`` (log in ``log.txt``),
    pinned to ``cpu`` (None: not pinned), each under ``timeout`` seconds; if one fails or
    times out, start again once from scratch (the run's checkpoints removed, not resumed
    from a bad state). True on success. ``say``: the progress printer (default: print)."""
    say = say or _log
    run_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, DSLAM_CPUS="all")  # the affinity below already is one CPU
    pin = (lambda: os.sched_setaffinity(0, {cpu})) if cpu is not None else None
    for attempt in (1, 2):
        ok = True
        with open(run_dir / "log.txt", "a") as fh:
            for cmd in cmds:
                fh.write(f"$ {' '.join(cmd)}\n")
                fh.flush()
                try:
                    rc = subprocess.run(
                        cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, preexec_fn=pin, timeout=timeout
                    ).returncode
                except subprocess.TimeoutExpired:
                    fh.write(f"TIMEOUT after {timeout} s\n")
                    rc = -1
                if rc != 0:
                    ok = False
                    break
        if ok:
            return True
        say(f"{label}: attempt {attempt} failed (see {run_dir / 'log.txt'})")
        if attempt == 1:  # a fresh start, not a resume of a bad state
            for f in ("last.eqx", "checkpoint.eqx"):
                (run_dir / f).unlink(missing_ok=True)
    return False


def run_pool(jobs: list, n_jobs: int, run, label, say=None) -> list:
    """``run(job, cpu)`` for every job, ``n_jobs`` at a time: thread i takes jobs off a queue
    and runs them on CPU ``i`` (``cpu`` None with one thread: not pinned), logging a start and
    an end line per job (``label(job)``). Returns the results in the order of ``jobs``."""
    say = say or _log
    cpus = sorted(os.sched_getaffinity(0))
    todo: queue.Queue = queue.Queue()
    for i, job in enumerate(jobs):
        todo.put((i, job))
    results: list = [None] * len(jobs)
    t0, n_done, lock = time.time(), [0], threading.Lock()

    def worker(w):
        cpu = cpus[w % len(cpus)] if n_jobs > 1 else None
        while True:
            try:
                i, job = todo.get_nowait()
            except queue.Empty:
                return
            say(f"{label(job)}: start on CPU {cpu} ({time.time() - t0:.0f} s)")
            results[i] = run(job, cpu)
            with lock:
                n_done[0] += 1
                say(
                    f"{label(job)}: {'done' if results[i] else 'FAILED'} ({n_done[0]}/{len(jobs)}, "
                    f"{time.time() - t0:.0f} s)"
                )

    threads = [threading.Thread(target=worker, args=(w,)) for w in range(n_jobs)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    return results


def parse_run_options(ap: argparse.ArgumentParser, argv, out_default: str = "results"):
    """Add the runner's options (--jobs, --timeout, --out) to ``ap`` and parse ``argv``."""
    ap.add_argument(
        "--jobs", type=int, default=min(2, len(os.sched_getaffinity(0))), help="runs side by side, one CPU each"
    )
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds per command before it is re-run")
    ap.add_argument("--out", default=out_default)
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error("--jobs must be >= 1")
    return args
