"""Raster trajectories and scan metrics (nanoscan.scan.raster / scan_metrics)."""
from dataclasses import dataclass

import numpy as np
import pytest
from scipy import signal

from nanoscan.scan import Raster, ScanMetrics, raster, scan_metrics


# -- trajectories -------------------------------------------------------------------------

def test_paper_raster_has_one_line_per_triangle_period():
    # issue 3: 256 lines at 100 Hz = 2.56 s = 102,400 samples at 40 kHz
    r = raster(range_m=10e-6, lines=256, rate_hz=100, fs_hz=40e3)
    assert isinstance(r, Raster)
    assert r.reference.shape == (102_400, 2)
    assert r.line.shape == r.x_central.shape == r.t.shape == (102_400,)
    assert np.all(np.bincount(r.line) == 400)
    assert r.duration_s == pytest.approx(2.56)
    assert raster(rate_hz=40).n_samples == 256_000


def test_lines_are_39_nm_apart_and_centred():
    # Sec. 4: 256 lines over 10 um are 39 nm apart; Sec. 7: 512 lines are 19.5 nm apart
    r = raster(range_m=10e-6, lines=256)
    assert r.pitch_m == pytest.approx(39.0625e-9)
    assert np.allclose(np.diff(r.y_lines), 39.0625e-9)
    assert r.y_lines.mean() == pytest.approx(0.0, abs=1e-18)
    assert raster(lines=512).pitch_m == pytest.approx(19.53125e-9)


def test_triangle_matches_scipy_sawtooth():
    r = raster(range_m=8e-6, lines=20, rate_hz=60, fs_hz=40e3)
    oracle = 4e-6 * signal.sawtooth(2 * np.pi * 60 * r.t, width=0.5)
    np.testing.assert_allclose(r.reference[:, 0], oracle, rtol=0, atol=1e-15)


def test_x_central_is_the_central_90_percent_of_the_x_span():
    r = raster(range_m=10e-6, lines=16, rate_hz=100)
    x = r.reference[:, 0]
    np.testing.assert_array_equal(r.x_central, np.abs(x) <= 4.5e-6 * (1 + 1e-12))
    assert r.x_central.mean() == pytest.approx(0.9, abs=0.01)


def test_y_is_the_line_level_throughout_the_central_window():
    for rate in (40, 60, 100):
        r = raster(lines=32, rate_hz=rate)
        y = r.reference[r.x_central, 1]
        np.testing.assert_allclose(y, r.y_lines[r.line[r.x_central]], rtol=0, atol=1e-18)


def test_y_step_is_spread_over_the_left_turnaround_and_monotone():
    r = raster(lines=8, rate_hz=100, fs_hz=40e3)
    y = r.reference[:, 1]
    assert np.all(np.diff(y) >= -1e-20)
    # step 1 is centred on sample 400, spread over +-10 samples (5 % of 400)
    moving = np.flatnonzero(np.abs(np.diff(y[300:500])) > 0) + 300
    assert moving.min() >= 390 and moving.max() <= 410
    assert y[400] == pytest.approx((r.y_lines[0] + r.y_lines[1]) / 2, abs=1e-15)
    # raised cosine: slope is continuous, largest at the middle: pi/2 x mean slope
    slope = np.diff(y[385:416])
    assert slope.max() == pytest.approx(np.pi / 2 * r.pitch_m / 20, rel=0.02)


def test_instantaneous_step_when_step_fraction_is_zero():
    r = raster(lines=4, rate_hz=100, step_fraction=0.0)
    y = r.reference[:, 1]
    jumps = np.flatnonzero(np.diff(y) != 0) + 1
    np.testing.assert_array_equal(jumps, [400, 800, 1200])


def test_smoothed_shape_equals_triangle_in_the_window_and_rounds_the_turnarounds():
    tri = raster(lines=4, rate_hz=100, shape="triangle")
    smo = raster(lines=4, rate_hz=100, shape="smoothed")
    w = tri.x_central
    np.testing.assert_allclose(smo.reference[w, 0], tri.reference[w, 0], rtol=0, atol=1e-15)
    # extremes pulled in by v tw (1 - 2/pi) with v tw = 5 % of the span (closed form)
    assert smo.reference[:, 0].max() == pytest.approx(5e-6 - 0.5e-6 * (1 - 2 / np.pi), rel=1e-6)
    # velocity is continuous: the largest sample-to-sample change of velocity is much smaller
    acc_tri = np.abs(np.diff(tri.reference[:, 0], 2)).max()
    acc_smo = np.abs(np.diff(smo.reference[:, 0], 2)).max()
    assert acc_smo < acc_tri / 5
    np.testing.assert_array_equal(smo.x_central, tri.x_central)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rate_hz": 5000.0}, r"rate_hz must be in \(0, 4000\].*got 5000"),
        ({"rate_hz": -1.0}, r"rate_hz must be in \(0, 4000\]"),
        ({"lines": 0}, r"lines must be an integer in \[1, 65536\]; got 0"),
        ({"lines": 2.5}, r"lines must be an integer"),
        ({"range_m": 0.0}, r"range_m must be in \(0, inf\); got 0"),
        ({"range_m": float("nan")}, r"range_m must be in"),
        ({"shape": "square"}, r"shape must be one of triangle, smoothed, rounded, sine; got 'square'"),
        ({"shape": "rounded", "bandwidth_hz": 3e4}, r"bandwidth_hz must be in \(0, 20000\]"),
        ({"step_fraction": 0.7}, r"step_fraction must be in \[0, 0.5\]; got 0.7"),
        ({"central_fraction": 1.0}, r"central_fraction must be in \(0, 1\)"),
    ],
)
def test_rejects_bad_raster_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        raster(**kwargs)


# -- metrics ----------------------------------------------------------------------------

@dataclass
class FakeSim:
    """The two fields of nanoscan.sim.SimResult that the metrics read."""

    position: np.ndarray
    measured: np.ndarray


def test_perfect_tracking_scores_zero():
    r = raster(lines=8, rate_hz=100)
    m = scan_metrics(FakeSim(r.reference.copy(), r.reference.copy()), r)
    assert isinstance(m, ScanMetrics)
    for name in ("y_line_rms", "y_ref_rms", "x_rms", "y_peak", "y_ref_peak", "x_peak"):
        # round-off of the per-line mean only: 1e-18 m = 1e-9 nm
        assert getattr(m, f"{name}_measured") < 1e-18
        assert getattr(m, f"{name}_true") < 1e-18
    assert m.lines_used == 8
    assert m.samples_used == int(r.x_central.sum())


def test_line_rms_ignores_line_offsets_but_ref_rms_counts_them():
    r = raster(lines=16, rate_hz=100)          # 362 window samples per line (even)
    rng = np.random.default_rng(1)
    offsets = rng.normal(0, 20e-9, r.lines)
    a = 3e-9
    pos = r.reference.copy()
    pos[:, 1] += offsets[r.line]
    # +-a alternating over each line's window samples: zero mean per line, RMS exactly a
    pattern = np.zeros(r.n_samples)
    for k in range(r.lines):
        idx = np.flatnonzero(r.x_central & (r.line == k))
        assert idx.size % 2 == 0
        pattern[idx] = a * (-1.0) ** np.arange(idx.size)
    pos[:, 1] += pattern
    m = scan_metrics(FakeSim(position=pos, measured=r.reference.copy()), r)
    assert m.y_line_rms_true == pytest.approx(a, rel=1e-9)
    assert m.y_peak_true == pytest.approx(a, rel=1e-9)
    assert m.y_ref_rms_true == pytest.approx(np.sqrt(a**2 + np.mean(offsets**2)), rel=1e-9)
    assert m.y_ref_peak_true == pytest.approx(np.max(np.abs(offsets)) + a, rel=1e-9)
    assert m.y_line_rms_measured < 1e-18     # round-off of the per-line mean only


def test_line_inclination_from_drift_counts_against_an_explicit_oracle():
    # a drift of 5 nm/ms tilts every line; oracle: per-line mean removal in a plain loop
    r = raster(lines=6, rate_hz=60)
    meas = r.reference.copy()
    meas[:, 1] += 5e-6 * r.t
    devs = []
    for k in range(r.lines):
        sel = r.x_central & (r.line == k)
        yk = meas[sel, 1]
        devs.append(yk - yk.mean())
    oracle = np.sqrt(np.mean(np.concatenate(devs) ** 2))
    m = scan_metrics(FakeSim(position=r.reference.copy(), measured=meas), r)
    assert m.y_line_rms_measured == pytest.approx(oracle, rel=1e-12)
    assert m.y_line_rms_measured > 10e-9


def test_x_error_is_reference_minus_position_over_the_window_only():
    r = raster(lines=4, rate_hz=100)
    pos = r.reference.copy()
    pos[:, 0] -= 7e-9                        # constant lag-like error inside the window
    pos[~r.x_central, 0] += 1e-6              # large errors at the turnarounds do not count
    m = scan_metrics(FakeSim(position=pos, measured=pos), r)
    assert m.x_rms_true == pytest.approx(7e-9, rel=1e-9)
    assert m.x_peak_measured == pytest.approx(7e-9, rel=1e-9)


def test_to_dict_nm_converts_lengths_to_nanometres():
    r = raster(lines=4, rate_hz=100)
    pos = r.reference.copy()
    pos[:, 0] -= 2e-9
    d = scan_metrics(FakeSim(position=pos, measured=r.reference), r).to_dict_nm()
    assert d["x_rms_true_nm"] == pytest.approx(2.0)
    assert d["x_rms_measured_nm"] == 0.0
    assert d["lines_used"] == 4
    assert "y_line_rms_measured_nm" in d and "y_line_rms_true_nm" in d


def test_skip_lines_leaves_out_a_start_transient():
    r = raster(lines=8, rate_hz=100)
    pos = r.reference.copy()
    pos[r.line == 0, 1] += 1e-7 * np.sin(np.arange((r.line == 0).sum()))
    assert scan_metrics(FakeSim(pos, pos), r).y_line_rms_true > 1e-9
    m = scan_metrics(FakeSim(pos, pos), r, skip_lines=1)
    assert m.y_line_rms_true < 1e-18 and m.lines_used == 7
    with pytest.raises(ValueError, match=r"skip_lines must be an integer in \[0, 7\]; got 8"):
        scan_metrics(FakeSim(pos, pos), r, skip_lines=8)


def test_rejects_results_of_another_length():
    r = raster(lines=4, rate_hz=100)
    with pytest.raises(ValueError, match=r"sim_result.position must have shape \(1600, 2\).*got \(10, 2\)"):
        scan_metrics(FakeSim(np.zeros((10, 2)), np.zeros((10, 2))), r)
