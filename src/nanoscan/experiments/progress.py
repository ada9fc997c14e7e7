"""A plain progress display for long pipelines (stderr, one line per event)."""
from __future__ import annotations

import sys
import time


class Progress:
    """Print numbered steps with elapsed time to ``stream`` (stderr by default)."""

    def __init__(self, total: int, stream=None, enabled: bool = True):
        self.total = total
        self.n = 0
        self.t0 = time.perf_counter()
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self._step_t0 = self.t0

    def elapsed(self) -> float:
        """Seconds since the start."""
        return time.perf_counter() - self.t0

    def step(self, title: str) -> None:
        """Announce the next step."""
        self.n += 1
        self._step_t0 = time.perf_counter()
        self._print(f"[{self.n}/{self.total}] {title} ...")

    def done(self, detail: str = "") -> None:
        """Close the current step with its duration and a short result."""
        dt = time.perf_counter() - self._step_t0
        self._print(f"      done in {dt:.1f} s{': ' + detail if detail else ''}")

    def note(self, text: str) -> None:
        """Print an indented remark."""
        self._print(f"      {text}")

    def _print(self, text: str) -> None:
        if self.enabled:
            print(f"{self.elapsed():6.1f}s {text}", file=self.stream, flush=True)
