"""Hostile command lines (issue 21 item 7): the cases of scripts/probe_bad_inputs.py that matter.

Each case is one command line of the probe's battery (its files, its promised exit code and the
words its one-line message must hold), run here in-process (``tests/_cli.py``) in a directory of
its own and judged by the probe's own rules (``judge``): the promised exit code, no traceback,
a failing run's last stderr line is ``nanoscan CMD: ...``, nothing half-written (the directory
byte-identical after a failure, no staging or temporary entry), and the message words.

Cases that fail today are ``xfail(strict=True)`` with the reason: when the fault is fixed the
xfail turns into a failure and its mark must go. ``KNOWN`` is the explicit list of them.
"""
from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest
from _cli import run_nanoscan

REPO = Path(__file__).resolve().parents[1]


def _load_probe():
    spec = importlib.util.spec_from_file_location("probe_bad_inputs", REPO / "scripts" / "probe_bad_inputs.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["probe_bad_inputs"] = mod
    spec.loader.exec_module(mod)
    return mod


probe = _load_probe()
BATTERY = {c.cid: c for c in probe.battery()}

#: The inputs of issue 21 (items 1-4, 6), then one or more guards of what holds per command.
ISSUE = [
    # 1. tracebacks
    "design/robust=delay=0:1e9", "design/m-fs-zero", "stage from-model/m-fs-zero",
    "scan/L-empty", "scan/L-garbage", "scan/L-truncated", "scan/L-csv", "scan/L-scan-npz-not-learned",
    # 2. output promises
    "scan/learned-is-out", "reproduce/seed=-1", "export-c/out-contains-input", "export-hdl/out-contains-input",
    "export-c/writes-a-manifest", "sweep serial/out-symlink", "sweep serial/out-in-readonly-dir",
    "sweep serial/out-contains-input", "sweep serial/out-is-input",
    # 4. bad values silently accepted
    "identify/f-fs-nan", "identify/f-fs-negative", "identify/f-fs-zero", "identify/f-fs-text",
    "identify/f-bad-json-header", "identify/mat-fs-nan", "identify/mat-fs-negative", "identify/mat-fs-vector",
    "identify/mat-is-csv", "identify/mat-frf-given-a-csv",
    "design/gm-db-with-paper-weights", "design/robust-with-method-pi", "design/robust=f1=0.7:1.3,f1=0.8:1.2",
    "robust/parameters=empty", "robust/parameters=f1_scale,f1_scale",
    "image/sample=grating:pitch=1e-6,pitch=2e-6", "image/sample=grating:pitch=1e-300",
    "export-c/unstable-controller",
    # 6. repeated and ignored options
    "scan/repeated-rate", "identify/repeated-order", "image/repeated-pixels", "design/repeated-wu",
    "export-c/repeated-prefix", "frf-from-logs/mat-option-on-csv", "sweep/serial-and-workers",
    # found by the probe's battery (a12a258)
    "export-hdl/writes-a-manifest", "design --figures/out-empty", "design/wu=1e300", "identify/fs-hz=1e300",
    "identify/f-fs-huge", "scan/f-missing", "scan/m-fs-zero", "stage from-model/m-fs-negative",
    "sweep/workers=0", "sweep/workers=-1", "sweep/connect-timeout=nan", "nanoscan/no-command",
]
#: 3. sweep specs accepted although bad (checked before the first point).
SWEEP = [f"sweep/spec-{kind}" for kind, _, _ in probe.SWEEP_BAD]
#: What holds today, one or more per command (regression guards).
GUARDS = [
    "stage show/s-nan-gain", "stage show/unknown-preset", "stage frf/points=0", "stage from-model/m-garbage",
    "stage from-model/out-is-input", "measure-frf/band=100_10", "frf-from-logs/l-nan-row", "identify/f-nan-cell",
    "identify/f-unsorted-freq", "identify/out-is-input", "identify/block-rows=100000000", "design/wu=0",
    "design/wu=nan", "design/robust=bogus=0:1", "design/out-symlink", "scan/c-nan-A", "scan/rate=0",
    "scan/lines=1e9", "scan/out-is-input", "scan/learned-for-another-scan", "noise/seconds=1e9",
    "export-c/prefix=1bad", "export-c/float32-and-float64", "export-c/out-is-input", "export-hdl/clock-hz=1e3",
    "image/sample=bogus", "image/pixels=100000", "image/inversion-without-model", "image/out-contains-input",
    "image/old-output-kept-on-failure", "robust/rays=3", "sweep/unreachable-scheduler", "sweep/workers=100000",
    "nanoscan/unknown-command", "pipeline/stage-and-frf", "pipeline/neither-stage-nor-frf",
    "check/log-truncated", "check/c-nan-A", "check/min-margin=nan", "check/lc-nan", "identify/max-memory=abc",
    "identify/f-dev-null", "scan/L-dev-null", "export-c/c-dev-null",
]

#: Cases that fail today: the reason (issue 21).
KNOWN = {}

#: Cases that take more than 2 s in-process (measured: a design or export runs before the verdict).
SLOW = {"design/robust=delay=0:1e9", "design/robust=f1=0.7:1.3,f1=0.8:1.2", "export-hdl/out-contains-input"}


def _params(ids):
    out = []
    for cid in ids:
        marks = []
        if cid in KNOWN:
            marks.append(pytest.mark.xfail(strict=True, reason=f"issue 21: {KNOWN[cid]}"))
        if cid in SLOW:
            marks.append(pytest.mark.slow)
        out.append(pytest.param(cid, marks=marks, id=cid))
    return out


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    """The probe's valid inputs (controller, model, FRF, stage, learned signal, ...), built in-process."""
    F = tmp_path_factory.mktemp("bad-inputs-fixtures")

    def runner(argv, cwd):
        proc = run_nanoscan(*argv, cwd=cwd)
        assert proc.returncode == 0, f"fixture nanoscan {' '.join(argv)}: {proc.stderr}"
    probe.build_fixtures(F, slow=False, runner=runner)
    return F


def run_here(case, tmp_path: Path, F: Path) -> dict:
    """Run ``case`` in-process in a directory under tmp_path; return the probe's verdict."""
    D = tmp_path / "case"
    probe.setup_case(case, D, F)
    try:
        argv = [str(a).replace("{F}", str(F)) for a in case.argv]
        before, root_before = probe.snapshot(D), set(os.listdir("/"))
        rc, err = _run(argv, D / case.cwd, case.timeout)
        after = probe.snapshot(D)
        left = probe.leftovers(tmp_path, recursive_root=D)
        left += [f"/{n}" for n in set(os.listdir("/")) - root_before if probe.LEFTOVER_RE.search(n)]
        return probe.judge(case, rc, err, before, after, left)
    finally:
        probe.release(D)


def _run(argv, cwd, timeout):
    """(exit code, stderr) of ``nanoscan argv``; an exception that escapes ``main`` is what the
    interpreter would make of it: a traceback and exit 1."""
    try:
        proc = run_nanoscan(*argv, cwd=cwd, timeout=timeout)
    except Exception as exc:  # noqa: BLE001 - the verdict names it
        return 1, f"Traceback (most recent call last):\n  (in-process)\n{type(exc).__name__}: {exc}\n"
    return proc.returncode, proc.stderr


def _check(cid, tmp_path, fixtures):
    case = BATTERY[cid]
    verdict = run_here(case, tmp_path, fixtures)
    assert verdict["handled"], f"{cid}: {'; '.join(verdict['why'])}"
    assert verdict["words_ok"], f"{cid}: the message should name {case.words}: {verdict['line']}"
    if case.expect != (0,) and verdict["rc"] != 0:
        assert verdict["rc"] in case.expect


@pytest.mark.parametrize("cid", _params(ISSUE))
def test_issue_21_input_is_refused_as_promised(cid, tmp_path, fixtures):
    _check(cid, tmp_path, fixtures)


@pytest.mark.parametrize("cid", _params(SWEEP))
def test_bad_sweep_spec_is_refused_before_the_first_point(cid, tmp_path, fixtures):
    _check(cid, tmp_path, fixtures)


@pytest.mark.parametrize("cid", _params(GUARDS))
def test_bad_input_still_handled(cid, tmp_path, fixtures):
    _check(cid, tmp_path, fixtures)


def test_every_listed_case_is_in_the_battery():
    listed = ISSUE + SWEEP + GUARDS
    assert sorted(set(listed) - set(BATTERY)) == []
    assert len(listed) == len(set(listed))
    assert set(KNOWN) <= set(listed) and set(SLOW) <= set(listed)


def test_judge_flags_what_the_promises_forbid():
    # the judge against hand-made verdicts: a silent exit 0, a traceback, a half-written file
    case = probe.Case("x/y", ["identify", "f.csv"], words=("f.csv",))
    snap = {"f.csv": ("file", "a", 0o644)}
    assert probe.judge(case, 2, "nanoscan identify: error: f.csv: empty\n", snap, snap, [])["handled"]
    assert not probe.judge(case, 0, "", snap, snap, [])["handled"]
    tb = "Traceback (most recent call last):\n  ...\nEOFError: x\n"
    assert any(w.startswith("traceback: EOFError") for w in probe.judge(case, 1, tb, snap, snap, [])["why"])
    half = {**snap, "m.json": ("file", "b", 0o644)}
    assert "wrote although it failed: m.json" in probe.judge(case, 2, "nanoscan identify: error: x\n", snap, half,
                                                              [])["why"]
    assert not probe.judge(case, 2, "nanoscan identify: error: x\n", snap, snap, [".o.staging-h-1-x"])["handled"]
    assert not probe.judge(case, 2, "nanoscan identify: error: bad\n", snap, snap, [])["words_ok"]
