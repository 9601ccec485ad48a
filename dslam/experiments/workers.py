"""A pool of worker processes, one per CPU, for the chunks of a sweep.

XLA:CPU gains little from a second core inside one filter run (its operations are
tiny, see :mod:`dslam.experiments.cpus`), and several JAX devices in one process
did not run concurrently on the 2-core development machine (``sweep_bench.py
--devices 2``: 1.38 s against 1.48 s on one device). Separate processes, each pinned
to its own CPU, do: :class:`WorkerPool` starts ``n`` of them (``spawn``, so each
has its own JAX runtime), hands each free worker the next task, and yields the
results as they arrive, so a slower core simply takes fewer chunks.

A task is a picklable call ``fn(*args)`` of a module-level function; workers keep
their module state between tasks (the sweep's compiled evaluators and data). An
exception in a worker is raised in the parent as :class:`WorkerError` with the
worker's traceback; a worker that dies (killed, out of memory) is reported the
same way. ``close()`` (or leaving the ``with`` block) stops the workers; on an
exception or Ctrl-C in the parent they are terminated.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import traceback
from typing import Callable, Iterator, Optional, Sequence

from dslam.experiments.batch import xla_cpu_tuning
from dslam.experiments.cpus import allowed_cpus


class WorkerError(RuntimeError):
    """A task failed in a worker process (the message holds the worker's traceback)."""


def _worker_main(wid: int, cpu: Optional[int], inbox, outbox) -> None:
    # Ctrl-C reaches the whole process group: only the parent acts on it (it terminates
    # the workers and keeps the finished chunks), so a worker does not die mid-result.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})  # before JAX starts: one CPU, one XLA thread
    os.environ["DSLAM_CPUS"] = "all"  # already pinned: nothing below narrows it again
    xla_cpu_tuning()
    while True:
        item = inbox.get()
        if item is None:
            return
        tid, fn, args = item
        try:
            outbox.put((wid, tid, True, fn(*args)))
        except BaseException:  # noqa: BLE001 - reported to the parent, which raises it
            outbox.put((wid, tid, False, traceback.format_exc()))


class WorkerPool:
    """``n`` worker processes pinned to ``cpus`` (default: the CPUs this process was allowed
    before :func:`dslam.experiments.cpus.pin_cpus` narrowed it), one CPU each."""

    def __init__(self, n: int, cpus: Optional[Sequence[int]] = None):
        if n < 1:
            raise ValueError(f"workers: expected at least 1, got {n}")
        avail = list(cpus) if cpus is not None else allowed_cpus()
        self.cpus = [avail[i % len(avail)] for i in range(n)] if avail else [None] * n
        ctx = mp.get_context("spawn")
        self._outbox = ctx.Queue()
        self._inboxes = [ctx.Queue() for _ in range(n)]
        self._procs = [
            ctx.Process(
                target=_worker_main,
                args=(w, self.cpus[w], self._inboxes[w], self._outbox),
                daemon=True,
                name=f"dslam-worker-{w}",
            )
            for w in range(n)
        ]
        for p in self._procs:
            p.start()

    @property
    def size(self) -> int:
        return len(self._procs)

    def map(self, fn: Callable, arg_tuples: Sequence[tuple]) -> Iterator:
        """Yield ``fn(*args)`` for every tuple, in the order they finish; each free worker gets the next."""
        todo = list(enumerate(arg_tuples))[::-1]
        busy = {}
        try:
            for w in range(self.size):
                if todo:
                    tid, args = todo.pop()
                    self._inboxes[w].put((tid, fn, args))
                    busy[w] = tid
            while busy:
                wid, tid, ok, value = self._get()
                del busy[wid]
                if not ok:
                    raise WorkerError(f"task {tid} failed in worker {wid} (CPU {self.cpus[wid]}):\n{value}")
                if todo:
                    nxt, args = todo.pop()
                    self._inboxes[wid].put((nxt, fn, args))
                    busy[wid] = nxt
                yield value
        except BaseException:
            self.terminate()
            raise

    def _get(self):
        while True:
            try:
                return self._outbox.get(timeout=1.0)
            except queue.Empty:
                dead = [(w, p.exitcode) for w, p in enumerate(self._procs) if not p.is_alive()]
                if dead:
                    w, code = dead[0]
                    raise WorkerError(f"worker {w} (CPU {self.cpus[w]}) died with exit code {code}") from None

    def close(self) -> None:
        """Stop the workers after their current task."""
        for q in self._inboxes:
            q.put(None)
        for p in self._procs:
            p.join(timeout=30)
        self.terminate()

    def terminate(self) -> None:
        for p in self._procs:
            if p.is_alive():
                p.terminate()
        for p in self._procs:
            p.join(timeout=5)

    def __enter__(self) -> "WorkerPool":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.terminate()
