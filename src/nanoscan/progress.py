"""One progress facility for every command: the step it is in, with its points, on stderr.

Library code reports what it is doing; the CLI decides whether anybody sees it::

    from nanoscan import progress

    with progress.task("mu upper bound", total=len(freqs), unit="frequencies") as t:
        for f in freqs:
            ...
            t.advance()

Tasks nest (``identify`` > ``subspace fit`` > ``order 12``); the innermost one is shown, with
its points done, their rate and the time left where it has a total
(``sweep  [######......] 120/400 points  12.3 points/s  ETA 0:23  9.8 s``). Output goes to
stderr, redrawn in place, and only when stderr is a terminal; ``configure(enabled=False)`` (the
CLI's ``--quiet``) silences it. ``say`` keeps a finished step's line on screen. A library call
outside the CLI shows nothing unless a caller configured it: importing nanoscan never writes to
a terminal by itself.
"""
from __future__ import annotations

import shutil
import sys
import time

_config = {"enabled": False, "stream": None}
_stack: list["Task"] = []
#: Seconds between two redraws of the same task.
REDRAW_S = 0.2
BAR_WIDTH = 20


def configure(*, enabled: bool | None = None, stream=None) -> None:
    """Set where progress goes: ``enabled`` None means "when the stream is a terminal"."""
    stream = stream if stream is not None else sys.stderr
    if enabled is None:
        enabled = bool(getattr(stream, "isatty", lambda: False)())
    _config["enabled"], _config["stream"] = bool(enabled), stream


def is_enabled() -> bool:
    """True if progress is being shown."""
    return bool(_config["enabled"])


def _clock(seconds: float) -> str:
    s = int(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Task:
    """One step of work: its name, and ``done``/``total`` points where it has them.

    ``start`` points were done before this run (a resumed sweep): they count in ``done`` but
    not in the rate.
    """

    def __init__(self, name: str, total: int | None = None, unit: str = "", start: int = 0):
        self.name, self.total, self.unit = name, total, unit
        self.start = self.done = int(start)
        self.detail = ""
        self.t0 = time.perf_counter()
        self._last_draw = 0.0

    def __enter__(self) -> "Task":
        _stack.append(self)
        self._draw(force=True)
        return self

    def __exit__(self, *exc) -> None:
        if self in _stack:
            del _stack[_stack.index(self):]
        if _stack:
            _stack[-1]._draw(force=True)
        else:
            _clear()

    def advance(self, n: int = 1) -> None:
        """Count ``n`` more points done."""
        self.done += n
        self._draw(force=self.total is not None and self.done >= self.total)

    def note(self, text: str) -> None:
        """Show ``text`` beside the step's name (e.g. the current order or gamma)."""
        self.detail = text
        self._draw(force=True)

    def elapsed(self) -> float:
        """Seconds since the task began."""
        return time.perf_counter() - self.t0

    def rate(self) -> float:
        """Points per second done by this run (0 before the first)."""
        el = self.elapsed()
        return (self.done - self.start) / el if el > 0 else 0.0

    def line(self) -> str:
        """Return the text shown for this step."""
        path = " > ".join(t.name for t in _stack[:_stack.index(self) + 1]) if self in _stack else self.name
        parts = [path]
        if self.total:
            fill = min(BAR_WIDTH, int(round(BAR_WIDTH * self.done / self.total)))
            parts.append(f"[{'#' * fill}{'.' * (BAR_WIDTH - fill)}] {self.done}/{self.total} {self.unit}".rstrip())
            rate = self.rate()
            if rate > 0:
                left = max(0, self.total - self.done) / rate
                parts.append(f"{rate:.3g} {self.unit or 'points'}/s  ETA {_clock(left)}")
        elif self.done:
            parts.append(f"{self.done} {self.unit}".rstrip())
        if self.detail:
            parts.append(self.detail)
        parts.append(f"{self.elapsed():.1f} s")
        return "  ".join(parts)

    def _draw(self, force: bool = False) -> None:
        if not _config["enabled"] or not _stack or _stack[-1] is not self:
            return
        now = time.perf_counter()
        if not force and now - self._last_draw < REDRAW_S:
            return
        self._last_draw = now
        _write("\r" + self.line()[:_width()].ljust(_width()) + "\r")


def _width() -> int:
    """Columns a progress line may use: the terminal's less one (a full line would wrap)."""
    return max(20, min(160, shutil.get_terminal_size((121, 24)).columns - 1))


def _write(text: str) -> None:
    stream = _config["stream"] or sys.stderr
    try:
        stream.write(text)
        stream.flush()
    except (OSError, ValueError):   # a closed terminal or stream: progress is never worth an error
        _config["enabled"] = False


def _clear() -> None:
    if _config["enabled"]:
        _write("\r" + " " * _width() + "\r")


def task(name: str, total: int | None = None, unit: str = "", start: int = 0) -> Task:
    """Return a ``Task`` context for a step named ``name`` of ``total`` ``unit`` (e.g. "points").

    ``start``: points already done before this run (counted, but not in the rate).
    """
    return Task(name, total, unit, start)


def say(text: str) -> None:
    """Print one finished-step line (kept on screen) when progress is shown; the current task is redrawn below it."""
    if _config["enabled"]:
        _write("\r" + " " * _width() + "\r" + text + "\n")
        if _stack:
            _stack[-1]._draw(force=True)
