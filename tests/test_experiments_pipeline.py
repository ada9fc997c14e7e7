"""`nanoscan pipeline` (issue 11 item 4): any stage or a measured FRF -> design -> scans -> noise -> report.

Oracles: the stage file's own numbers (its modes), the closed forms of the rate rule, the
design's verification contract (achieved norm within 1 % of gamma), the paper's orderings
(closed loop below open loop at the highest rate), and the error contract of docs/errors.md.
"""
import json
import math
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.experiments.pipeline import parse_rates, resolve_rates
from nanoscan.formats import FRF, write_frf_csv
from _cli import run_nanoscan

ROOT = Path(__file__).resolve().parents[1]
PRESET = ROOT / "src" / "nanoscan" / "stage" / "presets" / "yong2009.toml"


def _run(*args, timeout=600):
    return run_nanoscan(*args, timeout=timeout)


def _preset_first_mode_hz():
    doc = tomllib.loads(PRESET.read_text(encoding="utf-8"))
    return min(m["freq_hz"] for m in doc["modes"])


# -- rates ------------------------------------------------------------------------------------

def test_rates_in_hz_and_percent_of_the_first_resonance():
    assert parse_rates("1%,2%,4%") == ((1.0, "%"), (2.0, "%"), (4.0, "%"))
    assert parse_rates("40, 60Hz,100") == ((40.0, "Hz"), (60.0, "Hz"), (100.0, "Hz"))
    f1 = 2682.13
    assert resolve_rates(parse_rates("1%,2%,4%"), f1) == (26.82, 53.64, 107.29)   # 0.01 f1, rounded to 0.01 Hz
    assert resolve_rates(parse_rates("40,60,100"), f1) == (40, 60, 100)
    assert resolve_rates(parse_rates("1%,26.82"), f1) == (26.82,)                 # duplicates dropped


@pytest.mark.parametrize("spec,words", [("", "at least one rate"), ("abc", "got 'abc'"), ("0", "(0, 5000]"),
                                        ("-3%", "got '-3%'"), ("30%", "(0, 25]"), ("1e9", "(0, 5000]"),
                                        ("nan", "got 'nan'")])
def test_bad_rates_are_refused_in_one_line(spec, words):
    with pytest.raises(ConfigError) as e:
        parse_rates(spec)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_percent_rates_need_a_resonance():
    with pytest.raises(ConfigError, match="no resonance to take a percentage of"):
        resolve_rates(parse_rates("2%"), math.inf)


# -- bad input: one line, exit 2, nothing written ---------------------------------------------

def _one_line_exit_2(p, out: Path, words: str):
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("nanoscan pipeline: error: ") and words in last, p.stderr[-2000:]
    assert "Traceback" not in p.stderr
    assert not out.exists(), sorted(out.iterdir())


@pytest.mark.parametrize("args,words", [
    ((), "exactly one of"),
    (("yong2009", "--frf", "x.csv"), "exactly one of"),
    (("yong2009", "--settings", "s.toml"), "--settings applies to the --frf route only"),
    (("yong2009", "--rates", "2%,x"), "got 'x'"),
    (("--frf", "missing.csv"), "missing.csv"),
    (("no-such-stage",), "no-such-stage"),
])
def test_bad_arguments_are_one_line_exit_2_and_nothing_written(tmp_path, args, words):
    out = tmp_path / "run"
    _one_line_exit_2(_run("pipeline", *args, "--out", out, "--quiet"), out, words)


def _first_order_frf(path):
    """A 2x2 FRF of first-order lags (no resonance at all), 10 Hz - 10 kHz."""
    f = np.geomspace(10, 10e3, 400)
    g = 2.0 / (1 + 1j * f / 300.0)
    G = np.zeros((f.size, 2, 2), complex)
    G[:, 0, 0], G[:, 1, 1], G[:, 0, 1], G[:, 1, 0] = g, -g, 0.01 * g, 0.01 * g
    write_frf_csv(path, FRF(freq_hz=f, G=G, coherence=np.ones((f.size, 2, 2))))
    return path


def test_an_frf_without_resonance_is_one_line_exit_2_and_nothing_written(tmp_path):
    out = tmp_path / "run"
    p = _run("pipeline", "--frf", _first_order_frf(tmp_path / "lag.csv"), "--out", out, "--quiet")
    assert p.returncode == 2, p.stderr[-2000:]
    last = p.stderr.strip().splitlines()[-1]
    assert "resonance" in last and last.startswith("nanoscan pipeline: error: "), p.stderr[-2000:]
    assert not out.exists()


def test_reproduce_with_another_stage_points_to_pipeline(tmp_path):
    p = _run("reproduce", "--stage", "my.toml", "--out", tmp_path / "r")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "nanoscan pipeline my.toml" in p.stderr, p.stderr


# -- whole runs (slow) ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def stage_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pl") / "yong"
    p = _run("pipeline", "yong2009", "--fast", "--out", out)
    return out, p


@pytest.mark.slow
def test_stage_route_writes_the_report_and_every_key(stage_run):
    out, p = stage_run
    assert p.returncode == 0, p.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    f1 = _preset_first_mode_hz()
    assert m["stage"]["first_resonance_hz"] == pytest.approx(f1, rel=1e-12)      # the stage file's lowest mode
    rates = [round(q * f1, 2) for q in (0.01, 0.02, 0.04)]
    assert m["settings"]["rates_hz"] == pytest.approx(rates)
    for ax in "xy":
        assert m["identification"][ax]["first_resonance_hz"] == pytest.approx(f1, rel=0.03)
        d = m["design"][ax]
        assert set(d) >= {"gamma", "achieved_norm", "gain_margin_db", "phase_margin_deg", "s_bandwidth_hz"}
        assert abs(d["achieved_norm"] / d["gamma"] - 1) <= 0.01            # a design is only a verified one
        assert d["gain_margin_db"] > 0 and d["phase_margin_deg"] > 0 and d["s_bandwidth_hz"] > 0
    assert sorted(m["scans"], key=float) == [f"{r:.2f}".rstrip("0").rstrip(".") for r in rates]
    for lab, per_loop in m["scans"].items():
        for loop in ("open_loop", "closed_loop"):
            assert set(per_loop[loop]) == {"y_line_rms_true_nm", "y_line_rms_measured_nm", "x_rms_true_nm",
                                           "x_rms_measured_nm"}
    top = max(m["scans"], key=float)
    assert m["scans"][top]["closed_loop"]["y_line_rms_measured_nm"] < m["scans"][top]["open_loop"]["y_line_rms_measured_nm"]
    assert {"measured_sigma_nm", "projected_sigma_nm", "true_sigma_nm", "resolution_nm", "supported_lines"} <= set(m["noise"])
    assert m["runtime_s"] > 0 and "failed_step" not in m
    # the guard's verdict on the loop the scans closed (issue 22), the controller of the run on the stage
    from nanoscan.formats import controller_json as ctl
    from nanoscan.sim.loop import controller_ss, spectral_radius
    from nanoscan.stage import load

    rho = spectral_radius(load("yong2009"), controller_ss(ctl.load(out / "controller.json")))
    assert m["loop"]["stable"] is True and m["loop"]["spectral_radius"] == pytest.approx(rho, rel=1e-12) and rho < 1
    assert m["loop"]["rate_hz"] == pytest.approx(max(rates))
    html = (out / "report.html").read_text()
    for src in re.findall(r"<img src='([^']+)'", html):
        assert (out / src).is_file(), src
    # an any-stage report does not pretend to be the paper's: no comparison with its Table 1 or figures
    assert "ours vs the paper" not in html and "compare the paper" not in html


@pytest.mark.slow
def test_frf_route_rebuilds_the_stage_and_reports_only_what_the_sensor_sees(stage_run, tmp_path):
    out, p = stage_run
    assert p.returncode == 0, p.stderr[-3000:]
    run = tmp_path / "frf_run"
    q = _run("pipeline", "--frf", out / "frf.csv", "--fast", "--rates", "40,100", "--out", run)
    assert q.returncode == 0, q.stderr[-3000:]
    m = json.loads((run / "metrics.json").read_text())
    assert m["settings"]["route"] == "frf" and m["settings"]["rates_hz"] == [40, 100]
    assert m["stage"]["first_resonance_hz"] == pytest.approx(_preset_first_mode_hz(), rel=0.03)
    for lab in ("40", "100"):
        for loop in ("open_loop", "closed_loop"):
            assert set(m["scans"][lab][loop]) == {"y_line_rms_measured_nm", "x_rms_measured_nm"}
    assert m["scans"]["100"]["closed_loop"]["y_line_rms_measured_nm"] < m["scans"]["100"]["open_loop"]["y_line_rms_measured_nm"]
    for ax in "xy":
        assert abs(m["design"][ax]["achieved_norm"] / m["design"][ax]["gamma"] - 1) <= 0.01


@pytest.mark.slow
def test_frf_route_refuses_settings_that_contradict_the_model(stage_run, tmp_path):
    out, p = stage_run
    assert p.returncode == 0, p.stderr[-3000:]
    s = tmp_path / "s.toml"
    s.write_text("[sensor]\ngain_m_per_v = 0.0\n")
    run = tmp_path / "bad"
    q = _run("pipeline", "--frf", out / "frf.csv", "--settings", s, "--fast", "--out", run, "--quiet")
    assert q.returncode == 2, q.stderr[-2000:]
    assert "gain_m_per_v" in q.stderr.strip().splitlines()[-1] and not run.exists()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 11])
def test_stage_route_on_random_stages_gives_verified_designs(tmp_path, seed):
    # Evidence beyond yong2009: stages drawn from the documented random family (nanoscan.stage.family)
    from nanoscan.stage.family import random_stage, stage_toml

    stage = random_stage(seed)
    f = tmp_path / "stage.toml"
    f.write_text(stage_toml(stage))
    out = tmp_path / "run"
    p = _run("pipeline", f, "--fast", "--rates", "2%", "--out", out, "--quiet")
    assert p.returncode == 0, p.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    f1 = min(mode.freq_hz for mode in stage.modes)
    assert m["stage"]["first_resonance_hz"] == pytest.approx(f1, rel=1e-12)
    assert m["settings"]["rates_hz"] == pytest.approx([round(0.02 * f1, 2)])
    for ax in "xy":
        d = m["design"][ax]
        assert abs(d["achieved_norm"] / d["gamma"] - 1) <= 0.01
        assert d["gain_margin_db"] > 0 and d["phase_margin_deg"] > 0
    (lab,) = m["scans"]
    assert set(m["scans"][lab]) == {"open_loop", "closed_loop"}
