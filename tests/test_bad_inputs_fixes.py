"""The bad-input faults of issue 21 fixed here, message by message (the battery checks exit codes and words).

- A sample rate anywhere (a model's ``meta.fs_hz``, an FRF's ``# fs_hz:`` header or ``.mat``
  variable, ``identify --fs-hz``) is held to the stage loader's range, one constant in one place.
- ``--mat-*`` options with a CSV input are refused, not ignored.
- ``scan --feedforward ... --frf/--model`` of a missing file is refused before the work.
- ``export-hdl`` writes its file set as one run with its manifest, as ``export-c`` does.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re

import numpy as np
import pytest
from _cli import run_nanoscan

import nanoscan.stage as st
from nanoscan.errors import ArgumentError, FormatError, InputNotFoundError
from nanoscan.formats import lti_json, write_frf_csv
from nanoscan.formats.frf_csv import (
    FRF, SAMPLE_RATE_RANGE_HZ, SAMPLE_RATE_RANGE_TEXT, check_sample_rate, is_sample_rate, read_frf_csv,
)
from nanoscan.stage.loader import SCHEMA

RANGE = re.escape("[100, 1e7] Hz")


# -- one range of sample rates --------------------------------------------------------------------

def test_the_sample_rate_range_is_the_stage_loaders_own():
    # the loader's converters.sample_rate_hz spec is built from the one constant (docs/stage-format.md: [100, 1e7])
    assert SCHEMA["converters"]["sample_rate_hz"][1:3] == SAMPLE_RATE_RANGE_HZ == (100.0, 1e7)
    assert SAMPLE_RATE_RANGE_TEXT == "[100, 1e7] Hz"


@pytest.mark.parametrize("value,ok", [(100, True), (100.0, True), (40000.0, True), (1e7, True), (99.999, False),
                                      (1.0000001e7, False), (0, False), (-5.0, False), (1e300, False),
                                      (math.nan, False), (math.inf, False), (True, False), ("40000", False),
                                      (None, False), (10**400, False)])
def test_is_sample_rate_holds_exactly_the_range(value, ok):
    assert is_sample_rate(value) is ok
    if not ok:
        with pytest.raises(FormatError, match=rf"^f\.csv: fs_hz must be a number in {RANGE} .*; got "):
            check_sample_rate(value, "f.csv")


def _resonant_model(path, **meta):
    """A stable continuous 2x2 model, two lightly damped modes (900 and 1100 Hz), saved with ``meta``."""
    import control as ct

    A, B = np.zeros((4, 4)), np.zeros((4, 2))
    for i, f in enumerate((900.0, 1100.0)):
        w = 2 * math.pi * f
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0.0, 1.0], [-w * w, -2 * 0.02 * w]]
        B[2 * i + 1, i] = w * w
    C = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    lti_json.save(ct.ss(A, B, C, np.zeros((2, 2))), path, meta={"fmin_hz": 10.0, "fmax_hz": 10e3, **meta})
    return path


@pytest.mark.parametrize("fs", [0, -5.0, 1e300, 99.0, 2e7])
def test_a_model_recording_a_rate_outside_the_range_is_refused_naming_the_file_and_key(tmp_path, fs):
    p = _resonant_model(tmp_path / "m.json", fs_hz=fs)
    with pytest.raises(FormatError) as e:
        st.Stage.from_model(p)
    msg = str(e.value)
    assert re.match(rf"^{re.escape(str(p))}: meta\.fs_hz must be a number in {RANGE} \(.*\); got {re.escape(repr(fs))}$",
                    msg), msg


@pytest.mark.parametrize("fs", [1e300, 50.0])
def test_design_refuses_a_model_whose_rate_is_outside_the_range(tmp_path, fs):
    from nanoscan.design import design_stage

    p = _resonant_model(tmp_path / "m.json", fs_hz=fs)
    with pytest.raises(FormatError, match=rf"m\.json: meta\.fs_hz must be a number in {RANGE} .*; got {re.escape(repr(fs))}$"):
        design_stage(p, weights="paper")


def test_a_model_recording_no_rate_or_one_in_range_is_not_refused_for_it(tmp_path):
    for i, meta in enumerate(({}, {"fs_hz": None}, {"fs_hz": 40000.0})):
        stage = st.Stage.from_model(_resonant_model(tmp_path / f"m{i}.json", **meta))
        assert [round(m.freq_hz) for m in stage.modes_of("x")] == [900]


def test_stage_from_model_cli_refuses_a_zero_rate_in_one_line_and_writes_nothing(tmp_path):
    _resonant_model(tmp_path / "m.json", fs_hz=0)
    proc = run_nanoscan("stage", "from-model", "m.json", "--out", "st.toml", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("nanoscan stage") and "m.json: meta.fs_hz must be a number in [100, 1e7] Hz" in line
    assert line.endswith("got 0") and not (tmp_path / "st.toml").exists()


def _frf_file(path, header: list[str]):
    f = np.geomspace(10, 1e4, 60)
    G = np.broadcast_to(np.eye(2, dtype=complex), (f.size, 2, 2)) / (1 + 1j * f[:, None, None] / 1e3)
    write_frf_csv(path, FRF(freq_hz=f, G=G), comments=header)
    return path


@pytest.mark.parametrize("raw", ["1e300", "99", "2e7", "0"])
def test_an_frf_header_rate_outside_the_range_is_refused_naming_the_line(tmp_path, raw):
    p = _frf_file(tmp_path / "f.csv", [f"fs_hz: {raw}"])
    with pytest.raises(FormatError, match=rf"f\.csv:\d+: header '# fs_hz:' must be .*{RANGE}.*; got '{raw}'$"):
        read_frf_csv(p)


@pytest.mark.parametrize("raw", ["100", "1e7", "40000.0"])
def test_an_frf_header_rate_at_the_range_edges_is_read(tmp_path, raw):
    assert read_frf_csv(_frf_file(tmp_path / "f.csv", [f"fs_hz: {raw}"])).meta["fs_hz"] == float(raw)


@pytest.mark.parametrize("fs", [1e300, 50.0])
def test_a_mat_rate_outside_the_range_is_refused(tmp_path, fs):
    import scipy.io

    from nanoscan.ident.matfiles import read_frf_mat

    f = np.geomspace(10, 1e4, 60)
    p = tmp_path / "f.mat"
    scipy.io.savemat(p, {"freq_hz": f[:, None], "G": np.ones((f.size, 2, 2), complex), "fs_hz": fs})
    with pytest.raises(FormatError, match=rf"variable 'fs_hz' must be one finite number > 0 in {RANGE} .*got \[{re.escape(repr(fs))}\]"):
        read_frf_mat(p)


@pytest.mark.parametrize("value", ["1e300", "99", "2e7", "nan"])
def test_identify_fs_hz_outside_the_range_is_refused_before_reading(tmp_path, value):
    proc = run_nanoscan("identify", "absent.csv", "--fs-hz", value, "--out", "m.json", cwd=tmp_path)
    assert proc.returncode == 2
    assert f"--fs-hz must be a number in [100, 1e7] Hz (the stage loader's range of sample_rate_hz); got '{value}'" \
        in proc.stderr.strip().splitlines()[-1]


def test_identify_fs_hz_at_the_range_edges_is_taken():
    from nanoscan.cli.ident import _sample_rate

    assert (_sample_rate("100"), _sample_rate("1e7")) == (100.0, 1e7)
    with pytest.raises(argparse.ArgumentTypeError):
        _sample_rate("abc")


# -- .mat options with a CSV input ----------------------------------------------------------------

@pytest.mark.parametrize("argv,option", [
    (["identify", "f.csv", "--mat-frf", "G", "--no-plots", "--out", "m.json"], "--mat-frf"),
    (["identify", "f.csv", "--mat-coherence", "c", "--no-plots", "--out", "m.json"], "--mat-coherence"),
    (["frf-from-logs", "l.csv", "--mat-u", "uu", "--out", "o.csv"], "--mat-u"),
    (["frf-from-logs", "l.csv", "--mat-t", "t", "--mat-v", "v", "--out", "o.csv"], "--mat-t"),
])
def test_mat_options_with_a_csv_input_are_refused_naming_the_option(tmp_path, argv, option):
    _frf_file(tmp_path / "f.csv", [])
    (tmp_path / "l.csv").write_text("t,u_x,u_y,v_x,v_y\n0,0,0,0,0\n")
    before = sorted(os.listdir(tmp_path))
    proc = run_nanoscan(*argv, cwd=tmp_path)
    assert proc.returncode == 2
    line = proc.stderr.strip().splitlines()[-1]
    assert f"error: {option} applies to .mat inputs only; got the CSV input" in line, line
    assert sorted(os.listdir(tmp_path)) == before


def test_the_readers_refuse_variable_names_for_a_csv(tmp_path):
    from nanoscan.ident.readers import read_frf, read_log

    p = _frf_file(tmp_path / "f.csv", [])
    with pytest.raises(ArgumentError, match=r"^mat_names: variable names apply to \.mat files only; got \['frf'\]"):
        read_frf(p, mat_names={"frf": "G", "freq": None})
    assert read_frf(p, mat_names={"frf": None, "freq": None, "coherence": None}).freq_hz.size == 60
    with pytest.raises(ArgumentError, match=r"\.mat files only; got \['u'\]"):
        read_log(tmp_path / "l.csv", mat_names={"u": "uu"})


# -- scan: the feedforward's files ----------------------------------------------------------------

@pytest.mark.parametrize("option", ["--frf", "--model"])
def test_scan_refuses_a_missing_feedforward_file_before_the_work(tmp_path, option):
    proc = run_nanoscan("scan", "yong2009", "--controller", "c.json", "--feedforward", "inversion", option,
                        "missing.csv", "--no-plots", "--out", "s.npz", "-q", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == f"nanoscan scan: error: {option}: file not found: missing.csv"
    assert os.listdir(tmp_path) == []
    assert issubclass(InputNotFoundError, FileNotFoundError)


def test_scan_refuses_a_model_whose_rate_is_outside_the_range(tmp_path):
    from nanoscan.cli.scan import _model_and_frf

    p = _resonant_model(tmp_path / "m.json", fs_hz=0)
    args = argparse.Namespace(model=str(p), frf=None, controller=None, feedforward="inversion")
    with pytest.raises(FormatError, match=rf"m\.json: meta\.fs_hz must be a number in {RANGE} .*; got 0$"):
        _model_and_frf(args, None)
    ok = _resonant_model(tmp_path / "ok.json", fs_hz=40000.0)
    model, frf = _model_and_frf(argparse.Namespace(model=str(ok), frf=None, controller=None), None)
    assert model.nstates == 4 and frf is None


# -- export-hdl: one run with its manifest --------------------------------------------------------

def _snapshot(root):
    out = {}
    for dirpath, _, files in os.walk(root):
        for n in files:
            p = os.path.join(dirpath, n)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = fh.read()
    return out


def test_export_hdl_writes_its_set_with_the_manifest_beside_an_export_c_set(tmp_path):
    from nanoscan.export import examples
    from nanoscan.formats.controller_json import save

    save(examples.integral_notch(), tmp_path / "k.json")
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "notes.txt").write_text("mine")
    hdl = ["export-hdl", "k.json", "--out", "o", "--no-synth", "--vectors", "100", "-q"]
    proc = run_nanoscan(*hdl, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "wrote o/ns_ctrl_controller.v" in proc.stdout
    names = ["ns_ctrl_controller.v", "ns_ctrl_hdl.json", "ns_ctrl_tb.v", "ns_ctrl_vectors_codes.csv"]
    manifest = json.loads((tmp_path / "o" / ".nanoscan-run.json").read_text())
    assert manifest["files"] == names
    assert (tmp_path / "o" / "notes.txt").read_text() == "mine"          # the user's file carried over
    proc = run_nanoscan(*hdl[:-1], "--prefix", "p2", "-q", cwd=tmp_path)  # a second prefix: the first set kept
    assert proc.returncode == 0, proc.stderr
    files = json.loads((tmp_path / "o" / ".nanoscan-run.json").read_text())["files"]
    assert set(names) <= set(files) and "p2_controller.v" in files
    before = _snapshot(tmp_path)
    proc = run_nanoscan(*hdl[:-1], "--clock-hz", "2e5", cwd=tmp_path)        # fails in the export: nothing changes
    assert proc.returncode == 2 and "too slow" in proc.stderr
    assert _snapshot(tmp_path) == before
    assert not [n for n in os.listdir(tmp_path) if "staging" in n or ".old-" in n]


def test_export_hdl_names_the_controller_it_cannot_realize(tmp_path):
    from nanoscan.export import examples
    from nanoscan.formats.controller_json import to_dict

    doc = to_dict(examples.integral_notch())
    n = len(doc["x"]["A"])
    doc["x"]["A"] = [[1.5 if i == j else 0.0 for j in range(n)] for i in range(n)]   # poles at z = 1.5
    (tmp_path / "cu.json").write_text(json.dumps(doc))
    proc = run_nanoscan("export-hdl", "cu.json", "--out", "o", "--no-synth", "--vectors", "100", cwd=tmp_path)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1].startswith("nanoscan export-hdl: DesignError: cu.json: controller "
                                                           "cannot be scaled")
    assert sorted(os.listdir(tmp_path)) == ["cu.json"]


# -- frf-from-logs: a record the estimator refuses names its file ---------------------------------

@pytest.mark.parametrize("rows,words", [(["0,0,0,0,0", "1e-4,1,0,0,0"], "the record has 2 samples"),
                                        (["0,0,0,0,0", "1e-4,1,0,0,0", "-1,0,0,0,0"] + [f"{k}e-4,0,1,0,0" for k in
                                                                                      range(2, 80)],
                                         "t must")])
def test_frf_from_logs_names_the_log_whose_record_is_refused(tmp_path, rows, words):
    (tmp_path / "l.csv").write_text("t,u_x,u_y,v_x,v_y\n" + "\n".join(rows) + "\n")
    proc = run_nanoscan("frf-from-logs", "l.csv", "--out", "f.csv", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith(f"nanoscan frf-from-logs: error: l.csv: {words}")
    assert sorted(os.listdir(tmp_path)) == ["l.csv"]


def test_frf_from_logs_refuses_a_log_whose_rate_no_reader_would_take_back(tmp_path):
    # 50 Hz: its '# fs_hz: 50' header would be refused by identify; 1 kHz is in range and written
    rng = np.random.default_rng(0)
    for name, fs in (("slow.csv", 50.0), ("ok.csv", 1000.0)):
        t = np.arange(2048) / fs
        u = rng.standard_normal((t.size, 2))
        rows = np.column_stack([t, u, 0.5 * u + 0.01 * rng.standard_normal(u.shape)])
        (tmp_path / name).write_text("t,u_x,u_y,v_x,v_y\n" + "".join(",".join(map(repr, r)) + "\n"
                                                                     for r in rows.tolist()))
    proc = run_nanoscan("frf-from-logs", "slow.csv", "--out", "s.csv", cwd=tmp_path)
    assert proc.returncode == 2 and not (tmp_path / "s.csv").exists()
    assert re.search(rf"error: slow\.csv: the sample rate of t \[Hz\] must be a number in {RANGE} .*; got 50\.0",
                     proc.stderr.strip().splitlines()[-1])
    proc = run_nanoscan("frf-from-logs", "ok.csv", "--out", "o.csv", "-q", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert read_frf_csv(tmp_path / "o.csv").meta["fs_hz"] == pytest.approx(1000.0, rel=1e-9)


def test_identify_refuses_a_max_order_no_fit_of_the_file_could_reach(tmp_path):
    from nanoscan.ident.identification import max_order_for

    _frf_file(tmp_path / "f.csv", [])
    top = max_order_for(60)
    proc = run_nanoscan("identify", "f.csv", "--max-order", str(top + 1), "--no-plots", "--out", "m.json", cwd=tmp_path)
    assert proc.returncode == 2 and not (tmp_path / "m.json").exists()
    assert proc.stderr.strip().splitlines()[-1] == (
        f"nanoscan identify: error: --max-order must be <= {top}, the largest order the subspace fit supports with "
        f"the 60 frequency points of f.csv; got {top + 1}")


# -- the stage loader: a bad field of a file names the file -----------------------------------------

@pytest.mark.parametrize("old,new,words", [
    (None, "", "the stage description is empty"),
    ("sample_rate_hz = 40000.0", "sample_rate_hz = 0.0", "converters.sample_rate_hz: must be in [100, "),
    ("gain = 20.0", "gain = nan", "axes.x.amplifier.gain: must be a finite number"),
])
def test_a_stage_file_with_a_bad_field_is_refused_naming_the_file_and_key(tmp_path, old, new, words):
    from nanoscan.errors import ConfigError

    text = st.dumps(st.load("yong2009"))
    assert old is None or old in text
    p = tmp_path / "s.toml"
    p.write_text(new if old is None else text.replace(old, new, 1))
    with pytest.raises(ConfigError) as e:
        st.load(p)
    assert str(e.value).startswith(f"{p}: {words}"), str(e.value)
    p.write_text("format = ")
    with pytest.raises(ConfigError) as e:                                  # named once, not twice
        st.load(p)
    assert str(e.value).startswith(f"{p}: not valid TOML") and str(e.value).count(str(p)) == 1


@pytest.mark.parametrize("seed", ["-1", str(2**63)])
def test_measure_frf_names_a_seed_out_of_range(tmp_path, seed):
    proc = run_nanoscan("measure-frf", "yong2009", "--seconds", "0.5", "--seed", seed, "--out", "f.csv", cwd=tmp_path)
    assert proc.returncode == 2 and os.listdir(tmp_path) == []
    assert proc.stderr.strip().splitlines()[-1] == (f"nanoscan measure-frf: error: --seed must be an integer in "
                                                    f"[0, 2**63 - 1]; got {seed}")
