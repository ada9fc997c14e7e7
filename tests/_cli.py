"""Run ``nanoscan ARGS`` for a test, as the user's shell would, and return a CompletedProcess.

By default the command runs in this process (``nanoscan.cli.main`` with stdout and stderr
captured): a subprocess pays ~2 s of interpreter and library start-up per call, which made most
of the suite's time. ``NANOSCAN_TEST_SUBPROCESS=1`` runs every call as a real subprocess
(``python -m nanoscan``); tests that need a process of their own (kills, interrupts, pipes,
environment) use subprocess directly.
"""
from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys

SUBPROCESS = os.environ.get("NANOSCAN_TEST_SUBPROCESS", "") not in ("", "0")


def run_nanoscan(*args, cwd=None, timeout=600) -> subprocess.CompletedProcess:
    """Return the CompletedProcess of ``nanoscan ARGS`` (exit code, stdout, stderr as text)."""
    argv = [str(a) for a in args]
    if SUBPROCESS:
        return subprocess.run([sys.executable, "-m", "nanoscan", *argv], capture_output=True, text=True,
                              cwd=cwd, timeout=timeout)
    from nanoscan import cli  # imported at the call: the subprocess mode needs none of it

    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = cli.main(argv)
            except SystemExit as exc:  # argparse's usage errors and --help
                rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    finally:
        os.chdir(old)
    return subprocess.CompletedProcess(["nanoscan", *argv], rc, out.getvalue(), err.getvalue())
