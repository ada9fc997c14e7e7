"""nanoscan.progress: shown on a terminal (a pty, or a stream that says it is one), silent otherwise or when quiet."""
import io
import os
import subprocess
import sys

import pytest

from nanoscan import progress


class FakeTerminal(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture(autouse=True)
def _quiet_after():
    yield
    progress.configure(enabled=False)


def _run_tasks():
    with progress.task("sweep", total=4, unit="points", start=1) as t:
        for _ in range(3):
            t.advance()
        progress.say("[1/2] first step: done")
        with progress.task("inner", total=2, unit="frequencies") as inner:
            inner.advance(2)


def test_a_terminal_sees_the_step_its_points_rate_and_eta():
    term = FakeTerminal()
    progress.configure(enabled=None, stream=term)
    assert progress.is_enabled()
    _run_tasks()
    text = term.getvalue()
    assert "sweep  [" in text and "4/4 points" in text and "points/s  ETA 0:00" in text
    assert "sweep > inner  [####################] 2/2 frequencies" in text
    assert "[1/2] first step: done\n" in text           # a said line is kept (ends with a newline)
    assert text.endswith("\r")                          # the last task line is cleared, not left


def test_a_stream_that_is_not_a_terminal_gets_nothing():
    stream = io.StringIO()
    progress.configure(enabled=None, stream=stream)
    assert not progress.is_enabled()
    _run_tasks()
    assert stream.getvalue() == ""


def test_quiet_silences_a_terminal():
    term = FakeTerminal()
    progress.configure(enabled=False, stream=term)
    _run_tasks()
    assert term.getvalue() == ""


def test_rate_counts_only_this_runs_points():
    t = progress.task("resumed", total=100, unit="points", start=40)
    t.t0 -= 2.0                       # two seconds ago
    t.advance(10)
    assert t.done == 50 and t.rate() == pytest.approx(5.0, rel=0.05)
    assert "50/100 points" in t.line() and "ETA 0:10" in t.line()   # 50 left at 5 points/s


def test_the_cli_shows_progress_on_a_pty_and_not_on_a_pipe_or_with_quiet(tmp_path):
    pty = pytest.importorskip("pty")
    code = ("from nanoscan.cli import main; import sys; "
            "sys.exit(main(sys.argv[1:]))")
    args = [sys.executable, "-c", code, "stage", "frf", "yong2009", "--out", str(tmp_path / "f.csv"), "--points", "50"]

    def on_pty(extra):
        leader, follower = pty.openpty()
        p = subprocess.run(args + extra, stdout=subprocess.PIPE, stderr=follower, timeout=120)
        os.close(follower)
        chunks = []
        while True:
            try:
                data = os.read(leader, 65536)
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
        os.close(leader)
        assert p.returncode == 0
        return b"".join(chunks).decode()

    assert "stage FRF" in on_pty([])
    assert on_pty(["--quiet"]) == ""
    piped = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert piped.returncode == 0 and piped.stderr == ""
