"""Signals and killed runs (issue 21 items 4-5): the probe's signal cases, in real subprocesses.

SIGINT / SIGTERM at 0.2 s (start-up), 1-1.5 s and 3 s into a long command must give exit 130 /
143, one line on stderr, the old output byte-identical and no staging folder left
(scripts/probe_bad_inputs.py judges each run). A run killed outright (SIGKILL) leaves its
staging folder, and the next run into the same output must remove it (only when its process is
gone). All slow: each case starts an interpreter and a long command.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_bad_inputs_cli import BATTERY, probe

pytestmark = pytest.mark.slow

#: The signal cases kept here: start-up, the middle and later, in the set-writing commands. SIGINT at
#: 0.2 s is left out: sent to the process group (as Ctrl-C is) it hits the interpreter's start-up
#: and its outcome depends on the moment (exit 130, death by SIGINT, or an ImportError traceback from
#: a C extension's init; scripts/probe_bad_inputs.py probes it); SIGTERM goes to the PID and is kept.
SIGNALS = [
    "image/SIGTERM-at-0.2s", "image/SIGINT-at-1.5s", "image/SIGTERM-at-1s", "image/SIGINT-at-3s",
    "pipeline/SIGINT-at-3s", "pipeline/SIGTERM-at-1s", "pipeline/SIGTERM-at-0.2s",
    "scan/SIGTERM-at-0.2s", "scan/SIGTERM-at-3s", "design/SIGINT-at-1s", "sweep serial/SIGINT-at-3s",
    "sweep serial/SIGTERM-at-1s",
]

#: Signal cases that fail today: the reason (issue 21 item 5).
KNOWN: dict[str, str] = {
}


def _params(ids):
    return [pytest.param(cid, id=cid, marks=[pytest.mark.xfail(strict=True, reason=f"issue 21: {KNOWN[cid]}")]
                         if cid in KNOWN else []) for cid in ids]


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    """The probe's fixtures (old pipeline output included), built with subprocesses as the probe does."""
    F = tmp_path_factory.mktemp("signal-fixtures")
    probe.build_fixtures(F, slow=False)
    probe._run_ok(["pipeline", "yong2009", "--fast", "--out", "old_pipeline", "-q"], F, probe.nanoscan_env())
    return F


@pytest.mark.parametrize("cid", _params(SIGNALS))
def test_signal_gives_its_exit_code_and_leaves_the_old_output(cid, tmp_path, fixtures):
    case = BATTERY[cid]
    try:
        verdict = probe.run_case(case, tmp_path, fixtures, probe.nanoscan_env())
    finally:
        probe.release(tmp_path)
    if verdict["handled"] is None:
        pytest.fail(f"{cid}: not probed: {verdict['why']}")   # the command ended before the signal
    assert verdict["handled"], f"{cid}: {'; '.join(verdict['why'])}"
    assert verdict["rc"] == case.expect[0]


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(proc.stdout)


def test_stale_staging_of_a_dead_run_is_removed_and_a_live_one_kept(tmp_path, fixtures):
    from nanoscan.formats.files import _host_tag
    host = _host_tag()
    dead = tmp_path / f".o.staging-{host}-{_dead_pid()}-abc"
    live = tmp_path / f".o.staging-{host}-{os.getpid()}-def"
    for d in (dead, live):
        d.mkdir()
        (d / "trace.gsf").write_bytes(b"half")
    argv = ["image", "yong2009", "--controller", str(fixtures / "ctrl.json"), "--pixels", "16", "--no-plots",
            "--out", "o", "-q"]
    proc = subprocess.run([sys.executable, "-m", "nanoscan", *argv], cwd=tmp_path, env=probe.nanoscan_env(),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert not dead.exists() and live.exists()
    assert (tmp_path / "o" / "image.json").is_file()


@pytest.mark.parametrize("command", [
    ["image", "yong2009", "--controller", "{F}/ctrl.json", "--pixels", "1024", "--rate", "10", "--out", "o"],
    ["pipeline", "yong2009", "--fast", "--out", "o"],
])
def test_sigkilled_run_leaves_nothing_after_the_next_run(command, tmp_path, fixtures):
    argv = [a.replace("{F}", str(fixtures)) for a in command]
    env = probe.nanoscan_env()
    proc = subprocess.Popen([sys.executable, "-m", "nanoscan", *argv], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(6)
    proc.kill()
    proc.wait()
    short = argv[:argv.index("--out")] + ["--out", "o", "-q"]
    if short[0] == "image":
        short[short.index("1024")] = "16"
    done = subprocess.run([sys.executable, "-m", "nanoscan", *short], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert probe.leftovers(tmp_path) == []
