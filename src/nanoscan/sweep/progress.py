"""A one-line progress bar with rate and ETA, on stderr (redrawn in place on a terminal)."""
from __future__ import annotations

import sys
import time


class Progress:
    """Progress of ``total`` points of which ``done`` were finished before this run."""

    def __init__(self, total: int, done: int = 0, *, stream=None, enabled: bool = True, width: int = 30):
        self.total, self.start_done, self.done = total, done, done
        self.stream = stream if stream is not None else sys.stderr
        self.enabled, self.width = enabled, width
        self.t0 = time.perf_counter()
        self._last = 0.0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def line(self) -> str:
        """Return the bar text: ``[####......] 120/1000 points  12.3 points/s  ETA 1:11``."""
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        el = time.perf_counter() - self.t0
        new = self.done - self.start_done
        rate = new / el if el > 0 else 0.0
        left = self.total - self.done
        eta = f"{int(left / rate) // 60}:{int(left / rate) % 60:02d}" if rate > 0 else "--:--"
        return f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} points  {rate:.1f} points/s  ETA {eta}"

    def update(self, n: int) -> None:
        """Count ``n`` more finished points and redraw (at most 5 times a second off a terminal: every 10 %)."""
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.tty:
            if now - self._last > 0.2 or self.done >= self.total:
                self.stream.write("\r" + self.line())
                self.stream.flush()
                self._last = now
        elif self.total and (self.done * 10 // self.total) != ((self.done - n) * 10 // self.total):
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def close(self) -> None:
        """End the bar's line."""
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()
