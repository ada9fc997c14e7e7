"""`nanoscan noise` as a user runs it (subprocess)."""
import json
import subprocess
import sys

import math
import re

import control as ct
import numpy as np
import pytest

from nanoscan.formats import controller_json as ctl
from nanoscan.stage import load
from _cli import run_nanoscan

# docs/calibration.md: the yong2009 sensor's white noise at the ADC, sigma = density x sqrt(fs/2) = 4.5 nm.
CALIBRATED_SENSOR_SIGMA_NM = 4.5


def write_integral_controller(path, fs=40e3, crossover_hz=50.0):
    """Write a plain integrator per axis, k dt / (z - 1), crossing over near ``crossover_hz``."""
    dt = 1 / fs
    dc = load("yong2009").dc_gain()

    def integ(k):
        return ct.ss([[1.0]], [[dt]], [[k]], [[0.0]], dt)

    ctl.save(ctl.Controller(fs_hz=fs, x=integ(2 * np.pi * crossover_hz / dc[0, 0]),
                            y=integ(2 * np.pi * crossover_hz / dc[1, 1])), path)
    return path


def run(*args):
    return run_nanoscan(*args, timeout=300)


def test_noise_prints_json_with_the_resolution_and_line_count(tmp_path):
    k = write_integral_controller(tmp_path / "controller.json")
    fig = tmp_path / "noise.png"
    p = run("noise", "yong2009", "--controller", str(k), "--seconds", "0.5", "--seed", "1", "--json",
            "--plot", str(fig))
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["axis"] == "y" and doc["seed"] == 1
    assert doc["resolution_nm"] == pytest.approx(6 * doc["projected_sigma_nm"], rel=1e-12)
    lines = doc["supported_lines"]
    assert lines & (lines - 1) == 0 and lines <= doc["supported_lines_exact"] < 2 * lines
    assert doc["projected_sigma_nm"] < doc["measured_sigma_nm"]
    assert set(doc["per_axis"]) == {"x", "y"}
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_noise_prints_a_summary(tmp_path):
    k = write_integral_controller(tmp_path / "controller.json")
    p = run("noise", "yong2009", "--controller", str(k), "--seconds", "0.5")
    assert p.returncode == 0, p.stderr
    assert "resolution (6 sigma, projected)" in p.stdout
    assert "supported lines over 10 um" in p.stdout


@pytest.fixture(scope="module")
def noise_runs(tmp_path_factory):
    """The JSON and the summary of one ``noise`` run (seed 1, 0.5 s), and the JSON of seed 2."""
    tmp = tmp_path_factory.mktemp("noise")
    k = write_integral_controller(tmp / "controller.json")
    fig = tmp / "noise.png"
    common = ("noise", "yong2009", "--controller", str(k), "--seconds", "0.5")
    pj = run(*common, "--seed", "1", "--json", "--plot", str(fig))
    ps = run(*common, "--seed", "1")
    p2 = run(*common, "--seed", "2", "--json")
    for p in (pj, ps, p2):
        assert p.returncode == 0, p.stderr
    return json.loads(pj.stdout), ps.stdout, json.loads(p2.stdout), fig


def test_measured_sigma_is_the_sensors_closed_form_noise(noise_runs):
    # Oracle: the preset's white-noise density, sigma = density x sqrt(fs / 2) (docs/noise.md), and the
    # calibrated 4.5 nm of docs/calibration.md. 20,000 samples estimate a sigma to ~0.5 %; quantization
    # adds LSB^2/12. Doubling the density (or the simulator's noise sigma) gives 9 nm.
    doc, _, doc2, _ = noise_runs
    st = load("yong2009")
    for ax in ("x", "y"):
        closed_form_nm = st.axes[ax].sensor.noise_m_per_rthz * math.sqrt(st.fs_hz / 2) * 1e9
        assert closed_form_nm == pytest.approx(CALIBRATED_SENSOR_SIGMA_NM, rel=0.01)
        for d in (doc, doc2):
            assert d["per_axis"][ax]["measured_sigma_nm"] == pytest.approx(closed_form_nm, rel=0.03), ax
    # another seed is another record: not the same figure, the same statistics
    assert doc2["measured_sigma_nm"] != doc["measured_sigma_nm"]


def test_projection_agrees_with_the_white_noise_h2_figure_and_stays_below_the_sensor(noise_runs):
    # Two computations of the projected motion: the record filtered through the closed-loop model in
    # time, and the model's H2 norm times the record's sigma (white noise). Today within 3 %.
    doc, _, _, _ = noise_runs
    for ax in ("x", "y"):
        a = doc["per_axis"][ax]
        assert a["projected_sigma_nm"] == pytest.approx(a["projected_sigma_white_nm"], rel=0.05), ax
        # a 50 Hz loop passes only a small part of the sensor's 20 kHz-wide noise to the stage
        assert 0.03 < a["projected_sigma_nm"] / a["measured_sigma_nm"] < 0.3, ax
        # in closed loop the sensor reads the noise and the (small) motion: above the open-loop figure
        assert a["measured_sigma_nm"] < a["closed_loop_measured_sigma_nm"] < 1.1 * a["measured_sigma_nm"], ax
    assert {k: doc[k] for k in doc["per_axis"]["y"]} == doc["per_axis"]["y"]      # the headline axis is Y


def test_line_count_follows_from_the_larger_sigma(noise_runs):
    doc, _, _, _ = noise_runs
    larger = max(("projected", "true"), key=lambda b: doc[f"{b}_sigma_nm"])
    assert doc["line_sigma_basis"] == larger and doc["line_sigma_nm"] == doc[f"{larger}_sigma_nm"]
    exact = math.floor(doc["range_nm"] / (6 * doc["line_sigma_nm"]))
    assert doc["supported_lines_exact"] == exact
    assert doc["supported_lines"] == 2 ** int(math.log2(exact))
    assert doc["measured_resolution_nm"] == pytest.approx(6 * doc["measured_sigma_nm"], rel=1e-12)


def test_summary_prints_the_figures_of_the_json(noise_runs):
    doc, text, _, _ = noise_runs
    def number(label):
        m = re.search(re.escape(label) + r"\s+([0-9.]+) nm", text)
        assert m, f"{label!r} not in:\n{text}"
        return float(m.group(1))
    assert number("open-loop sensor reading      sigma") == round(doc["measured_sigma_nm"], 3)
    assert number("projected closed-loop motion  sigma") == round(doc["projected_sigma_nm"], 3)
    assert number("white-noise H2 model:") == round(doc["projected_sigma_white_nm"], 3)
    assert number("simulated closed-loop motion  sigma") == round(doc["true_sigma_nm"], 3)
    assert number("its sensor reading:") == round(doc["closed_loop_measured_sigma_nm"], 3)
    assert number("resolution (6 sigma, projected)") == round(doc["resolution_nm"], 2)
    assert number("sensor alone:") == round(doc["measured_resolution_nm"], 2)
    m = re.search(r"supported lines over 10 um: (\d+) \(power of two; (\d+) exactly; from the (\w+) sigma", text)
    assert m and (int(m.group(1)), int(m.group(2)), m.group(3)) == (
        doc["supported_lines"], doc["supported_lines_exact"], doc["line_sigma_basis"])


def test_noise_plot_is_a_drawn_figure(noise_runs):
    import matplotlib.image as mpimg

    *_, fig = noise_runs
    img = mpimg.imread(fig)
    assert img.ndim == 3 and img.shape[0] >= 300 and img.shape[1] >= 400
    rgb = img[..., :3]
    ink = np.mean(np.any(rgb < 0.9, axis=-1))            # share of pixels that are not (near) white
    assert 0.02 < ink < 0.8, ink
    assert np.unique(np.round(rgb.reshape(-1, 3), 2), axis=0).shape[0] > 20   # axes, traces, text: many colours


def test_noise_rejects_a_too_long_record(tmp_path):
    k = write_integral_controller(tmp_path / "controller.json")
    p = run("noise", "yong2009", "--controller", str(k), "--seconds", "100")
    assert p.returncode == 2
    assert "seconds must be in (0, 60]; got 100" in p.stderr


def test_noise_rejects_controller_for_another_sample_rate(tmp_path):
    k = write_integral_controller(tmp_path / "k.json", fs=20e3)
    p = run("noise", "yong2009", "--controller", str(k))
    assert p.returncode == 2
    assert "controller fs_hz must equal the stage's sample rate 40000 Hz; got 20000" in p.stderr


def _strict(text):
    """Parse JSON refusing the NaN/Infinity extensions of Python's json module (as JSON.parse does)."""
    def refuse(name):
        raise ValueError(f"not JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_noise_json_is_strict_json_and_a_huge_range_is_refused(tmp_path):
    # Issue 15 item 6: --range 1e300 printed "range_nm": Infinity (not JSON), exit 0
    k = write_integral_controller(tmp_path / "controller.json")
    p = run("noise", "yong2009", "--controller", str(k), "--seconds", "0.1", "--range", "1e300", "--json")
    assert p.returncode == 2, p.stdout[-500:]
    assert p.stdout == ""
    assert p.stderr.count("\n") == 1 and "range_m must be in (0, 1] m; got 1e+300" in p.stderr
    p = run("noise", "yong2009", "--controller", str(k), "--seconds", "0.1", "--range", "1", "--json")
    assert p.returncode == 0, p.stderr
    doc = _strict(p.stdout)
    assert doc["range_nm"] == 1e9 and doc["line_sigma_basis"] in ("projected", "true")
