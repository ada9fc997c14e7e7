"""`nanoscan noise` as a user runs it (subprocess)."""
import json
import subprocess
import sys

import control as ct
import numpy as np
import pytest

from nanoscan import controller as ctl
from nanoscan.stage import load
from _cli import run_nanoscan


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
