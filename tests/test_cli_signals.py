"""Signals at any moment (issue 21 item 5): SIGINT and SIGTERM, from start-up on, give exit 130 /
143, one line on stderr, and leave the old output whole with no staging directory behind."""
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

IMAGE = ["image", "yong2009", "--sample", "grating:pitch=2e-6,height=20e-9", "--pixels", "32", "--out", "img"]
PIPELINE = ["pipeline", "yong2009", "--out", "pl"]


def _run(args, cwd, env=None):
    return subprocess.run([sys.executable, "-m", "nanoscan", *args], cwd=cwd, capture_output=True, text=True,
                          env=env, timeout=600)


def _digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def old_image(tmp_path_factory):
    """A folder with a complete earlier `image` run in img/."""
    cwd = tmp_path_factory.mktemp("signals")
    done = _run(IMAGE, cwd)
    assert done.returncode == 0, done.stderr
    return cwd


@pytest.fixture(scope="module")
def old_pipeline(tmp_path_factory):
    """A folder with a complete earlier `pipeline` run in pl/ (about 25 s)."""
    cwd = tmp_path_factory.mktemp("signals-pl")
    done = _run(PIPELINE, cwd)
    assert done.returncode == 0, done.stderr
    return cwd


def _interpreter_start_s() -> float:
    """The time this machine's interpreter takes to start (median of 3 ``python -c pass``): before it,
    no Python code (nanoscan's or Python's own signal handlers) can run at all."""
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        times.append(time.perf_counter() - t0)
    return sorted(times)[1]


def _interrupt(cwd, args, sig, after_s):
    # "from start-up on": at after_s, or once the interpreter can have started (a loaded machine)
    after_s = max(after_s, 2 * _interpreter_start_s())
    p = subprocess.Popen([sys.executable, "-m", "nanoscan", *args], cwd=cwd, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    time.sleep(after_s)
    p.send_signal(sig)
    out, err = p.communicate(timeout=600)
    return p.returncode, err


def _check(cwd, args, out_dir, sig, code, name, after_s):
    before = _digest(cwd / out_dir)
    rc, err = _interrupt(cwd, args, sig, after_s)
    if rc == 0:
        pytest.fail(f"the run finished before the signal at {after_s} s; make the command longer")
    if rc == -sig and not err:
        # killed by the default action: the signal came while the interpreter itself was still
        # starting (no Python code, nanoscan's or Python's own handler, had run yet)
        pytest.fail(f"the signal at {after_s} s came before the interpreter had started; machine overloaded?")
    assert rc == code
    lines = err.strip().splitlines()
    assert lines[-1] == (f"nanoscan {args[0]}: interrupted ({name}); nothing was written beyond what was "
                         f"complete before")
    assert "Traceback" not in err
    assert _digest(cwd / out_dir) == before
    assert not [p for p in os.listdir(cwd) if "staging" in p or ".old-" in p]


SIGNALS = [(signal.SIGINT, 130, "SIGINT"), (signal.SIGTERM, 143, "SIGTERM")]


@pytest.mark.parametrize("sig, code, name", SIGNALS)
@pytest.mark.parametrize("after_s", [0.2, 0.6])
def test_a_signal_during_start_up_is_one_line_and_leaves_the_old_output(old_image, sig, code, name, after_s):
    _check(old_image, IMAGE, "img", sig, code, name, after_s)


@pytest.mark.slow
@pytest.mark.parametrize("sig, code, name", SIGNALS)
@pytest.mark.parametrize("after_s", [0.2, 1.0, 3.0, 5.0])
def test_a_signal_at_any_moment_of_a_pipeline_leaves_the_old_set(old_pipeline, sig, code, name, after_s):
    _check(old_pipeline, PIPELINE, "pl", sig, code, name, after_s)
