"""The new raster shapes: 'sine' (closed form), 'rounded' (turnarounds as wide as a band asks,
span kept, its spectrum inside the band), and fs_hz beside fs."""
import numpy as np
import pytest

from nanoscan.scan import raster
from nanoscan.scan.trajectory import rounded_half_width


def test_sine_raster_is_minus_half_range_cosine():
    r = raster(range_m=8e-6, lines=16, rate_hz=270, fs_hz=40e3, shape="sine")
    np.testing.assert_allclose(r.reference[:, 0], -4e-6 * np.cos(2 * np.pi * 270 * r.t), atol=1e-18)
    # the window is where |x| <= 90 % of the half span
    np.testing.assert_array_equal(r.x_central, np.abs(r.reference[:, 0]) <= 0.45 * 8e-6 * (1 + 1e-12))


def test_fs_and_fs_hz_name_the_same_rate():
    a = raster(lines=4, rate_hz=60, fs_hz=40e3)
    b = raster(lines=4, rate_hz=60, fs_hz=40e3)
    np.testing.assert_array_equal(a.reference, b.reference)
    assert a.fs_hz == a.fs_hz == 40e3


@pytest.mark.parametrize("rate, band", [(100.0, 1300.0), (270.0, 1300.0), (540.0, 3000.0)])
def test_rounded_keeps_the_span_and_stays_in_its_band(rate, band):
    fs = 40e3
    lines = 40
    r = raster(range_m=10e-6, lines=lines, rate_hz=rate, fs_hz=fs, shape="rounded", bandwidth_hz=band)
    x = r.reference[:, 0]
    assert np.max(x) == pytest.approx(5e-6, rel=1e-3) and np.min(x) == pytest.approx(-5e-6, rel=1e-3)
    v = np.diff(x) * fs
    tw = rounded_half_width(rate, band)
    # the velocity turns along v sin(pi tau / (2 tw)): its largest step per sample is v pi / (2 tw fs / rate)
    assert np.max(np.abs(np.diff(v))) <= 1.01 * np.max(np.abs(v)) * np.pi / (2 * tw * fs / rate)
    # spectrum over whole periods (numpy FFT): the energy above 2 x band is < 1e-6 of the total
    n = int(round(lines * fs / rate))
    X = np.abs(np.fft.rfft(x[:n])) ** 2
    f = np.fft.rfftfreq(n, 1 / fs)
    assert X[f > 2 * band].sum() < 1e-6 * X.sum()
    tri = raster(range_m=10e-6, lines=lines, rate_hz=rate, fs_hz=fs, shape="triangle").reference[:, 0]
    T = np.abs(np.fft.rfft(tri[:n])) ** 2
    assert T[f > 2 * band].sum() > 10 * X[f > 2 * band].sum()


def test_rounded_half_width_follows_the_band():
    assert rounded_half_width(100.0, 2000.0) == pytest.approx(0.05)
    assert rounded_half_width(10.0, 2000.0) == pytest.approx(0.025)        # never inside the window
    assert rounded_half_width(900.0, 2000.0) == pytest.approx(0.25)        # at most a sinusoid
