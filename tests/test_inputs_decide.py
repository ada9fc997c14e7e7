"""Inputs decide, defaults only fill gaps, and a conflict is an error (issue 19 item 2, issue 26).

Oracles: the FRF file's own header line (fs_hz), closed forms of the travel rule (sensor gain x
DC gain x input span; a centred raster's head-room), python-control's own ``append`` for the 2x2
controller, the paper's 2.7 kHz first mode (Sec. 4) for the paper-weights hint, and the
error contract of docs/errors.md (one line, exit 2, nothing written).
"""
import json
import shutil
import warnings
from pathlib import Path

import control as ct
import numpy as np
import pytest

from _cli import run_nanoscan
from nanoscan.design.stage_design import PaperWeightsWarning, design_stage
from nanoscan.errors import ConfigError, DesignError, FormatError
from nanoscan.experiments.pipeline import RANGE_TRAVEL_FRACTION, check_inputs, choose_range
from nanoscan.formats import FRF, read_frf_csv, write_frf_csv
from nanoscan.formats.meta import DefaultUsedWarning, meta_value
from nanoscan.stage import load
from nanoscan.stage.family import random_stage
import nanoscan

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "examples" / "lab"
# a subprocess imports the nanoscan these tests import (the installed one under make test), never the
# source tree, which has no compiled _core
_PACKAGE_ROOT = str(Path(nanoscan.__file__).resolve().parents[1])


def _frf_text(f, G, header_lines=()):
    """FRF CSV text written by hand (no comment at all unless given), re/im columns."""
    head = "freq_hz," + ",".join(f"G_{ab}_re,G_{ab}_im" for ab in ("xx", "xy", "yx", "yy"))
    rows = [",".join([repr(float(fk))] + [repr(float(v)) for a, b in ((0, 0), (0, 1), (1, 0), (1, 1))
                                          for v in (G[k, a, b].real, G[k, a, b].imag)]) for k, fk in enumerate(f)]
    return "".join(f"# {h}\n" for h in header_lines) + head + "\n" + "\n".join(rows) + "\n"


@pytest.fixture(scope="module")
def yong_frf():
    f = np.geomspace(10, 10e3, 500)
    return f, load("yong2009").frf(f)


# -- the FRF header: values that decide are checked ---------------------------------------------

@pytest.mark.parametrize("line,words", [("fs_hz: nan", "finite number > 0"), ("fs_hz: -1", "got '-1'"),
                                        ("fs_hz: 40 kHz", "must hold a JSON value"),
                                        ("fs_hz: {\"a\": ", "must hold a JSON value"),
                                        ('units: "m/V"', '"V/V"'), ('inputs: ["u_x"]', "names of the two inputs")])
def test_bad_header_values_are_refused_in_one_line_naming_the_file(tmp_path, yong_frf, line, words):
    p = tmp_path / "h.csv"
    p.write_text(_frf_text(*yong_frf, ["free text: kept as a comment", line]))
    with pytest.raises(FormatError) as e:
        read_frf_csv(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}:2: header '# {line.split(':')[0]}:'") and words in msg and "\n" not in msg


def test_header_values_are_read_and_other_comments_stay_informational(tmp_path, yong_frf):
    p = tmp_path / "h.csv"
    p.write_text(_frf_text(*yong_frf, ["Created: 2024-05-01 12:00", "fs_hz: 50000", 'units: "V/V"',
                                       'outputs: ["v_x", "v_y"]']))
    frf = read_frf_csv(p)
    assert frf.meta["fs_hz"] == 50000.0 and frf.meta["header"] == {"fs_hz": 50000.0, "units": "V/V",
                                                                   "outputs": ["v_x", "v_y"]}
    assert "Created: 2024-05-01 12:00" in frf.meta["comments"]


def test_a_mat_file_with_a_bad_fs_hz_is_refused(tmp_path, yong_frf):
    import scipy.io

    f, G = yong_frf
    p = tmp_path / "f.mat"
    scipy.io.savemat(p, {"freq_hz": f[:, None], "G": G, "fs_hz": -1.0})
    with pytest.raises(FormatError, match=r"variable 'fs_hz' must be one finite number > 0 .*got \[-1.0\]"):
        from nanoscan.ident.matfiles import read_frf_mat
        read_frf_mat(p)


# -- the pipeline's start-up checks ---------------------------------------------------------------

def test_the_header_sample_rate_sets_the_design_rate(tmp_path, yong_frf):
    p = tmp_path / "h.csv"
    p.write_text(_frf_text(*yong_frf, ["fs_hz: 100000.0"]))
    plan = check_inputs(frf=p)
    assert plan["inputs"]["sample_rate_hz"] == {"value": 100000.0, "source": f"FRF header ({p}: fs_hz)",
                                                "default": False}
    assert plan["measured"]["converters.sample_rate_hz"][0] == 100000.0


def test_a_settings_rate_that_contradicts_the_header_is_refused_naming_both(tmp_path, yong_frf):
    p = tmp_path / "h.csv"
    p.write_text(_frf_text(*yong_frf, ["fs_hz: 100000.0"]))
    s = tmp_path / "s.toml"
    s.write_text("[converters]\nsample_rate_hz = 40000.0\n")
    with pytest.raises(ConfigError) as e:
        check_inputs(frf=p, settings=s)
    assert "40000 Hz" in str(e.value) and "fs_hz: 100000 Hz" in str(e.value) and "\n" not in str(e.value)
    out = tmp_path / "run"
    q = run_nanoscan("pipeline", "--frf", p, "--settings", s, "--out", out, "--quiet")
    assert q.returncode == 2 and "contradicts the FRF header" in q.stderr.strip().splitlines()[-1]
    assert not out.exists()
    s.write_text("[converters]\nsample_rate_hz = 100000.0\n")      # the same value twice is no conflict
    assert check_inputs(frf=p, settings=s)["inputs"]["sample_rate_hz"]["value"] == 100000.0


def test_an_frf_without_fs_hz_and_settings_uses_the_default_loudly(tmp_path, yong_frf):
    p = tmp_path / "bare.csv"
    p.write_text(_frf_text(*yong_frf))
    with pytest.warns(DefaultUsedWarning, match="default sample rate 40000 Hz") as rec:
        plan = check_inputs(frf=p)
    assert len(rec) == 1 and str(p) in str(rec[0].message)
    assert plan["inputs"]["sample_rate_hz"]["default"] is True and plan["warnings"]


def test_an_frf_above_the_headers_nyquist_is_refused_naming_both(tmp_path, yong_frf):
    p = tmp_path / "h.csv"
    p.write_text(_frf_text(*yong_frf, ["fs_hz: 8000"]))
    with pytest.raises(FormatError) as e:
        check_inputs(frf=p)
    assert "highest frequency 10000 Hz" in str(e.value) and "fs/2 = 4000 Hz" in str(e.value)
    out = tmp_path / "run"
    q = run_nanoscan("pipeline", "--frf", p, "--out", out, "--quiet")
    assert q.returncode == 2 and "fs/2 = 4000 Hz" in q.stderr.strip().splitlines()[-1] and not out.exists()


def test_range_above_the_travel_is_refused_before_the_work_naming_the_travel():
    # yong2009: 25 um travel, bias 40 V in 0..100 V: a centred raster spans 2 x 25 um x 40/100 = 20 um
    with pytest.raises(ConfigError, match=r"--range 3e-05 m is above the 2e-05 m a raster centred"):
        check_inputs(stage="yong2009", range_m=30e-6)
    assert check_inputs(stage="yong2009", range_m=15e-6)["range"]["value"] == 15e-6
    plan = check_inputs(stage="yong2009")
    assert plan["range"]["value"] == 10e-6 and plan["range"]["default"] and "travel allows" in plan["range"]["reason"]


def test_the_default_range_is_a_fraction_of_a_short_travel(tmp_path, yong_frf):
    # issue 26 item 2: a DC gain of 0.84 V/V reaches 2.5 um/V x 0.84 x 5 V = 10.5 um of travel; a
    # raster centred on the 40 V bias spans 2 x 10.5 x 40/100 = 8.4 um, below the paper's 10 um
    f, G = yong_frf
    G = G * (0.84 / np.abs(G[0]).max())
    p = tmp_path / "low.csv"
    p.write_text(_frf_text(f, G, ["fs_hz: 40000"]))
    plan = check_inputs(frf=p)
    limit = 2 * 2.5e-6 * abs(G[0, 0, 0]) * 5.0 * 0.4
    limit = min(limit, 2 * 2.5e-6 * abs(G[0, 1, 1]) * 5.0 * 0.4)
    assert plan["range"]["value"] == pytest.approx(RANGE_TRAVEL_FRACTION * limit, rel=1e-9)
    assert "beyond" in plan["range"]["reason"] and plan["inputs"]["range_m"]["default"]
    with pytest.raises(ConfigError, match="--range 1e-05 m is above"):
        check_inputs(frf=p, range_m=10e-6)


def test_choose_range_refuses_a_range_that_is_not_a_number():
    with pytest.raises(ConfigError, match="got nan"):
        choose_range(float("nan"), 1e-5, "x")


# -- meta nulls -----------------------------------------------------------------------------------

def test_a_null_meta_value_is_a_missing_one_with_one_warning():
    with pytest.warns(DefaultUsedWarning) as rec:
        assert meta_value({"fs_hz": None}, "fs_hz", 40000.0, where="m.json", why="the paper's") == 40000.0
    assert len(rec) == 1 and "m.json: meta.fs_hz is null; using the default 40000.0 (the paper's)" == str(rec[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert meta_value({"fs_hz": 5e4}, "fs_hz", 4e4, kind="positive") == 5e4
    with pytest.raises(FormatError, match="meta.fs_hz must be a finite number > 0"):
        meta_value({"fs_hz": "fast"}, "fs_hz", 4e4, where="m.json", kind="positive")


@pytest.mark.slow
def test_identify_design_scan_on_an_frf_without_any_header_comment(tmp_path, yong_frf):
    # issue 26 item 1: meta.fs_hz is null in the model; design takes the 40 kHz default, loudly
    p = tmp_path / "h.csv"
    p.write_text(_frf_text(*yong_frf))
    assert not read_frf_csv(p).meta["comments"]
    m, c = tmp_path / "m.json", tmp_path / "c.json"
    r = run_nanoscan("identify", p, "--order", "auto", "--reduce", "2", "--out", m, "--no-plots", "--quiet")
    assert r.returncode == 0, r.stderr
    assert json.loads(m.read_text())["meta"]["fs_hz"] is None
    d = run_nanoscan("design", m, "--weights", "paper", "--out", c)
    assert d.returncode == 0, d.stderr
    assert "meta.fs_hz is null; using the default 40000.0" in d.stderr
    assert json.loads(c.read_text())["fs_hz"] == 40000.0
    s = run_nanoscan("scan", "yong2009", "--controller", c, "--rate", "40", "--no-plots", "--out", tmp_path / "s.npz",
                     "--json")
    assert s.returncode == 0, s.stderr


# -- paper weights on another stage -------------------------------------------------------------

def test_paper_weights_warn_before_the_design_and_a_failure_points_to_auto():
    stage = random_stage(3)                   # family seed 3: first modes 718 / 754 Hz
    with warnings.catch_warnings():
        warnings.simplefilter("error", PaperWeightsWarning)
        with pytest.raises(PaperWeightsWarning, match="band-pass centre is more than 10 %"):
            design_stage(stage, weights="paper")      # raised as an error: it came before any design work
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PaperWeightsWarning)
        with pytest.raises(DesignError) as e:
            design_stage(stage, weights="paper")
    msg = str(e.value)
    assert "use --weights auto" in msg and "2700 Hz" in msg and "718 Hz" in msg and "\n" not in msg


# -- one controller type ----------------------------------------------------------------------------

def test_controller_to_control_is_the_block_diagonal_of_its_parts():
    from nanoscan.formats import Controller

    dt = 1 / 40e3
    Kx = ct.ss([[0.9, 0.1], [0, 0.5]], [[1.0], [0.5]], [[1.0, -2.0]], [[0.3]], dt)
    Ky = ct.ss([[0.7]], [[2.0]], [[1.5]], [[-0.1]], dt)
    K = Controller(fs_hz=40e3, x=Kx, y=Ky)
    full = K.to_control()
    oracle = ct.append(Kx, Ky)
    w = np.array([10.0, 1e3, 1e4]) * 2 * np.pi
    np.testing.assert_allclose(full(np.exp(1j * w * dt)), oracle(np.exp(1j * w * dt)), rtol=1e-12, atol=1e-14)
    assert full.dt == dt and full.input_labels == ["e_x", "e_y"] and full.output_labels == ["u_x", "u_y"]
    np.testing.assert_allclose(K.to_control("y")(np.exp(1j * w * dt)), Ky(np.exp(1j * w * dt)), rtol=1e-12)
    with pytest.raises(ValueError, match="axis must be None, 'x' or 'y'; got 'z'"):
        K.to_control("z")


def test_summary_lines_is_a_property_and_the_old_call_warns():
    res = design_stage("yong2009", weights="paper")
    assert isinstance(res.summary_lines, list) and all(isinstance(x, str) for x in res.summary_lines)
    assert res.summary_lines[0].startswith("method hinf, fs 40 kHz")
    with pytest.warns(DeprecationWarning, match="property"):
        assert res.summary_lines() == list(res.summary_lines)
    assert isinstance(res.controller.to_control(), ct.StateSpace)


# -- examples/lab ---------------------------------------------------------------------------------

def test_lab_examples_are_small_and_read():
    size = sum(p.stat().st_size for p in LAB.iterdir() if p.is_file())
    assert size < 300_000, size
    frf = read_frf_csv(LAB / "measured.csv")
    assert frf.meta["header"]["fs_hz"] == 73100.0 and frf.freq_hz[-1] < 73100.0 / 2
    import tomllib

    assert "sample_rate_hz" not in tomllib.loads((LAB / "lab.toml").read_text())["converters"]


def test_frf_from_logs_runs_on_the_lab_log(tmp_path):
    out = tmp_path / "f.csv"
    p = run_nanoscan("frf-from-logs", LAB / "log.csv", "--nperseg", "256", "--out", out, "--quiet")
    assert p.returncode == 0, p.stderr
    t = np.loadtxt(LAB / "log.csv", delimiter=",", comments="#", skiprows=2, usecols=0)
    assert read_frf_csv(out).meta["fs_hz"] == pytest.approx(73100.0, rel=1e-9)      # the rate the log was sampled at
    assert np.diff(t) == pytest.approx(1 / 73100.0, rel=1e-6)


@pytest.mark.slow
def test_make_lab_example_is_deterministic(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "make_lab_example.py"), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600, env={"PYTHONPATH": _PACKAGE_ROOT,
                                                                         "OPENBLAS_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr
    for name in ("measured.csv", "log.csv"):
        assert (tmp_path / name).read_bytes() == (LAB / name).read_bytes(), name


@pytest.mark.slow
def test_the_readme_frf_command_runs_as_written(tmp_path):
    # the README's line, run from a copy of the repository's examples (the test writes nothing in the tree)
    shutil.copytree(LAB, tmp_path / "examples" / "lab")
    line = "nanoscan pipeline --frf examples/lab/measured.csv --settings examples/lab/lab.toml --out out/frf"
    p = run_nanoscan(*line.split()[1:], cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    m = json.loads((tmp_path / "out" / "frf" / "metrics.json").read_text())
    assert m["settings"]["sample_rate_hz"] == 73100.0                        # the FRF header's '# fs_hz: 73100.0'
    assert json.loads((tmp_path / "out" / "frf" / "controller.json").read_text())["fs_hz"] == 73100.0
    assert m["inputs"]["sample_rate_hz"]["source"] == "FRF header (examples/lab/measured.csv: fs_hz)"
    assert m["inputs"]["range_m"]["value"] == 10e-6 and "range_m" in m["defaults"]
    html = (tmp_path / "out" / "frf" / "report.html").read_text()
    assert "staging" not in html and "{'value'" not in html and "mappingproxy" not in html
    assert "Inputs and the defaults used" in html
