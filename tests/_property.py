"""What every property test of a reader checks (tests/test_*_property.py): an outcome is a valid
result or one of nanoscan's errors with a one-line message; never another exception or a hang."""
import signal
from contextlib import contextmanager

from nanoscan.errors import NanoscanError

ALLOWED = (NanoscanError, FileNotFoundError)
HANG_S = 10


@contextmanager
def no_hang(seconds: int = HANG_S):
    """Fail the test if the body takes more than ``seconds`` (SIGALRM)."""
    def boom(*_):
        raise AssertionError(f"a reader took more than {seconds} s on one input")
    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def check_message(exc: BaseException, max_chars: int = 2000) -> None:
    """Assert that ``exc`` carries a non-empty one-line message of at most ``max_chars``."""
    msg = str(exc)
    assert msg.strip(), f"{type(exc).__name__} without a message"
    assert "\n" not in msg, f"{type(exc).__name__} message is not one line: {msg[:300]!r}"
    assert len(msg) < max_chars, f"{type(exc).__name__} message of {len(msg)} characters"


def outcome(fn, *args, on_valid=None, on_error=None, **kw):
    """Return ``fn(*args, **kw)``, or None after an allowed one-line error; fail on anything else."""
    with no_hang():
        try:
            out = fn(*args, **kw)
        except ALLOWED as exc:
            if on_error:
                on_error(exc)
            check_message(exc)
            return None
    if on_valid:
        on_valid()
    return out
