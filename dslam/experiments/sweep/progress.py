"""The sweep's progress bar (stderr): points done, rate, time left."""

from __future__ import annotations

import sys
import time


class Progress:
    """``[sweep] 64/256 points  25%  ETA 0:00:31`` on stderr (carriage return on a terminal)."""

    def __init__(self, total: int, done: int = 0, stream=None, enabled: bool = True):
        self.total, self.done, self.start_done = total, done, done
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.tty = getattr(self.stream, "isatty", lambda: False)()

    @staticmethod
    def _hms(seconds: float) -> str:
        s = int(round(seconds))
        return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"

    def line(self) -> str:
        pct = 100.0 * self.done / self.total if self.total else 100.0
        new = self.done - self.start_done
        if self.done >= self.total:
            eta = f"done in {self._hms(time.perf_counter() - self.t0)}"
        elif new > 0:
            rate = new / (time.perf_counter() - self.t0)
            eta = f"ETA {self._hms((self.total - self.done) / rate)}"
        else:
            eta = "ETA -:--:--"
        return f"[sweep] {self.done}/{self.total} points  {pct:3.0f}%  {eta}"

    def update(self, done: int) -> None:
        self.done = done
        if not self.enabled:
            return
        end = "\n" if (not self.tty or self.done >= self.total) else ""
        self.stream.write(("\r" if self.tty else "") + self.line() + end)
        self.stream.flush()

    def note(self, text: str) -> None:
        if self.enabled:
            self.stream.write(("\n" if self.tty and 0 < self.done < self.total else "") + text + "\n")
            self.stream.flush()
