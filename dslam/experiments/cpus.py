"""How many CPUs XLA may use: process affinity, set before JAX starts its backend.

XLA:CPU runs the independent operations of a program concurrently on a thread pool
with one thread per CPU the process may use. A filter scan is thousands of tiny
operations inside loops; on a small shared machine handing them between threads
costs more than it gains. On the 2-core machine this repository is developed on
(float64, ``configs/sim.yaml``) the forward run takes 30 ms pinned to one CPU and
50-65 ms unpinned, where two threads are busy; a 32-point vmap-batched run takes
0.53 s pinned and 0.94 s unpinned. A single-threaded process also times the same
from run to run, which benchmarks need.

``pin_cpus`` restricts the process to ``n`` CPUs (``DSLAM_CPUS=n``; ``all`` keeps
every CPU). The benchmark scripts and ``dslam sweep`` call it with a default of 1;
to use several cores for a sweep, give it worker processes (``dslam sweep --workers
N``, :mod:`dslam.experiments.workers`) or run several processes (docs/sweeps.md).
"""

from __future__ import annotations

import os
from typing import Optional

ENV = "DSLAM_CPUS"

#: The CPUs this process was allowed before :func:`pin_cpus` narrowed it (None: never
#: narrowed), so that :mod:`dslam.experiments.workers` can spread workers over them.
_ALLOWED_BEFORE_PIN: Optional[list] = None


def allowed_cpus() -> list:
    """CPUs this process may use, as before any :func:`pin_cpus` (empty if unknown: not Linux)."""
    if _ALLOWED_BEFORE_PIN is not None:
        return list(_ALLOWED_BEFORE_PIN)
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return []


def _current_cpu() -> Optional[int]:
    """The CPU this process last ran on (Linux /proc), or None."""
    try:
        with open("/proc/self/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return int(fields[36])  # field 39 of stat(5); fields[0] is field 3
    except (OSError, IndexError, ValueError):
        return None


def parse_cpus(value, source: str = ENV) -> Optional[int]:
    """``"all"`` / ``""`` -> None (no limit); a positive integer -> that many CPUs."""
    text = str(value).strip().lower()
    if text in ("", "all", "0"):
        return None
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 1:
        raise ValueError(f"{source}={value!r}: expected a positive number of CPUs or 'all'")
    return n


def pin_cpus(default="1", environ=None, slot: Optional[int] = None) -> Optional[list]:
    """Restrict this process to ``$DSLAM_CPUS`` (else ``default``) CPUs, before JAX's backend starts.

    The CPUs are taken from those the process may use, starting at CPU ``slot * n``
    when ``slot`` is given (process ``slot`` of several on one host), else at the one
    it runs on (so that processes started side by side tend to differ). Returns the
    CPU list, or None when nothing was changed: no limit asked, fewer CPUs asked than
    not already allowed, no ``os.sched_setaffinity`` (not Linux), or JAX's backend is
    already initialised (its thread pool is sized; too late).
    """
    env = os.environ if environ is None else environ
    n = parse_cpus(env.get(ENV, default))
    if n is None or not hasattr(os, "sched_setaffinity"):
        return None
    try:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():
            return None
    except (ImportError, AttributeError):
        pass
    allowed = sorted(os.sched_getaffinity(0))
    if n >= len(allowed):
        return None
    cur = _current_cpu()
    if slot is not None:
        start = (slot * n) % len(allowed)
    else:
        start = allowed.index(cur) if cur in allowed else 0
    cpus = [allowed[(start + k) % len(allowed)] for k in range(n)]
    global _ALLOWED_BEFORE_PIN
    if _ALLOWED_BEFORE_PIN is None:
        _ALLOWED_BEFORE_PIN = allowed
    os.sched_setaffinity(0, cpus)
    return cpus


def add_cpus_argument(parser, default: str = "1") -> None:
    """``--cpus N|all`` for a script (default: ``$DSLAM_CPUS``, else ``default``)."""
    parser.add_argument(
        "--cpus",
        default=None,
        metavar="N|all",
        help=f"CPUs XLA may use (default ${ENV}, else {default}; 'all' = no limit)",
    )


def pin_from_arg(value: Optional[str], default: str = "1", slot: Optional[int] = None) -> Optional[list]:
    """:func:`pin_cpus` with a script's ``--cpus`` value (None: the environment / default)."""
    env = dict(os.environ)
    if value is not None:
        env[ENV] = value
    return pin_cpus(default, environ=env, slot=slot)
