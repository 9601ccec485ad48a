"""Stalled-training detection for ``dslam train`` (README, Known problems: long CPU
trainings hung inside XLA with every thread asleep, a deadlock of its thread pool whose
cause is removed; this guards against that and any other hang).

The training loop calls ``beat(what)`` at every optimiser step and around every
validation run. Two ways to act on a stall (no beat for ``timeout_s`` seconds; after a
beat that names a compile, ``... (compiling)``, :data:`COMPILE_SLACK` times that, since a
cold XLA compile on a loaded machine can take longer than a step ever does):

* :class:`Watchdog` (in the training process): a daemon thread that, on a stall, calls
  ``on_stall(message)``; the CLI's handler prints the message and ends the process with
  :data:`EXIT_STALLED`. The checkpoints written so far are complete files (atomic
  writes), so ``--resume`` continues from the last finished epoch.
* :func:`supervise` (``dslam train --restarts N``): runs the training in a child process
  that writes a heartbeat file at every beat; a child whose file goes stale is killed,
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
#: How many times ``timeout_s`` the silence after a ``(compiling)`` beat may last.
COMPILE_SLACK = 4.0


def slack_of(what: str) -> float:
    """The factor on ``timeout_s`` for the silence that follows the beat ``what``."""
    return COMPILE_SLACK if what.endswith("(compiling)") else 1.0


class Heartbeat:
    """Last sign of life of a training loop: ``beat(what)`` records ``state`` = (time, what,
    slack) of the beat; with ``path`` it also writes that file (at most once a second, and at once
    when the slack changes): its content is the slack of the last beat, its age the
    silence, for :func:`supervise` in another process."""

    def __init__(self, path: Optional[str] = None):
        self.path = None if path is None else Path(path)
        # (time, what, slack) of the last beat, one tuple so that the watchdog thread never
        # pairs one beat's time with another's slack; the start of a process imports and compiles
        self.state = (time.monotonic(), "starting", COMPILE_SLACK)
        self._touched, self._written = -1e9, None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._write()

    def _write(self) -> None:
        t, _, slack = self.state
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(f"{slack:g}\n")
        os.replace(tmp, self.path)  # a new file each time: its time and content always match
        self._touched, self._written = t, slack

    def beat(self, what: str) -> None:
        t, slack = time.monotonic(), slack_of(what)
        self.state = (t, what, slack)
        if self.path is not None and (t - self._touched >= 1.0 or slack != self._written):
            self._write()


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
            t, what, slack = self.hb.state  # one read: a beat in between cannot mix two beats
            if time.monotonic() - t > self.timeout_s * slack:
                self.fired = True
                self.on_stall(stall_message(self.timeout_s * slack, what, self.hint))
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
    the first time); when the heartbeat file is older than ``timeout_s`` times the slack
    written in it (see :class:`Heartbeat`), kill it, and when it is killed or exits with
    :data:`EXIT_STALLED`, start it again, resuming when ``can_resume()`` (a
    ``last.eqx`` exists), at most ``restarts`` times. Returns the last child's exit status
    (:data:`EXIT_STALLED` if the restarts ran out)."""
    attempt = 0
    while True:
        Path(heartbeat_path).write_text(f"{COMPILE_SLACK:g}\n")  # until the child's first beat
        proc = subprocess.Popen(list(child_argv(resume, heartbeat_path)))
        stalled = False
        while proc.poll() is None:
            time.sleep(poll_s)
            age, slack = _heartbeat_file(heartbeat_path)
            if age > timeout_s * slack:
                stalled = True
                proc.kill()
                proc.wait()
                log(
                    stall_message(
                        timeout_s * slack,
                        f"heartbeat file {heartbeat_path} {age:.0f} s old",
                        "The child process was killed.",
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


def _heartbeat_file(path: str) -> tuple:
    """(age in seconds, slack) of a heartbeat file; (0, 1) while it cannot be read."""
    try:
        with open(path) as fh:  # one open file: its time and content are of the same write
            age = time.time() - os.fstat(fh.fileno()).st_mtime
            text = fh.read().strip()
    except OSError:
        return 0.0, 1.0
    try:
        return age, max(1.0, float(text))
    except ValueError:  # an older child that only touched the file
        return age, 1.0
