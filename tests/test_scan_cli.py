"""`nanoscan scan` as a user runs it (subprocess)."""
import json
import subprocess
import sys

import control as ct
import numpy as np
import pytest

from nanoscan.formats import controller_json as ctl
from nanoscan.stage import load
from _cli import run_nanoscan


def run(*args, cwd=None):
    return run_nanoscan(*args, cwd=cwd, timeout=300)


def write_integral_controller(path, fs=40e3, crossover_hz=50.0):
    dt = 1 / fs
    dc = load("yong2009").dc_gain()

    def integ(k):
        return ct.ss([[1.0]], [[dt]], [[k]], [[0.0]], dt)

    ctl.save(ctl.Controller(fs_hz=fs, x=integ(2 * np.pi * crossover_hz / dc[0, 0]),
                            y=integ(2 * np.pi * crossover_hz / dc[1, 1]), meta={"kind": "integrator"}), path)
    return path


def test_open_loop_scan_prints_json_and_writes_npz_and_figures(tmp_path):
    out = tmp_path / "scan.npz"
    p = run("scan", "yong2009", "--controller", "none", "--rate", "100", "--lines", "16", "--range", "10e-6",
            "--seed", "2", "--out", str(out), "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["loop"] == "open" and doc["samples"] == 6400
    m = doc["metrics_nm"]
    for key in ("y_line_rms_measured_nm", "y_line_rms_true_nm", "x_rms_measured_nm", "x_rms_true_nm",
                "y_peak_measured_nm", "x_peak_true_nm"):
        assert key in m and m[key] > 0
    assert out.exists()
    for fig in ("scan_raster.png", "scan_traces.png"):
        assert (tmp_path / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with np.load(out) as z:
        assert z["position"].shape == (6400, 2)


def _table(stdout: str) -> dict:
    """Return {label: (sensor, true)} of the printed metrics table [nm]."""
    rows = {}
    for line in stdout.splitlines():
        parts = line.rsplit(None, 2)
        if len(parts) == 3 and parts[0].strip() in LABELS:
            rows[parts[0].strip()] = (float(parts[1]), float(parts[2]))
    return rows


LABELS = ("Y line RMS (Table 1)", "Y line peak", "Y vs reference RMS", "Y vs reference peak", "X tracking RMS",
          "X tracking peak")


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def test_closed_loop_scan_prints_the_metrics_of_the_time_series_it_wrote(tmp_path):
    k = write_integral_controller(tmp_path / "controller.json")
    out = tmp_path / "cl.npz"
    p = run("scan", "yong2009", "--controller", str(k), "--rate", "40", "--lines", "8", "--out", str(out), "--no-plots")
    assert p.returncode == 0, p.stderr
    assert "closed-loop raster on yong2009: 8 lines x 10 um at 40 Hz" in p.stdout
    assert not (tmp_path / "cl_raster.png").exists()
    assert f"  wrote {out}" in p.stdout.splitlines() and "replaced" not in p.stdout
    rows = _table(p.stdout)
    assert set(rows) == set(LABELS)
    # oracle: the errors recomputed from the saved series over the central window (X reference in
    # the central 90 %), each Y line's own mean removed for the line figures (docs/metrics.md)
    with np.load(out) as z:
        w = z["x_central"]
        ref, line = z["reference"][w], z["line"][w]
        for col, key in ((0, "measured"), (1, "position")):
            got = {name: rows[name][col] for name in LABELS}
            y = z[key][w][:, 1]
            means = {i: y[line == i].mean() for i in np.unique(line)}
            y_dev = y - np.array([means[i] for i in line])
            want = {"Y line RMS (Table 1)": _rms(y_dev), "Y line peak": np.abs(y_dev).max(),
                    "Y vs reference RMS": _rms(y - ref[:, 1]), "Y vs reference peak": np.abs(y - ref[:, 1]).max(),
                    "X tracking RMS": _rms(ref[:, 0] - z[key][w][:, 0]),
                    "X tracking peak": np.abs(ref[:, 0] - z[key][w][:, 0]).max()}
            for name in LABELS:
                assert got[name] == pytest.approx(want[name] * 1e9, abs=0.006), (key, name)   # printed to 0.01 nm


def test_default_out_is_named_in_help_and_an_earlier_scan_replaced_is_said(tmp_path):
    h = run("scan", "--help")
    assert h.returncode == 0 and "default scan.npz in" in " ".join(h.stdout.split())
    first = run("scan", "yong2009", "--lines", "4", "--no-plots", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert (tmp_path / "scan.npz").is_file() and "replaced" not in first.stdout
    with np.load(tmp_path / "scan.npz") as z:
        assert z["position"].shape == (1600, 2)            # 4 lines at 100 Hz, 40 kHz
    second = run("scan", "yong2009", "--lines", "4", cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    assert second.stdout.splitlines()[-1] == "  replaced earlier scan.npz"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan.npz", "scan_raster.png", "scan_traces.png"]
    third = run("scan", "yong2009", "--lines", "4", "--json", cwd=tmp_path)
    assert json.loads(third.stdout)["replaced"] == ["scan.npz", "scan_raster.png", "scan_traces.png"]


def test_the_sensor_lag_line_is_the_chains_group_delay():
    from scipy import signal

    from nanoscan.cli.scan import sensor_gap_line, sensor_lag_s
    from nanoscan.scan.trajectory import raster

    stage = load("yong2009")
    sen = stage.axes["x"].sensor
    # oracle: -d(phase)/d(omega) of scipy's analog Butterworth at 1 Hz, plus the transport delay
    b, a = signal.butter(sen.lowpass_order, 2 * np.pi * sen.lowpass_hz, analog=True)
    w = 2 * np.pi * np.array([0.999, 1.001])
    _, h = signal.freqs(b, a, worN=w)
    group = -np.diff(np.unwrap(np.angle(h)))[0] / np.diff(w)[0]
    assert sensor_lag_s(stage) == pytest.approx(group + sen.delay_s, rel=1e-6)
    assert sensor_lag_s(stage) == pytest.approx(75e-6, abs=0.1e-6)       # DESIGN.md: about 75 us on yong2009
    text = sensor_gap_line(stage, raster(range_m=10e-6, lines=16, rate_hz=100.0, fs_hz=stage.fs_hz))
    assert "reads 75 us behind the motion (9 kHz 2nd-order low-pass + 50 us delay)" in text
    assert "150 nm at this 2 mm/s line speed" in text      # 75 us x 2 x 10 um x 100 Hz


@pytest.mark.parametrize(
    "args, match",
    [
        (["--rate", "5000"], "rate_hz must be in (0, 4000]"),
        (["--lines", "0"], "lines must be an integer in [1, 65536]; got 0"),
        (["--range", "30e-6"], "range_m must be in (0, 2e-05] m"),
        (["--disable", "friction"], "--disable: unknown effect 'friction'"),
        (["--lead-in", "-1"], "lead_in_s must be in [0, 10] s; got -1.0"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, args, match):
    p = run("scan", "yong2009", "--controller", "none", "--out", str(tmp_path / "s.npz"), *args)
    assert p.returncode == 2
    assert match in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "s.npz").exists()


def test_controller_for_another_sample_rate_exits_2(tmp_path):
    k = write_integral_controller(tmp_path / "k20.json", fs=20e3)
    p = run("scan", "yong2009", "--controller", str(k), "--lines", "4", "--out", str(tmp_path / "s.npz"))
    assert p.returncode == 2
    assert "controller fs_hz must equal the stage's sample rate 40000 Hz; got 20000" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_missing_controller_file_exits_2(tmp_path):
    p = run("scan", "yong2009", "--controller", str(tmp_path / "nope.json"), "--out", str(tmp_path / "s.npz"))
    assert p.returncode == 2 and "controller file not found" in p.stderr and "nope.json" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not (tmp_path / "s.npz").exists()


def test_out_naming_the_controller_is_refused_and_the_controller_kept(tmp_path):
    k = write_integral_controller(tmp_path / "k.json")
    before = k.read_bytes()
    p = run("scan", "yong2009", "--controller", str(k), "--lines", "4", "--out", str(k))
    assert p.returncode == 2 and "is also an input" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert k.read_bytes() == before


def test_out_in_a_read_only_directory_fails_before_the_scan(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if __import__("os").access(ro, __import__("os").W_OK):
            pytest.skip("running as a user who may write anywhere")
        p = run("scan", "yong2009", "--controller", "none", "--lines", "4", "--out", str(ro / "s.npz"))
    finally:
        ro.chmod(0o755)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert p.stderr.startswith("nanoscan scan: error: ") and str(ro) in p.stderr, p.stderr
    assert list(ro.iterdir()) == []



def test_a_recorded_source_is_found_beside_its_record_when_used_from_elsewhere(tmp_path, monkeypatch):
    # a run directory (controller.json whose meta.source says "out/paper/model.json", model.json
    # beside it) used from another working directory: the model beside the controller is taken
    from nanoscan.cli.scan import _beside

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "model.json").write_text("{}")
    (run_dir / "controller.json").write_text("{}")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert _beside("out/paper/model.json", run_dir / "controller.json") == str(run_dir / "model.json")
    assert _beside("out/paper/none.json", run_dir / "controller.json") == "out/paper/none.json"
    (elsewhere / "out" / "paper").mkdir(parents=True)
    (elsewhere / "out" / "paper" / "model.json").write_text("{}")
    assert _beside("out/paper/model.json", run_dir / "controller.json") == "out/paper/model.json"


def test_controller_arith_q31_runs_the_integer_controller_in_the_loop(tmp_path, paper_design):
    """Issue 23 item 4: scan --controller-arith q31 replays the exact integer step in the loop; Table 1's
    Y figure comes within 2 % of float64, and q15 (16-bit states) is measurably worse."""
    from nanoscan.formats import controller_json
    c = tmp_path / "c.json"
    controller_json.save(paper_design.controller, c)
    y = {}
    for arith in ("float64", "q31", "q15"):
        r = run_nanoscan("scan", "yong2009", "--controller", c, "--lines", "64", "--no-plots", "--json",
                         "--controller-arith", arith, "--out", tmp_path / f"{arith}.npz")
        assert r.returncode == 0, r.stderr
        doc = json.loads(r.stdout)
        assert doc["controller_arith"] == arith
        y[arith] = doc["metrics_nm"]["y_line_rms_measured_nm"]
    assert y["q31"] == pytest.approx(y["float64"], rel=0.02)
    assert y["q15"] > 1.1 * y["float64"]              # 15.8 vs 14.0 nm at 64 lines, seed 0
    r = run_nanoscan("scan", "yong2009", "--controller-arith", "q31", "--out", tmp_path / "o.npz")
    assert r.returncode == 2 and "--controller-arith q31 needs a --controller" in r.stderr
