"""Scan trajectories for imaging (nanoscan.image.trajectories)."""
import math

import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.image import make_trajectory
from nanoscan.image.trajectories import CLV_INNER_FRACTION

R, FS = 10e-6, 40e3


def _polar(traj):
    x, y = traj.reference_m.T
    return np.hypot(x, y), np.unwrap(np.arctan2(y, x))


def test_spiral_cav_turns_at_constant_angular_rate_with_turns_a_line_apart():
    traj = make_trajectory("spiral-cav", 1.28, 128, R, FS)
    r, th = _polar(traj)
    w = np.diff(th[10:]) * FS
    assert np.allclose(w, 2 * np.pi * 64 / traj.frame_time_s, rtol=1e-9)         # 64 turns in the frame
    assert r.max() == pytest.approx(R / 2, rel=1e-3)
    # r = pitch theta / 2 pi: one turn further out is one line (R / pixels) further out
    assert np.allclose(np.diff(r[10:]) / np.diff(th[10:]), R / 128 / (2 * np.pi), rtol=1e-6)


def test_spiral_clv_moves_at_constant_speed_outside_its_inner_disc():
    traj = make_trajectory("spiral-clv", 1.28, 128, R, FS)
    r, _ = _polar(traj)
    speed = np.hypot(*np.diff(traj.reference_m, axis=0).T) * FS
    outer = r[1:] > 1.2 * CLV_INNER_FRACTION * R / 2
    assert outer.mean() > 0.9
    assert np.ptp(speed[outer]) / speed[outer].mean() < 0.01
    assert r.max() == pytest.approx(R / 2, rel=1e-3)


def test_lissajous_has_coprime_frequencies_one_cycle_apart_over_the_frame():
    traj = make_trajectory("lissajous", 1.28, 128, R, FS)
    n_y = math.ceil(math.pi * 128 / 4)
    for col, cycles in ((0, n_y + 1), (1, n_y)):
        spec = np.abs(np.fft.rfft(traj.reference_m[:, col]))
        assert int(np.argmax(spec)) == cycles
    assert np.abs(traj.reference_m).max() == pytest.approx(R / 2, rel=1e-6)
    assert math.gcd(n_y, n_y + 1) == 1


def test_raster_samples_per_pixel_is_fs_over_twice_the_line_rate_times_pixels():
    traj = make_trajectory("raster", 1.28, 128, R, FS)
    # trace + retrace of each line: 2 R per period, fs / rate samples -> fs / (2 rate N) per pixel
    assert traj.samples_per_pixel == pytest.approx(FS / (2 * 100.0 * 128), rel=2e-3)
    assert traj.raster.lines == 128 and traj.raster.rate_hz == pytest.approx(100.0)


@pytest.mark.parametrize("kind", ["raster", "spiral-cav", "spiral-clv", "lissajous"])
def test_refuses_a_pixel_count_the_scan_cannot_fill(kind):
    with pytest.raises(ConfigError, match=r"samples per pixel along its path for 4096 pixels; it needs >= 1"):
        make_trajectory(kind, 2.0, 4096, R, FS)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_refuses_a_non_positive_or_non_finite_frame_time(bad):
    with pytest.raises(ConfigError, match="frame_time_s must be a time > 0 s"):
        make_trajectory("spiral-cav", bad, 64, R, FS)


def test_a_raster_whose_linear_part_is_shorter_than_the_window_is_refused_before_any_scan():
    """Issue 25, bad input: a ``rounded`` raster curves inside the central window at 100 Hz with a
    2 kHz band (linear over 8.63 of the 9 um); an image on it is refused in one line, both lengths named."""
    from nanoscan.image.trajectories import raster_trajectory

    with pytest.raises(ConfigError, match=r"^raster shape 'rounded' at 100 Hz is linear over 8\.63 um of X, "
                                          r"shorter than its 9\.00 um central window: an image") as exc:
        raster_trajectory(0.64, 64, 10e-6, 40000.0, shape="rounded", bandwidth_hz=2000.0)
    assert "\n" not in str(exc.value)
    assert make_trajectory("raster", 0.64, 64, 10e-6, 40000.0, shape="smoothed").raster.shape == "smoothed"
    slow = raster_trajectory(1.6, 64, 10e-6, 40000.0, shape="rounded", bandwidth_hz=2000.0)   # 40 Hz: 9.19 um
    assert slow.raster.shape == "rounded"


def test_raster_images_refuse_a_hand_made_trajectory_on_a_curved_raster():
    from nanoscan.image import grating, ideal_acquisition, raster_images
    from nanoscan.image.trajectories import Trajectory
    from nanoscan.scan.trajectory import raster

    r = raster(range_m=10e-6, lines=16, rate_hz=270.0, fs_hz=40000.0, shape="rounded", bandwidth_hz=1319.0)
    traj = Trajectory("raster", r.reference, 40000.0, r.duration_s, 10e-6, 16, 9e-6, r)
    acq = ideal_acquisition(traj, grating(2e-6, 0.5, 20e-9, "x", 15e-6, 10e-6 / 1024))
    with pytest.raises(ConfigError, match=r"^raster shape 'rounded' at 270 Hz is linear over 2\.58 um of X"):
        raster_images(acq)


def test_a_shape_for_a_scan_that_is_not_a_raster_is_refused():
    with pytest.raises(ConfigError, match=r"^shape is the raster's X waveform; a lissajous scan has none; got shape "
                                          r"'smoothed'$"):
        make_trajectory("lissajous", 0.64, 64, 10e-6, 40000.0, shape="smoothed")
