"""Simulated raster scans (nanoscan.scan.run_scan / save_scan / load_scan)."""
from types import SimpleNamespace

import control as ct
import numpy as np
import pytest
from scipy import signal

from nanoscan.formats.controller_json import Controller
from nanoscan.scan import ScanResult, load_scan, raster, run_scan, save_scan, scan_metrics
from nanoscan.scan.raster_scan import lead_in, stage_scan_range_limit
from nanoscan.sim import EFFECTS
from nanoscan.stage import load

ALL_OFF = {name: False for name in EFFECTS}


@pytest.fixture(scope="module")
def stage():
    return load("yong2009")


def integral_controller(stage, crossover_hz=50.0, fs=None):
    fs = stage.fs_hz if fs is None else fs
    dt = 1.0 / fs
    dc = stage.dc_gain()

    def integ(k):
        return ct.ss([[1.0]], [[dt]], [[k]], [[0.0]], dt)

    return Controller(fs_hz=fs, x=integ(2 * np.pi * crossover_hz / dc[0, 0]),
                      y=integ(2 * np.pi * crossover_hz / dc[1, 1]))


def test_scan_keeps_the_raster_samples_only(stage):
    res = run_scan(stage, None, rate_hz=100, lines=256, range_m=10e-6)
    assert isinstance(res, ScanResult)
    assert res.position.shape == res.measured.shape == res.control.shape == (102_400, 2)
    assert res.loop == "open" and res.lead_in_samples == 2000
    np.testing.assert_array_equal(res.reference, raster(lines=256, rate_hz=100).reference)


def test_linear_open_loop_scan_matches_dlsim_of_the_stage_model(stage):
    # oracle: scipy dlsim of stage.linear() (Pade delays) discretized by ZOH, driven as the
    # simulator drives open loop (u = r / (sensor gain * G_aa(0)) per axis)
    res = run_scan(stage, None, rate_hz=60, lines=24, range_m=10e-6, effects=ALL_OFF)
    r = res.raster
    full = np.vstack([lead_in(r.reference[0], stage.fs_hz, 0.05), r.reference])
    g = np.array([stage.sensor_gain("x"), stage.sensor_gain("y")])
    u = full / g / np.diag(stage.dc_gain())
    P = ct.c2d(stage.linear(pade_order=8), stage.dt_s, method="zoh")
    _, v, _ = signal.dlsim((P.A, P.B, P.C, P.D, stage.dt_s), u)
    k0 = res.lead_in_samples
    oracle = scan_metrics(SimpleNamespace(position=res.position, measured=v[k0:] * g), r)
    m = res.metrics
    # the simulator's delay is exact, the oracle's an order-8 Pade: 0.01 nm of 10 um
    np.testing.assert_allclose(res.measured, v[k0:] * g, rtol=0, atol=1e-11)
    assert m.y_line_rms_measured == pytest.approx(oracle.y_line_rms_measured, rel=1e-3)
    assert m.x_rms_measured == pytest.approx(oracle.x_rms_measured, rel=1e-3)
    assert m.y_line_rms_measured > 5e-9          # the cross-coupling corrugates the lines


def test_lead_in_brings_the_stage_to_the_start_corner_at_rest(stage):
    res = run_scan(stage, integral_controller(stage), rate_hz=100, lines=4, effects=ALL_OFF)
    np.testing.assert_allclose(res.position[0], res.reference[0], atol=5e-9)


def test_closed_loop_removes_line_offsets_that_open_loop_leaves(stage):
    # creep and hysteresis shift whole lines in open loop; an integrator removes them
    ol = run_scan(stage, None, rate_hz=40, lines=32)
    cl = run_scan(stage, integral_controller(stage), rate_hz=40, lines=32)
    assert cl.loop == "closed"
    assert ol.metrics.y_ref_rms_true > 50e-9
    assert cl.metrics.y_ref_rms_true < ol.metrics.y_ref_rms_true / 5


def test_same_seed_same_scan_other_seed_other_noise(stage):
    a = run_scan(stage, None, rate_hz=100, lines=4, seed=3)
    b = run_scan(stage, None, rate_hz=100, lines=4, seed=3)
    c = run_scan(stage, None, rate_hz=100, lines=4, seed=4)
    np.testing.assert_array_equal(a.measured, b.measured)
    assert not np.array_equal(a.measured, c.measured)


def test_save_and_load_round_trip(stage, tmp_path):
    res = run_scan(stage, None, rate_hz=100, lines=8, seed=1)
    path = tmp_path / "sub" / "scan.npz"
    save_scan(res, path)
    back = load_scan(path)
    np.testing.assert_array_equal(back.position, res.position)
    np.testing.assert_array_equal(back.reference, res.reference)
    assert back.metrics == res.metrics
    assert back.loop == "open" and back.stage_name == "yong2009"
    assert back.effects == res.effects and set(back.effects) == set(EFFECTS)
    assert [p.name for p in path.parent.iterdir()] == ["scan.npz"]     # no temporary left


def test_scan_range_limit_is_the_head_room_around_the_bias(stage):
    # 25 um over 0..100 V, biased at 40 V: 10 um below the bias, so a centred scan spans 20 um
    assert stage_scan_range_limit(stage) == pytest.approx(20e-6)


def test_rejects_range_beyond_the_travel(stage):
    with pytest.raises(ValueError, match=r"range_m must be in \(0, 2e-05\] m for stage 'yong2009'.*got 3e-05"):
        run_scan(stage, None, rate_hz=100, lines=4, range_m=30e-6)


def test_rejects_controller_for_another_sample_rate(stage):
    with pytest.raises(ValueError, match=r"controller fs_hz must equal the stage's sample rate 40000 Hz; got 20000"):
        run_scan(stage, integral_controller(stage, fs=20e3), rate_hz=100, lines=4)


def test_rejects_rate_above_a_tenth_of_the_sample_rate(stage):
    with pytest.raises(ValueError, match=r"rate_hz must be in \(0, 4000\]"):
        run_scan(stage, None, rate_hz=4001, lines=4)
