"""Memory a request will need, checked against a limit before anything is allocated.

Every command estimates the memory of what it is asked to do from its arguments and the size
of its input (``estimate`` in bytes), and calls :func:`check_memory` before the work. The limit
is, by default, half of the memory the machine has available now (``MemAvailable`` of
``/proc/meminfo``); ``NANOSCAN_MAX_MEMORY`` (e.g. ``8G``, ``512M``, ``2e9``) or the CLI's
``--max-memory`` set it instead. A request above the limit is refused in one line that gives
the estimate and the limit (``MemoryLimitError``, exit 2), never a traceback after minutes.
"""
from __future__ import annotations

import os
import re

from nanoscan.errors import MemoryLimitError

#: Fraction of the available memory one nanoscan process may plan to use by default.
DEFAULT_FRACTION = 0.5
ENV = "NANOSCAN_MAX_MEMORY"
_UNITS = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}
_limit_override: list = []


def parse_size(text: str, what: str = ENV) -> int:
    """Return the bytes of a size such as ``8G``, ``512M``, ``2e9`` or ``1.5GiB``.

    Raises
    ------
    MemoryLimitError
        Not a positive size (one line naming ``what`` and the bad value).
    """
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKmMgGtT]?)(?:i?[bB])?\s*", str(text))
    if not m:
        raise MemoryLimitError(f"{what} must be a size in bytes such as 8G, 512M or 2e9; got {text!r}")
    value = float(m.group(1)) * _UNITS[m.group(2).lower()]
    if not value >= 1:
        raise MemoryLimitError(f"{what} must be at least 1 byte; got {text!r}")
    return int(value)


def available_bytes() -> int:
    """Return the memory available to new allocations now [bytes] (MemAvailable, else physical)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))
    except (ValueError, OSError, AttributeError):   # not POSIX: no limit can be derived
        return 2**62


def set_limit(limit_bytes: int | None) -> None:
    """Set the limit for this process (the CLI's ``--max-memory``); None restores the default."""
    _limit_override[:] = [] if limit_bytes is None else [int(limit_bytes)]


def memory_limit() -> tuple[int, str]:
    """Return (limit in bytes, where it comes from)."""
    if _limit_override:
        return _limit_override[0], "--max-memory"
    env = os.environ.get(ENV)
    if env is not None and env.strip():
        return parse_size(env), ENV
    return int(DEFAULT_FRACTION * available_bytes()), f"{DEFAULT_FRACTION:.0%} of the available memory"


def fmt_bytes(n: float) -> str:
    """Return ``n`` bytes as a short text (``1.97 GiB``)."""
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if abs(n) >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def check_memory(estimate_bytes: float, what: str) -> None:
    """Refuse a request whose memory estimate exceeds the limit, before anything is allocated.

    Parameters
    ----------
    estimate_bytes : float
        What the request needs at its peak [bytes].
    what : str
        The request, for the message ("identify of 1000000 frequency points at 33 block rows").

    Raises
    ------
    MemoryLimitError
        One line: the request, the estimate, the limit and where the limit comes from.
    """
    limit, source = memory_limit()
    if not estimate_bytes <= limit:
        raise MemoryLimitError(f"{what} needs about {fmt_bytes(estimate_bytes)} of memory; the limit is "
                               f"{fmt_bytes(limit)} ({source}; raise it with --max-memory or {ENV})")
