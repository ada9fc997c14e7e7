"""The CLI limits its own BLAS/OpenMP threads (one by default; NANOSCAN_THREADS or the user's own variables decide otherwise)."""
import os
import subprocess
import sys

import pytest

from nanoscan.cli import entry

# A fresh interpreter runs a command through the CLI, then a matrix product, and prints the
# variable OpenBLAS read and the threads of the process (/proc/self/task: OpenBLAS starts its
# pool when it loads, a thread per core unless told otherwise).
PROBE = ("import os, sys; from nanoscan.cli import main; rc = main(['stage', 'show', 'yong2009', '-q']); "
         "import numpy as np; a = np.ones((300, 300)); a @ a; "
         "print(rc, os.environ.get('OPENBLAS_NUM_THREADS'), os.environ.get('OMP_NUM_THREADS'), len(os.listdir('/proc/self/task')))")


def _probe(**env):
    base = {k: v for k, v in os.environ.items() if k not in entry.THREAD_VARS + (entry.THREADS_VAR,)}
    p = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env={**base, **env},
                       timeout=120)
    assert p.returncode == 0, p.stderr
    return p.stdout.splitlines()[-1].split()


def test_one_thread_each_by_default():
    assert entry.thread_settings({}) == {v: "1" for v in entry.THREAD_VARS}


def test_nanoscan_threads_sets_every_variable_and_wins_over_the_users_own():
    got = entry.thread_settings({"NANOSCAN_THREADS": " 3 ", "OMP_NUM_THREADS": "8"})
    assert got == {v: "3" for v in entry.THREAD_VARS}
    assert entry.thread_settings({"NANOSCAN_THREADS": "0"}) == {}     # the libraries' default


def test_a_thread_variable_the_user_set_leaves_the_environment_alone():
    assert entry.thread_settings({"OMP_NUM_THREADS": "2"}) == {}
    assert entry.thread_settings({"OPENBLAS_NUM_THREADS": ""}) == {v: "1" for v in entry.THREAD_VARS}


@pytest.mark.parametrize("bad", ["abc", "-1", "2.5", "1e3", "2000"])
def test_a_bad_nanoscan_threads_is_refused(bad):
    with pytest.raises(ValueError, match=rf"NANOSCAN_THREADS must be a whole number .*; got '{bad}'"):
        entry.thread_settings({"NANOSCAN_THREADS": bad})


def test_a_bad_nanoscan_threads_is_one_line_exit_2_before_any_work():
    p = subprocess.run([sys.executable, "-m", "nanoscan", "stage", "show", "yong2009"], capture_output=True,
                       text=True, env={**os.environ, "NANOSCAN_THREADS": "abc"}, timeout=60)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.strip().splitlines() == [
        "nanoscan: error: NANOSCAN_THREADS must be a whole number of threads in [0, 1024] (0: one per core); "
        "got 'abc'"]


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads in /proc")
def test_the_cli_process_runs_one_blas_thread_unless_told_otherwise():
    if (os.cpu_count() or 1) < 2:
        pytest.skip("one core: OpenBLAS starts one thread whatever the setting")
    assert _probe() == ["0", "1", "1", "1"]          # the main thread alone
    # two threads each for OpenBLAS (and OpenMP, where a library loads its runtime): more than one
    rc, blas, omp, threads = _probe(NANOSCAN_THREADS="2")
    assert (rc, blas, omp) == ("0", "2", "2") and int(threads) >= 2
    rc, blas, omp, threads = _probe(OPENBLAS_NUM_THREADS="2")   # the user's own setting, the rest untouched
    assert (rc, blas, omp) == ("0", "2", "None") and int(threads) >= 2


def test_importing_the_cli_does_not_load_numpy():
    # the variables only work if they are set before numpy (and its BLAS) loads
    code = "import sys, nanoscan.cli; print('numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
