"""The drift monitor (issue 22, item 4): each axis's first resonance from a closed-loop log.

Oracle: the simulated stage's own first-mode frequencies (``nanoscan.robust.vary``); the logs are
64-line 100 Hz rasters of the paper design with all effects on (seed 1) and the drive dither
(``nanoscan.robust.drift.dither``) added to the controller's output.
"""
import json

import numpy as np
import pytest

import nanoscan.formats.controller_json as ctl
from nanoscan.errors import ConfigError
from nanoscan.robust import drift
from nanoscan.robust.vary import vary_stage
from nanoscan.scan.raster_scan import lead_in, make_raster
from nanoscan.sim.core import simulate
from _cli import run_nanoscan


def _log(stage, ctrl, f1=1.0, gain=1.0, *, dither=True, lines=64):
    r = make_raster(range_m=10e-6, lines=lines, rate_hz=100.0, fs_hz=stage.fs_hz)
    pre = lead_in(r.reference[0], stage.fs_hz, 0.05)
    ref, k0 = np.vstack([pre, r.reference]), pre.shape[0]
    true = vary_stage(stage, f1_scale=f1, gain_x_scale=gain, gain_y_scale=gain)
    d = drift.dither(ref.shape[0], stage.fs_hz, stage.modes_of("x")[0].freq_hz) if dither else None
    sim = simulate(true, ref, ctrl, seed=1, u_ff=d)
    g = np.array([stage.sensor_gain(a) for a in "xy"])
    return drift.Log(r=ref[k0:] / g, v=sim.measured[k0:] / g, u=sim.control[k0:], fs_hz=stage.fs_hz, source="sim",
                     line_rate_hz=100.0)


def _errors(rep, stage, f1):
    return {a: rep.axes[a].f1_hz / (stage.modes_of(a)[0].freq_hz * f1) - 1.0 for a in "xy"}


def test_nominal_and_drifted_f1_within_1_percent_on_both_axes(yong2009, paper_design):
    paper_design = paper_design.controller
    for f1 in (1.0, 1.05):
        rep = drift.drift_report(_log(yong2009, paper_design, f1), paper_design, yong2009)
        err = _errors(rep, yong2009, f1)
        assert all(abs(e) < 0.01 for e in err.values()), err
        assert all(rep.axes[a].resolved for a in "xy")
    assert not rep.ok and rep.axes["x"].margin_percent < 2.0     # x1.05 is within 2 % of the 1.068 boundary


@pytest.mark.slow
@pytest.mark.parametrize("f1", [0.9, 1.0, 1.05])
@pytest.mark.parametrize("gain", [0.9, 1.1])
def test_every_estimate_within_1_percent_at_f1_and_gain_offsets(yong2009, paper_design, f1, gain):
    paper_design = paper_design.controller
    rep = drift.drift_report(_log(yong2009, paper_design, f1, gain), paper_design, yong2009)
    err = _errors(rep, yong2009, f1)
    assert all(abs(e) < 0.01 for e in err.values()), err


def test_short_log_refused_saying_how_long_it_must_be(yong2009, paper_design):
    paper_design = paper_design.controller
    log = _log(yong2009, paper_design, lines=8)
    with pytest.raises(ConfigError, match=r"must be at least 0\.5 s \(20000 samples at 40000 Hz"):
        drift.drift_report(log, paper_design, yong2009)


def test_cli_check_json_exit_codes_and_bad_input(yong2009, paper_design, tmp_path):
    paper_design = paper_design.controller
    cf = tmp_path / "c.json"
    ctl.save(paper_design, cf)
    for f1, rc in ((1.0, 0), (1.05, 1)):
        log = _log(yong2009, paper_design, f1)
        path = tmp_path / f"log{f1}.csv"
        drift.write_csv_log(path, np.arange(log.r.shape[0]) / log.fs_hz, log.r, log.v, log.u)
        p = run_nanoscan("check", path, "--controller", cf, "--json", timeout=300)
        assert p.returncode == rc, p.stderr
        doc = json.loads(p.stdout)
        for a in "xy":
            assert set(("f1_hz", "drift_percent", "margin_percent")) <= set(doc["axes"][a])
            assert abs(doc["axes"][a]["drift_percent"] - (f1 - 1) * 100) < 1.0
    bad = tmp_path / "bad.csv"
    bad.write_text("t,r_x,r_y\n0,0,0\n")
    p = run_nanoscan("check", bad, "--controller", cf)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "missing column(s) v_x, v_y, u_x, u_y" in p.stderr


@pytest.fixture(scope="module")
def drifted_toml(yong2009, tmp_path_factory):
    from nanoscan.stage.family import stage_toml

    path = tmp_path_factory.mktemp("drifted") / "f105.toml"
    path.write_text(stage_toml(vary_stage(yong2009, f1_scale=1.05)))
    return path


def test_scan_dither_makes_its_npz_a_log_the_monitor_reads(yong2009, paper_design, drifted_toml, tmp_path):
    # scan --dither-mv adds drift.dither (as the RT loop's --dither-mv); check reads the scan's .npz:
    # on the stage at f1 x1.05 both axes within 1 % of the true +5 %, margin below 2 %: exit 1
    cf = tmp_path / "c.json"
    ctl.save(paper_design.controller, cf)
    npz = tmp_path / "log.npz"
    p = run_nanoscan("scan", drifted_toml, "--controller", cf, "--lines", "64", "--dither-mv", "20", "--out", npz,
                     "--no-plots", "--quiet")
    assert p.returncode == 0, p.stderr
    q = run_nanoscan("check", npz, "--controller", cf, "--json")
    assert q.returncode == 1, q.stderr
    doc = json.loads(q.stdout)
    for a in "xy":
        assert abs(doc["axes"][a]["drift_percent"] - 5.0) < 1.0, doc["axes"][a]


def test_an_undithered_scan_log_is_not_resolved_rather_than_a_confident_wrong_drift(yong2009, paper_design, tmp_path):
    # the raster's own bins (through the hysteresis) are not the linear response the fit assumes: the
    # nominal stage's undithered log used to give f1 x0.75 at +-4e-7 %; now neither axis is resolved
    paper_design = paper_design.controller
    rep = drift.drift_report(_log(yong2009, paper_design, dither=False), paper_design, yong2009)
    assert not rep.ok and not any(rep.axes[a].resolved for a in "xy")
    assert all(rep.axes[a].to_dict()["f1_hz"] is None for a in "xy")


@pytest.mark.parametrize("args,words", [
    (("--dither-mv", "0"), "must be in (0, 1000] mV rms; got 0.0"),
    (("--dither-mv", "2000"), "must be in (0, 1000] mV rms; got 2000.0"),
    (("--dither-mv", "nan"), "must be in (0, 1000] mV rms; got nan"),
    (("--dither-mv", "20", "--controller", "none"), "it needs a --controller and --feedforward none"),
])
def test_a_bad_dither_is_refused_in_one_line_before_the_work(tmp_path, args, words):
    out = tmp_path / "s.npz"
    p = run_nanoscan("scan", "yong2009", *args, "--out", out, "--no-plots")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and words in p.stderr, p.stderr
    assert not out.exists()
