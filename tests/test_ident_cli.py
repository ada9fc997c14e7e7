"""The identification commands as a user runs them."""
import json

import numpy as np
import pytest

from nanoscan import paper
from nanoscan.formats import lti_json as lti
from nanoscan.ident import read_frf_csv
from _cli import run_nanoscan


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    import subprocess
    import sys

    d = tmp_path_factory.mktemp("ident")
    out = d / "frf.csv"
    proc = run_nanoscan("measure-frf", "yong2009", "--out", out, "--seconds", "8", timeout=600)
    assert proc.returncode == 0, proc.stderr
    return out


def test_measure_frf_writes_frf_csv_with_coherence(measured):
    frf = read_frf_csv(measured)
    assert frf.coherence is not None
    assert 10 <= frf.freq_hz[0] and frf.freq_hz[-1] <= 10000
    assert any("excite" in c for c in frf.meta["comments"])


def test_identify_writes_model_with_design_models_and_figures(measured, run_cli, tmp_path):
    out = tmp_path / "model.json"
    proc = run_cli("identify", measured, "--order", "16", "--weight", "coherence", "--reduce", "2", "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "singular values" in proc.stdout and "fit %" in proc.stdout
    sys = lti.load(out)
    assert sys.nstates == 16 and sys.input_labels == ["u_x", "u_y"] and sys.output_labels == ["v_x", "v_y"]
    meta = json.loads(out.read_text())["meta"]
    for ax, eq in (("x", paper.gxx()), ("y", paper.gyy())):
        red = lti.from_dict(meta["design_models"][ax])
        assert red.nstates == 2 and red.isctime()
        wn = np.abs(np.linalg.eigvals(red.A))
        np.testing.assert_allclose(wn, np.sqrt(eq.den[0][0][-1]), rtol=0.01)  # Eq. (2)/(3) poles
    assert set(meta["fit_percent"]) == {"xx", "xy", "yx", "yy"}
    assert meta["order"] == 16 and len(meta["poles_hz"]) == len(meta["damping"])
    assert (tmp_path / "model_fit.png").stat().st_size > 10_000
    assert (tmp_path / "model_sv.png").stat().st_size > 5_000


def test_frf_from_logs_matches_the_known_system(run_cli, tmp_path):
    rng = np.random.default_rng(0)
    fs, n = 20000.0, 2**16
    u = rng.normal(size=(n, 2))
    v = np.column_stack([0.5 * u[:, 0] - 0.1 * u[:, 1], np.roll(u[:, 1], 2) * 2.0])
    t = np.arange(n) / fs
    log = tmp_path / "log.csv"
    with log.open("w") as fh:
        fh.write("# my own measurement\nt,u_x,u_y,v_x,v_y\n")
        for row in np.column_stack([t, u, v]):
            fh.write(",".join(f"{x:.17g}" for x in row) + "\n")
    out = tmp_path / "frf.csv"
    proc = run_cli("frf-from-logs", log, "--out", out, "--nperseg", "1024", "--band", "100", "5000")
    assert proc.returncode == 0, proc.stderr
    frf = read_frf_csv(out)
    assert frf.freq_hz[0] >= 100 and frf.freq_hz[-1] <= 5000
    np.testing.assert_allclose(frf.G[:, 0, 0], 0.5, atol=1e-6)
    np.testing.assert_allclose(frf.G[:, 0, 1], -0.1, atol=1e-6)
    np.testing.assert_allclose(frf.G[:, 1, 1], 2.0 * np.exp(-2j * np.pi * frf.freq_hz * 2 / fs), atol=2e-2)


def test_identify_bad_order_is_one_line_exit_2(run_cli, tmp_path):
    frf = tmp_path / "frf.csv"
    assert run_cli("stage", "frf", "yong2009", "--out", frf, "--points", "30").returncode == 0
    proc = run_cli("identify", frf, "--order", "40", "--out", tmp_path / "m.json")
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "order must be in [1," in proc.stderr and "got 40" in proc.stderr


def test_frf_from_logs_rejects_missing_column(run_cli, tmp_path):
    log = tmp_path / "log.csv"
    log.write_text("t,u_x,u_y,v_x\n0,1,2,3\n")
    proc = run_cli("frf-from-logs", log, "--out", tmp_path / "f.csv")
    assert proc.returncode == 2
    assert "missing column 'v_y'" in proc.stderr


def test_measure_frf_rejects_unknown_effect(run_cli, tmp_path):
    proc = run_cli("measure-frf", "yong2009", "--out", tmp_path / "f.csv", "--without", "gravity")
    assert proc.returncode == 2
    assert "unknown effect 'gravity'" in proc.stderr
