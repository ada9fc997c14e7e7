"""Image formation and figures of merit (nanoscan.image.form / merit / register)."""
import dataclasses
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal
from scipy.interpolate import RegularGridInterpolator

from nanoscan.image import (Acquisition, Sample, figures_of_merit, form_images, grating, grating_pitch_fft,
                            ideal_acquisition, make_trajectory, rough, tip_heights, trace_retrace_shift_m)
from nanoscan.image.acquire import acquire
from nanoscan.image.register import register_on_sample

R = 10e-6          # the paper's 10 um scan
FS = 40e3          # yong2009's sample rate


@pytest.fixture(scope="module")
def stage(yong2009):
    return yong2009


@pytest.fixture(scope="module")
def controller(paper_design):
    return paper_design.controller


def _linear_interp_bound(f, xs_line, y, x_c):
    """Closed-form bound of linear interpolation at x_c between the bracketing samples xs_line.

    f is continuous and piecewise linear along x (bilinear between the node columns), so
    |f - L| <= (b - a) / 4 * (max slope - min slope) on [a, b] (e = f - L vanishes at a and b,
    e' = f' - mean slope, |e| <= min(p (x - a), q (b - x)) <= (p + q)(b - a) / 4).
    """
    xs = np.sort(xs_line)
    k = np.clip(np.searchsorted(xs, x_c), 1, xs.size - 1)
    a, b = xs[k - 1], xs[k]
    nodes = f.grid[1]
    out = np.empty(x_c.size)
    for n in range(x_c.size):
        pts = np.concatenate([[a[n]], nodes[(nodes > a[n]) & (nodes < b[n])], [b[n]]])
        h = f(np.column_stack([np.full(pts.size, y), pts]))
        slopes = np.diff(h) / np.diff(pts)
        out[n] = (b[n] - a[n]) / 4 * (slopes.max() - slopes.min())
    return out


def _oracle(sample: Sample):
    (x0, _), (y0, _) = sample.extent_m
    ny, nx = sample.height_m.shape
    return RegularGridInterpolator((y0 + np.arange(ny) * sample.dy_m, x0 + np.arange(nx) * sample.dx_m),
                                   sample.height_m)


@pytest.mark.parametrize("spec", ["rough", "grating"])
def test_ideal_raster_reproduces_the_sample_to_the_linear_interpolation_bound(spec):
    sample = rough(3e-9, 300e-9, 5, 1.5 * R, R / 1024) if spec == "rough" else grating(2e-6, 0.5, 20e-9, "x",
                                                                                         1.5 * R, R / 1024)
    traj = make_trajectory("raster", 0.64, 64, R, FS)
    acq = ideal_acquisition(traj, sample)
    trace = form_images(acq)["trace"]
    f = _oracle(sample)
    r = traj.raster
    trace_mask = np.mod(r.t * r.rate_hz, 1.0) < 0.5
    inside = np.abs(trace.x_m) <= 0.45 * R
    for j in range(0, 64, 7):
        x_line = r.reference[(r.line == j) & trace_mask, 0]
        bound = _linear_interp_bound(f, x_line, trace.y_m[j], trace.x_m[inside])
        truth = f(np.column_stack([np.full(inside.sum(), trace.y_m[j]), trace.x_m[inside]]))
        assert np.all(np.abs(trace.height_m[j, inside] - truth) <= bound * (1 + 1e-9) + 1e-16)


@pytest.mark.parametrize("kind", ["spiral-cav", "spiral-clv", "lissajous", "raster"])
def test_ideal_scan_of_a_plane_is_exact_inside_the_scanned_area(kind):
    # A plane is reproduced exactly by bilinear sampling and by linear interpolation on any triangulation.
    n = 301
    x = (np.arange(n) - (n - 1) / 2) * (1.5 * R / (n - 1))
    h = 2e-3 * x[None, :] - 1e-3 * x[:, None] + 5e-9
    plane = Sample(h, x[1] - x[0], x[1] - x[0], x[0], x[0], "file")
    traj = make_trajectory(kind, 0.64, 64, R, FS)
    for im in form_images(ideal_acquisition(traj, plane)).values():
        X, Y = np.meshgrid(im.x_m, im.y_m)
        inside = im.valid & (np.abs(X) <= traj.window_m / 2) & (np.abs(Y) <= traj.window_m / 2)
        assert inside.sum() > 0.4 * inside.size
        assert np.max(np.abs(im.height_m - (2e-3 * X - 1e-3 * Y + 5e-9))[inside]) < 1e-17


def _displaced(traj, sample, d_trace, d_retrace=None, sensor_true=False):
    """Acquisition whose tip sits at reference + d (trace) / + d_retrace (retrace)."""
    ref = traj.reference_m
    r = traj.raster
    d = np.tile(np.asarray(d_trace, float), (ref.shape[0], 1))
    if d_retrace is not None:
        back = np.mod(r.t * r.rate_hz, 1.0) >= 0.5
        d[back] = d_retrace
    pos = ref + d
    return Acquisition(traj, pos, pos if sensor_true else ref, tip_heights(sample, pos), "closed")


def test_registration_recovers_a_known_displacement_and_trace_retrace_shift():
    # A smooth sample (correlation length 3 pixels): nothing is lost between the samples, so the
    # displacement the tip was given is found to well under a nanometre (0.8 % of a pixel).
    sample = rough(3e-9, 250e-9, 4, 1.5 * R, R / 1024)
    traj = make_trajectory("raster", 1.28, 128, R, FS)
    for d1, d2 in (((120e-9, -70e-9), (-150e-9, 30e-9)),):
        ims = form_images(_displaced(traj, sample, d1, d2))
        ft, fr = (figures_of_merit(ims[k], sample, traj.window_m) for k in ("trace", "retrace"))
        assert np.allclose(ft.shift_m, d1, atol=1e-9) and np.allclose(fr.shift_m, d2, atol=1e-9)
        assert ft.distortion_m == pytest.approx(np.hypot(*d1), abs=1e-9)
        assert trace_retrace_shift_m(ft, fr) == pytest.approx(np.hypot(d1[0] - d2[0], d1[1] - d2[1]), abs=1e-9)
        # placed by a sensor that reads the true position, the same motion leaves no lateral error
        ims = form_images(_displaced(traj, sample, d1, d2, sensor_true=True), "sensor")
        assert np.hypot(*figures_of_merit(ims["trace"], sample, traj.window_m).shift_m) < 1e-9


def test_line_grating_registers_across_its_lines_only():
    sample = grating(2e-6, 0.5, 20e-9, "x", 1.5 * R, R / 1024)
    traj = make_trajectory("raster", 1.28, 128, R, FS)
    f = figures_of_merit(form_images(_displaced(traj, sample, (90e-9, 300e-9)))["trace"], sample, traj.window_m)
    assert f.identified == (True, False) and f.shift_m[1] == 0 and f.to_dict_nm()["shift_y_nm"] is None
    # A sharp edge between two samples 50 nm apart (2 R rate / fs) is rendered mid-way: on a grating
    # whose pitch is a whole number of samples every edge errs alike, by up to half the spacing.
    half_spacing = R * traj.raster.rate_hz / FS
    assert f.shift_m[0] == pytest.approx(90e-9, abs=half_spacing)


def test_rms_height_error_is_that_of_the_image_against_the_sample():
    sample = rough(2e-9, 300e-9, 2, 1.5 * R, R / 1024)
    traj = make_trajectory("raster", 1.28, 128, R, FS)
    im = form_images(_displaced(traj, sample, (0.0, 0.0)))["trace"]
    noisy = type(im)(im.height_m + 1e-9, im.x_m, im.y_m, im.title, im.valid, im.placement)
    a = figures_of_merit(im, sample, traj.window_m).rms_height_error_m
    b = figures_of_merit(noisy, sample, traj.window_m).rms_height_error_m
    assert a < 0.2e-9 and b == pytest.approx(np.sqrt(1e-18 + a ** 2), rel=0.2)


@pytest.mark.parametrize("pitch", [1e-6, 2e-6, 2.5e-6])
def test_closed_loop_grating_pitch_by_fft_within_half_a_percent(stage, controller, pitch):
    sample = grating(pitch, 0.5, 20e-9, "x", 1.5 * R, R / 1024)
    for frame_time_s, placement in ((1.28, "sensor"), (2.56, "reference")):   # 100 Hz and 50 Hz lines
        traj = make_trajectory("raster", frame_time_s, 128, R, stage.fs_hz)
        acq = acquire(stage, controller, traj, sample, seed=1)
        for im in form_images(acq, placement).values():
            assert grating_pitch_fft(im, traj.window_m) == pytest.approx(pitch, rel=5e-3)


def test_open_loop_image_is_worse_than_an_ideal_one(stage):
    sample = grating(2e-6, 0.5, 20e-9, "xy", 1.5 * R, R / 1024)
    traj = make_trajectory("raster", 1.28, 128, R, stage.fs_hz)
    ideal = figures_of_merit(form_images(ideal_acquisition(traj, sample))["trace"], sample, traj.window_m)
    opened = figures_of_merit(form_images(acquire(stage, None, traj, sample))["trace"], sample, traj.window_m)
    # open loop: hysteresis stretches the 10 um scan (true Y spans about 13 um on yong2009)
    assert opened.distortion_m > 10 * max(ideal.distortion_m, 10e-9)
    assert opened.rms_height_error_m > 2 * ideal.rms_height_error_m


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), dx=st.floats(-250e-9, 250e-9), dy=st.floats(-250e-9, 250e-9))
def test_registration_finds_random_displacements_on_random_surfaces(seed, dx, dy):
    sample = rough(2e-9, 200e-9 + seed % 300 * 1e-9, seed, 1.2 * R, R / 512)
    traj = make_trajectory("raster", 0.64, 64, R, FS)
    im = form_images(_displaced(traj, sample, (dx, dy)))["trace"]
    mask = np.ones(im.height_m.shape, bool)
    mask[:, np.abs(im.x_m) > 0.45 * R] = False
    reg = register_on_sample(im.height_m, im.x_m, im.y_m, sample.blurred(*im.pixel_m), mask=mask)
    assert reg.identified == (True, True)
    assert np.allclose(reg.shift_m, (dx, dy), atol=2e-9)      # 1.3 % of a 156 nm pixel


@pytest.mark.parametrize("frame_time_s", [0.64, pytest.param(2.56, marks=pytest.mark.slow)])          # 100 Hz and 25 Hz lines, 64 px
def test_sensor_placed_image_is_displaced_by_the_sensor_lag_times_the_scan_speed(stage, controller, frame_time_s):
    # Oracle: the sensor chain of the stage description, a transport delay plus a Butterworth
    # low-pass whose group delay at low frequency scipy gives (75 us on yong2009).
    sen = stage.axes["x"].sensor
    b, a = signal.butter(sen.lowpass_order, 2 * np.pi * sen.lowpass_hz, analog=True)
    w = 2 * np.pi * np.array([1.0, 2.0])
    phase = np.unwrap(np.angle(signal.freqs(b, a, w)[1]))
    lag_s = sen.delay_s - (phase[1] - phase[0]) / (w[1] - w[0])
    sample = rough(2e-9, 300e-9, 3, 1.5 * R, R / 1024)
    traj = make_trajectory("raster", frame_time_s, 64, R, stage.fs_hz)
    speed = 2 * R * traj.raster.rate_hz
    acq = acquire(stage, controller, traj, sample, seed=0)
    assert acq.sensor_lag_s[0] == pytest.approx(lag_s, rel=1e-6)      # the compensation's lag is the oracle's
    raw = form_images(dataclasses.replace(acq, sensor_lag_s=(0.0, 0.0)), "sensor")
    ims = form_images(acq, "sensor")
    for name, sign in (("trace", 1), ("retrace", -1)):
        shift = figures_of_merit(raw[name], sample, traj.window_m).shift_m
        # uncompensated, the sensor reads where the tip was lag_s ago: the tip is ahead of where the image puts it
        assert shift[0] == pytest.approx(sign * speed * lag_s, abs=2e-9) and abs(shift[1]) < 2e-9
        # compensated from the stage file's sensor model (issue 25), the image sits where the tip was
        shift = figures_of_merit(ims[name], sample, traj.window_m).shift_m
        assert abs(shift[0]) < 2e-9 and abs(shift[1]) < 2e-9


def test_reference_placed_closed_loop_image_is_displaced_by_the_loops_ramp_lag(stage, controller):
    # Oracle: a type-1 loop follows a ramp of speed v a constant 1 / K_v behind in the sensor
    # reading, K_v = lim w |L(jw)| as w -> 0 (L = K G from the controller and the stage FRF); the
    # true tip is ahead of the reading by the sensor chain's lag, so it trails the reference by
    # v (1 / K_v - lag). The linear stage (hysteresis, creep and drift off) and 25 Hz lines, where
    # each trace settles onto its ramp.
    f_hz = np.array([0.01])
    loop = controller.x(np.exp(2j * np.pi * f_hz / stage.fs_hz)) * stage.frf(f_hz)[:, 0, 0]
    kv = float(2 * np.pi * f_hz[0] * np.abs(np.ravel(loop)[0]))
    sen = stage.axes["x"].sensor
    b, a = signal.butter(sen.lowpass_order, 2 * np.pi * sen.lowpass_hz, analog=True)
    w = 2 * np.pi * np.array([1.0, 2.0])
    phase = np.unwrap(np.angle(signal.freqs(b, a, w)[1]))
    sensor_lag_s = sen.delay_s - (phase[1] - phase[0]) / (w[1] - w[0])
    sample = rough(2e-9, 300e-9, 3, 1.5 * R, R / 1024)
    traj = make_trajectory("raster", 2.56, 64, R, stage.fs_hz)
    speed = 2 * R * traj.raster.rate_hz
    acq = acquire(stage, controller, traj, sample, seed=0, effects={"hysteresis": False, "creep": False, "drift": False})
    ims = form_images(acq, "reference")
    for name, sign in (("trace", -1), ("retrace", 1)):
        shift = figures_of_merit(ims[name], sample, traj.window_m).shift_m
        assert shift[0] == pytest.approx(sign * speed * (1 / kv - sensor_lag_s), abs=1e-9)


def test_tip_sees_the_bilinear_sample_at_the_true_position_plus_seeded_z_noise():
    sample = rough(2e-9, 200e-9, 1, 4e-6, 10e-9)
    pos = np.random.default_rng(0).uniform(-1.5e-6, 1.5e-6, (200_000, 2))
    clean = tip_heights(sample, pos)
    assert np.allclose(clean, _oracle(sample)(pos[:, ::-1]), rtol=0, atol=1e-21)
    noisy = tip_heights(sample, pos, z_noise_m=0.3e-9, seed=4)
    # sample std of 200,000 normals: within 5 standard errors (0.3e-9 / sqrt(2 N) each)
    assert np.std(noisy - clean) == pytest.approx(0.3e-9, abs=5 * 0.3e-9 / np.sqrt(4e5))
    assert np.array_equal(noisy, tip_heights(sample, pos, z_noise_m=0.3e-9, seed=4))
    assert not np.array_equal(noisy, tip_heights(sample, pos, z_noise_m=0.3e-9, seed=5))
