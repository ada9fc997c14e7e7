"""One progress facility for every command: the step it is in, with its points, on stderr.

Library code reports what it is doing; the CLI decides whether anybody sees it::

    from nanoscan import progress

    with progress.task("mu upper bound", total=len(freqs), unit="frequencies") as t:
        for f in freqs:
            ...
            t.advance()

Tasks nest (``identify`` > ``subspace fit`` > ``order 12``); the innermost one is shown. Output
goes to stderr, redrawn in place, and only when stderr is a terminal; ``configure(enabled=False)``
(the CLI's ``--quiet``) silences it. A library call outside the CLI shows nothing unless a caller
configured it: importing nanoscan never writes to a terminal by itself.
"""
from __future__ import annotations

import sys
import time

_config = {"enabled": False, "stream": None}
_stack: list["Task"] = []


def configure(*, enabled: bool | None = None, stream=None) -> None:
    """Set where progress goes: ``enabled`` None means "when the stream is a terminal"."""
    stream = stream if stream is not None else sys.stderr
    if enabled is None:
        enabled = bool(getattr(stream, "isatty", lambda: False)())
    _config["enabled"], _config["stream"] = bool(enabled), stream


def is_enabled() -> bool:
    """True if progress is being shown."""
    return bool(_config["enabled"])


class Task:
    """One step of work: its name, and ``done``/``total`` points where it has them."""

    def __init__(self, name: str, total: int | None = None, unit: str = ""):
        self.name, self.total, self.unit = name, total, unit
        self.done = 0
        self.t0 = time.perf_counter()
        self._last_draw = 0.0

    def __enter__(self) -> "Task":
        _stack.append(self)
        self._draw(force=True)
        return self

    def __exit__(self, *exc) -> None:
        if _stack and _stack[-1] is self:
            _stack.pop()
        if _stack:
            _stack[-1]._draw(force=True)
        else:
            _clear()

    def advance(self, n: int = 1) -> None:
        """Count ``n`` more points done."""
        self.done += n
        self._draw()

    def note(self, text: str) -> None:
        """Show ``text`` beside the step's name (e.g. the current order or gamma)."""
        self.name_detail = text
        self._draw(force=True)

    def line(self) -> str:
        """Return the text shown for this step."""
        path = " > ".join(t.name for t in _stack) if self in _stack else self.name
        parts = [path]
        if self.total:
            parts.append(f"{self.done}/{self.total} {self.unit}".rstrip())
        elif self.done:
            parts.append(f"{self.done} {self.unit}".rstrip())
        detail = getattr(self, "name_detail", "")
        if detail:
            parts.append(detail)
        parts.append(f"{time.perf_counter() - self.t0:.1f} s")
        return "  ".join(parts)

    def _draw(self, force: bool = False) -> None:
        if not _config["enabled"] or not _stack or _stack[-1] is not self:
            return
        now = time.perf_counter()
        if not force and now - self._last_draw < 0.2:
            return
        self._last_draw = now
        stream = _config["stream"] or sys.stderr
        width = 120
        stream.write("\r" + self.line()[:width].ljust(width)[:width] + "\r")
        stream.flush()


def _clear() -> None:
    if _config["enabled"]:
        stream = _config["stream"] or sys.stderr
        stream.write("\r" + " " * 120 + "\r")
        stream.flush()


def task(name: str, total: int | None = None, unit: str = "") -> Task:
    """Return a ``Task`` context for a step named ``name`` of ``total`` ``unit`` (e.g. "points")."""
    return Task(name, total, unit)


def say(text: str) -> None:
    """Print one finished-step line (kept on screen) when progress is shown."""
    if _config["enabled"]:
        stream = _config["stream"] or sys.stderr
        stream.write("\r" + " " * 120 + "\r" + text + "\n")
        stream.flush()
