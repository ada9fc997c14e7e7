"""`nanoscan stage ...` run as a user runs it."""
import json

import numpy as np
import pytest

from nanoscan.ident.frf_io import read_frf_csv
import nanoscan.stage as st


def test_stage_show_json_keys(run_cli):
    p = run_cli("stage", "show", "yong2009", "--json", check=True)
    d = json.loads(p.stdout)
    assert d["modes_hz"]["x"][0] == pytest.approx(2682.13, rel=1e-6)
    assert len(d["modes_hz"]["y"]) == 3
    assert d["dc_gain"]["yy"] < 0 < d["dc_gain"]["xx"]
    assert d["cross_coupling_db_100hz"]["yx"] < -35


def test_stage_show_text(run_cli):
    p = run_cli("stage", "show", "yong2009", check=True)
    assert "charge drive" in p.stdout and "voltage drive" in p.stdout and "2.682 kHz" in p.stdout


def test_stage_frf_writes_exact_frf(run_cli, tmp_path):
    out = tmp_path / "f.csv"
    run_cli("stage", "frf", "yong2009", "--out", out, "--fmin", 10, "--fmax", 1e4, "--points", 300, check=True)
    frf = read_frf_csv(out)
    assert frf.freq_hz.size == 300
    assert np.allclose(frf.G, st.load("yong2009").frf(frf.freq_hz), rtol=1e-12)


def test_bad_stage_file_exit_2_one_line(run_cli, tmp_path):
    text = st.dumps(st.load("yong2009")).replace("bits = 16", "bits = 3")
    p = tmp_path / "bad.toml"
    p.write_text(text)
    r = run_cli("stage", "show", p)
    assert r.returncode == 2
    assert "converters.bits: must be in [4, 32]; got 3" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_bad_frf_range_exit_2(run_cli, tmp_path):
    r = run_cli("stage", "frf", "yong2009", "--out", tmp_path / "f.csv", "--fmin", 100, "--fmax", 10)
    assert r.returncode == 2 and "--fmax must exceed --fmin" in r.stderr


def test_stage_dump_round_trips(run_cli, tmp_path):
    out = tmp_path / "mine.toml"
    run_cli("stage", "dump", "yong2009", "--out", out, check=True)
    assert st.load(out) == st.load("yong2009")
