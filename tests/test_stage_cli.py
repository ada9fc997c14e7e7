"""`nanoscan stage ...` run as a user runs it."""
import json

import numpy as np
import pytest

import dataclasses

import nanoscan.stage as st
from nanoscan.formats.frf_csv import read_frf_csv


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
    run_cli("stage", "dump", "yong2009", "--out", out, "--plain", check=True)
    assert st.load(out) == st.load("yong2009")


def test_stage_dump_writes_a_commented_template_that_loads(run_cli, tmp_path):
    out = tmp_path / "template.toml"
    run_cli("stage", "dump", "yong2009", "--out", out, check=True)
    text = out.read_text()
    mine = st.load(out)
    ref = st.load("yong2009")
    assert mine.name == "my-stage" and "yong2009" not in mine.name
    assert mine == dataclasses.replace(ref, name=mine.name, description=mine.description)
    # every key line carries a comment with its unit or range
    keys = [ln for ln in text.splitlines() if "=" in ln and not ln.startswith(("#", "["))]
    assert len(keys) == 3 + 4 + 2 * (1 + 6 + 5 + 3 + 3 + 3) + 7 * len(ref.modes) + 4
    for ln in keys:
        assert "  # " in ln and len(ln.split("  # ", 1)[1]) > 8, ln
    assert 'sample_rate_hz = 40000.0  # [100, 1e7] Hz' in text


def test_stage_dump_refuses_its_input_as_output(run_cli, tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(st.dumps(st.load("yong2009")))
    before = f.read_text()
    r = run_cli("stage", "dump", f, "--out", f)
    assert r.returncode == 2 and "is also an input" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert f.read_text() == before


def test_stage_frf_empty_out_is_one_line(run_cli):
    r = run_cli("stage", "frf", "yong2009", "--out", "")
    assert r.returncode == 2 and "--out: the output path is empty" in r.stderr
    assert "Traceback" not in r.stderr


def test_stage_show_without_cross_coupling(run_cli, tmp_path):
    """Issue 15 item 7: a stage without coupling said 'math domain error'."""
    text = st.dumps(st.load("yong2009"))
    for key in ("gain_xy", "gain_yx"):
        text = "\n".join(f"{key} = 0.0" if ln.startswith(key + " =") else ln for ln in text.splitlines())
    p = tmp_path / "decoupled.toml"
    p.write_text(text)
    r = run_cli("stage", "show", p)
    assert r.returncode == 0, r.stderr
    assert "|G_yx/G_xx| = none (no coupling)" in r.stdout
    d = json.loads(run_cli("stage", "show", p, "--json", check=True).stdout)
    assert d["cross_coupling_db_100hz"] == {"yx": None, "xy": None}


def test_stage_from_model_writes_a_loadable_stage_with_sources(run_cli, tmp_path):
    """`stage from-model`: the identified model of a stage comes back as a stage file whose
    FRF matches the original (oracle: the original stage's exact FRF)."""
    from nanoscan.formats import lti_json
    from nanoscan.formats.frf_csv import FRF
    from nanoscan.ident import identify

    f = np.geomspace(10, 1e4, 1500)
    res = identify(FRF(freq_hz=f, G=st.load("yong2009").frf(f)))       # as `nanoscan identify` fits it
    model = tmp_path / "model.json"
    lti_json.save(res.model, model, meta={"fmin_hz": res.fmin_hz, "fmax_hz": res.fmax_hz})
    settings = tmp_path / "s.toml"
    settings.write_text('name = "lab"\n[sensor]\ngain_m_per_v = 2.5e-6\n')
    out = tmp_path / "lab.toml"
    r = run_cli("stage", "from-model", model, "--settings", settings, "--out", out, check=True)
    assert "4 modes" in r.stdout
    text = out.read_text()
    assert "gain_m_per_v = 2.5e-06  # settings (" in text and "sample_rate_hz = 40000.0  # default: 40 kHz" in text
    lab, ref = st.load(out), st.load("yong2009")
    f = np.geomspace(10, 1e4, 500)
    G, Gr = lab.frf(f), ref.frf(f)
    assert lab.name == "lab"
    for a in range(2):
        for b in range(2):
            assert np.max(np.abs(G[:, a, b] - Gr[:, a, b])) < 0.03 * np.max(np.abs(Gr[:, a, b]))
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensor]\ngain_m_per_v = 0.0\n")
    r = run_cli("stage", "from-model", model, "--settings", bad, "--out", tmp_path / "x.toml")
    assert r.returncode == 2 and "sensor.gain_m_per_v: must be in (0, 0.01]; got 0.0" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.toml").exists()
