"""Issue 25 item 4: grating pitch from sub-pixel edges and a least-squares periodic fit, on images of known pitch."""
import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.image import form_images, grating, ideal_acquisition, make_trajectory
from nanoscan.image.form import Image, pixel_centres
from nanoscan.image.pitch import edge_pitch

R = 10e-6


def test_ideal_raster_128_px_4_5_periods_within_0_1_percent():
    """The issue's case: 2 um pitch over the 9 um window (4.5 periods), 128 px, the ideal stage."""
    s = grating(2e-6, 0.5, 20e-9, "x", 1.5 * R, R / 1024)
    traj = make_trajectory("raster", 1.28, 128, R, 40000.0)
    for im in form_images(ideal_acquisition(traj, s)).values():
        p = edge_pitch(im, traj.window_m)
        assert abs(p.pitch_m / 2e-6 - 1) <= 1e-3 and p.edges >= 128 * 8


@pytest.mark.parametrize("pitch", [1.3e-6, 1.7e-6, 2.2e-6, 2.5e-6])
def test_point_sampled_edges_err_within_the_stated_uncertainty(pitch):
    """On a point-sampled image an edge is known only between two pixel centres: the error is
    the quantization's, and the reported uncertainty must cover it (2 sigma)."""
    s = grating(pitch, 0.5, 20e-9, "x", 1.5 * R, R / 1024)
    traj = make_trajectory("raster", 1.28, 128, R, 40000.0)
    p = edge_pitch(form_images(ideal_acquisition(traj, s))["trace"], traj.window_m)
    assert abs(p.pitch_m - pitch) <= 2 * p.sigma_m and p.sigma_m < 0.006 * pitch


def test_lissajous_scan_pitch():
    s = grating(2e-6, 0.5, 20e-9, "x", 1.5 * R, R / 1024)
    traj = make_trajectory("lissajous", 1.28, 128, R, 40000.0)
    p = edge_pitch(form_images(ideal_acquisition(traj, s))["image"], traj.window_m)
    assert abs(p.pitch_m / 2e-6 - 1) <= 1e-3


def test_a_window_without_edges_is_refused_in_one_line():
    c = pixel_centres(R, 32)
    flat = Image(np.zeros((32, 32)), c, c.copy(), "image", np.ones((32, 32), bool), "ideal")
    with pytest.raises(ConfigError, match=r"^edge_pitch: the window holds 0 grating edges along x; at least 3"):
        edge_pitch(flat, 0.9 * R, guess_m=2e-6)


@pytest.mark.parametrize("kind", ["raster", "spiral-cav", "lissajous"])
def test_closed_loop_sensor_placement_pitch_within_0_3_percent(yong2009, paper_design, kind):
    """Issue 25 item 4: in closed loop (yong2009, the paper's design, every effect on, seed 0),
    128 px and 4.5 periods at 100 lines/s, sensor placement. Measured: raster -0.15 %, spiral
    +0.04 %, Lissajous -0.09 % (reference placement: -0.44, +0.18, -4.6 %)."""
    from nanoscan.image.imaging_run import run_image

    s = grating(2e-6, 0.5, 20e-9, "x", 1.5 * R, R / 1024)
    traj = make_trajectory(kind, 1.28, 128, R, yong2009.fs_hz)
    run = run_image(yong2009, paper_design.controller, traj, s, placement="sensor", seed=0)
    p = run.pitches[run.main]
    assert abs(p.pitch_m / 2e-6 - 1) <= 3e-3
    assert run.summary_nm()["pitch_m"] == p.pitch_m
