"""Stalled-training detection for ``dslam train`` (README, Known problems: long CPU
trainings hung inside XLA with every thread asleep, a deadlock of its thread pool whose
cause is removed; this guards against that and any other hang).

The training loop calls ``beat(what)`` at every optimiser step and around every
validation run. Two ways to act on a stall (no beat for ``timeout_s`` seconds):

* :class:`Watchdog` (in the training process): a daemon thread that, on a stall, calls
  ``on_stall(message)``; the CLI's handler prints the message and ends the process with
  :data:`EXIT_STALLED`. The checkpoints written so far are complete files (atomic
  writes), so ``--resume`` continues from the last finished epoch.
* :func:`supervise` (``dslam train --restarts N``): runs the training in a child process
  that touches a heartbeat file at every beat; a child whose file goes stale is killed,
  and the run is started again with ``--resume`` (which reproduces the uninterrupted
  run exactly), at most ``N`` times. This does not depend on the child's Python thread
  getting to run during the hang.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

#: Exit status of a ``dslam train`` that stopped on a stall (EX_TEMPFAIL: try again).
EXIT_STALLED = 75


class Heartbeat:
    """Last sign of life of a training loop: ``beat(what)`` records the time and what was
    being done; with ``path`` it also touches that file (at most once a second)."""

    def __init__(self, path: Optional[str] = None):
        self.path = None if path is None else Path(path)
        self.last = time.monotonic()
        self.what = "starting"
        self._touched = -1e9
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.touch()

    def beat(self, what: str) -> None:
        self.last, self.what = time.monotonic(), what
        if self.path is not None and self.last - self._touched >= 1.0:
            self.path.touch()
            self._touched = self.last

    def silent_for(self) -> float:
        """Seconds since the last beat."""
        return time.monotonic() - self.last


def stall_message(timeout_s: float, what: str, resume_hint: str) -> str:
    return (
        f"dslam train: stalled: no training progress for {timeout_s:g} s (last: {what}), like the XLA "
        f"CPU deadlock in the README's Known problems; the checkpoints written so far are intact. "
        f"{resume_hint}"
    )


class Watchdog:
    """Calls ``on_stall(message)`` once if ``heartbeat`` is silent for ``timeout_s`` seconds.

    Use as a context manager around the training; ``poll_s`` is how often it looks."""

    def __init__(
        self,
        heartbeat: Heartbeat,
        timeout_s: float,
        on_stall: Callable[[str], None],
        resume_hint: str = "Continue with --resume.",
        poll_s: Optional[float] = None,
    ):
        if timeout_s <= 0:
            raise ValueError(f"Watchdog: timeout_s must be > 0, got {timeout_s}")
        self.hb, self.timeout_s, self.on_stall, self.hint = heartbeat, float(timeout_s), on_stall, resume_hint
        self.poll_s = min(5.0, self.timeout_s / 10.0) if poll_s is None else float(poll_s)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dslam-watchdog", daemon=True)
        self.fired = False

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            if self.hb.silent_for() > self.timeout_s:
                self.fired = True
                self.on_stall(stall_message(self.timeout_s, self.hb.what, self.hint))
                return

    def __enter__(self) -> "Watchdog":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def exit_on_stall(message: str) -> None:
    """The CLI's stall handler: the message on stderr, then the process ends with
    :data:`EXIT_STALLED` (``os._exit``: the main thread is stuck and cannot unwind)."""
    print(message, file=sys.stderr, flush=True)
    os._exit(EXIT_STALLED)


def supervise(
    child_argv: Callable[[bool, str], Sequence[str]],
    restarts: int,
    timeout_s: float,
    can_resume: Callable[[], bool],
    heartbeat_path: str,
    log: Callable[[str], None] = print,
    poll_s: float = 1.0,
    resume: bool = False,
) -> int:
    """Run ``child_argv(resume, heartbeat_path)`` as a child process (``resume`` as given
    the first time); kill it when the heartbeat file is older than ``timeout_s`` (or when it
    exits with :data:`EXIT_STALLED`) and start it again, resuming when ``can_resume()`` (a
    ``last.eqx`` exists), at most ``restarts`` times. Returns the last child's exit status
    (:data:`EXIT_STALLED` if the restarts ran out)."""
    attempt = 0
    while True:
        Path(heartbeat_path).touch()
        proc = subprocess.Popen(list(child_argv(resume, heartbeat_path)))
        stalled = False
        while proc.poll() is None:
            time.sleep(poll_s)
            try:
                age = time.time() - os.path.getmtime(heartbeat_path)
            except OSError:
                age = 0.0
            if age > timeout_s:
                stalled = True
                proc.kill()
                proc.wait()
                log(
                    stall_message(
                        timeout_s, f"heartbeat file {heartbeat_path} {age:.0f} s old", "The child process was killed."
                    )
                )
        rc = proc.returncode
        if not stalled and rc != EXIT_STALLED:
            return rc
        if attempt == restarts:
            log(
                f"dslam train: stalled {attempt + 1} time(s), no restarts left (--restarts {restarts}); "
                f"continue with --resume"
            )
            return EXIT_STALLED
        attempt += 1
        resume = can_resume()
        log(
            f"dslam train: restart {attempt} of {restarts}"
            f"{' with --resume (the same numbers as an uninterrupted run)' if resume else ' from the start'}"
        )
