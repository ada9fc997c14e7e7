"""The exported test vectors and their checker can fail (issue 15, items 1 and 4).

Oracle: the generated checker compiled with the generated code, run on vectors that are
right, and on vectors (or code) broken in one named way; it must say FAIL for each break.
"""
import subprocess
import sys

import control as ct
import numpy as np
import pytest

import nanoscan.formats.controller_json as ctl
from nanoscan.errors import DesignError
from nanoscan.export import examples, export_c
from nanoscan.export.harness import STRICT_FLAGS, find_cc
from _cli import run_nanoscan

pytestmark = pytest.mark.skipif(find_cc() is None, reason="no C compiler (gcc/cc) on PATH: cannot compile the generated code")


def _build_check(d, prefix="kk"):
    exe = d / f"{prefix}_check"
    subprocess.run([find_cc(), *STRICT_FLAGS, "-O2", str(d / f"{prefix}.c"), str(d / f"{prefix}_check.c"),
                    "-o", str(exe), "-lm"], check=True, capture_output=True)
    return exe


def _check(exe, vectors_text):
    return subprocess.run([str(exe)], input=vectors_text, capture_output=True, text=True)


def _rows(text):
    """Return (comment and header lines, data rows as lists of strings)."""
    lines = text.splitlines()
    head = [ln for ln in lines if ln.startswith("#") or ln.startswith("k,")]
    rows = [ln.split(",") for ln in lines if not (ln.startswith("#") or ln.startswith("k,"))]
    return head, rows


def _join(head, rows):
    return "\n".join(head + [",".join(r) for r in rows]) + "\n"


@pytest.fixture(scope="module", params=["ss", "sos"])
def exported(request, tmp_path_factory):
    d = tmp_path_factory.mktemp(f"vec_{request.param}")
    res = export_c(examples.notch_integral(), d, prefix="kk", form=request.param, vectors=3000)
    return d, res, res.vectors_path.read_text(), _build_check(d)


def test_checker_passes_on_its_own_vectors(exported):
    d, res, text, exe = exported
    p = _check(exe, text)
    assert p.returncode == 0 and "PASS" in p.stdout, p.stdout


def test_checker_fails_on_nan_in_the_expected_output(exported):
    # a comparison with NaN is never greater than the tolerance: it used to pass
    d, res, text, exe = exported
    head, rows = _rows(text)
    rows[100][5] = "nan"
    p = _check(exe, _join(head, rows))
    assert p.returncode == 1 and "FAIL" in p.stdout and "1 non-finite outputs" in p.stdout, p.stdout


def test_checker_fails_on_a_saturation_flag_mismatch(exported):
    # the mismatches were counted and printed, but the check passed
    d, res, text, exe = exported
    head, rows = _rows(text)
    k = next(i for i, r in enumerate(rows) if r[7] == "0")
    rows[k][7] = "1"
    p = _check(exe, _join(head, rows))
    assert p.returncode == 1 and "FAIL" in p.stdout and "1 saturation-flag mismatches" in p.stdout, p.stdout


def test_checker_fails_when_the_code_computes_nan(tmp_path):
    # a NaN coefficient in the code (u = NaN passes both clipping tests) must fail the check
    res = export_c(examples.notch_integral(), tmp_path, prefix="kk", vectors=2000)
    src = (tmp_path / "kk.c").read_text()
    i = src.index("kk_d0[2][2] = {{") + len("kk_d0[2][2] = {{")
    (tmp_path / "kk.c").write_text(src[:i] + "NAN + " + src[i:])
    p = _check(_build_check(tmp_path), res.vectors_path.read_text())
    assert p.returncode == 1 and "FAIL" in p.stdout and "non-finite outputs" in p.stdout, p.stdout
    assert " 0 non-finite" not in p.stdout


def test_checker_refuses_vectors_written_for_other_code(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    export_c(examples.notch_integral(), a, prefix="kk", vectors=2000)
    export_c(examples.notch_integral(ki=900.0), b, prefix="kk", vectors=2000)
    p = _check(_build_check(b), (a / "kk_vectors.csv").read_text())
    assert p.returncode == 1 and "not written for this code" in p.stdout, p.stdout


def _diverging(fs_hz=40e3):
    dt = 1 / fs_hz
    k = ct.ss([[1.5]], [[1.0]], [[1.0]], [[0.0]], dt)       # a pole at z = 1.5
    return ctl.Controller(fs_hz=fs_hz, x=k, y=k, meta={"design": "diverging, for the test"})


def test_export_refuses_vectors_of_a_diverging_controller_and_writes_nothing(tmp_path):
    with pytest.raises(DesignError, match=r"controller diverges: .* not finite from sample \d+ .*\|z\| = 1\.5 \(unstable\)"):
        export_c(_diverging(), tmp_path / "g", prefix="kk", vectors=2000)
    assert not (tmp_path / "g").exists() or not any((tmp_path / "g").iterdir())


def test_cli_export_c_vectors_of_a_diverging_controller_exits_1_without_nan_rows(tmp_path):
    cf = tmp_path / "k.json"
    ctl.save(_diverging(), cf)
    # issue 22: the stability guard refuses this controller first (its loop on yong2009 is unstable);
    # --allow-unstable --no-watchdog reaches the vectors' own divergence check, which this test is about
    p = run_nanoscan("export-c", cf, "--out", tmp_path / "g", "--vectors", "2000", timeout=120)
    assert p.returncode == 1 and p.stderr.count("\n") == 1 and "the loop is unstable on yong2009" in p.stderr
    p = run_nanoscan("export-c", cf, "--out", tmp_path / "g", "--vectors", "2000", "--allow-unstable", "--no-watchdog",
                     timeout=120)
    assert p.returncode == 1, p.stderr
    assert p.stderr.count("\n") == 2 and "controller diverges" in p.stderr.splitlines()[-1]
    assert "warning: the loop is unstable" in p.stderr.splitlines()[0]
    assert not (tmp_path / "g" / "ns_ctrl_vectors.csv").exists()


def test_export_without_vectors_removes_the_stale_vectors_of_an_earlier_export(tmp_path):
    # issue 15.4: new code beside old vectors failed its check for no visible reason
    export_c(examples.notch_integral(), tmp_path, prefix="kk", vectors=2000)
    assert (tmp_path / "kk_vectors.csv").exists() and (tmp_path / "kk_check.c").exists()
    (tmp_path / "mine.txt").write_text("the user's own file")
    export_c(examples.notch_integral(ki=900.0), tmp_path, prefix="kk")
    assert not (tmp_path / "kk_vectors.csv").exists() and not (tmp_path / "kk_check.c").exists()
    assert (tmp_path / "kk.h").exists() and (tmp_path / "mine.txt").read_text() == "the user's own file"


def test_export_of_another_prefix_keeps_the_first_prefix_files(tmp_path):
    export_c(examples.notch_integral(), tmp_path, prefix="kx", vectors=1000)
    export_c(examples.notch_integral(), tmp_path, prefix="ky")
    assert all((tmp_path / n).exists() for n in ("kx.h", "kx.c", "kx_vectors.csv", "kx_check.c", "ky.h", "ky.c"))


def test_vector_rows_are_finite_numbers(exported):
    d, res, text, exe = exported
    _, rows = _rows(text)
    data = np.array([[float(x) for x in r] for r in rows])
    assert np.all(np.isfinite(data)) and data.shape == (3000, 8)
