"""Images on the random stage family (nanoscan.stage.family), not only yong2009."""
import dataclasses

import numpy as np
import pytest
from scipy import signal

from nanoscan.design import design_stage
from nanoscan.image import acquire, figures_of_merit, form_images, grating, grating_pitch_fft, make_trajectory, rough
from nanoscan.stage.family import random_stage

R = 10e-6


def _sensor_lag_s(stage) -> float:
    """The sensor chain's lag at low frequency: transport delay + Butterworth group delay (scipy)."""
    sen = stage.axes["x"].sensor
    b, a = signal.butter(sen.lowpass_order, 2 * np.pi * sen.lowpass_hz, analog=True)
    w = 2 * np.pi * np.array([1.0, 2.0])
    phase = np.unwrap(np.angle(signal.freqs(b, a, w)[1]))
    return sen.delay_s - (phase[1] - phase[0]) / (w[1] - w[0])


@pytest.mark.parametrize("seed", [3] + [pytest.param(s, marks=pytest.mark.slow) for s in (1, 2, 4, 5, 6)])
def test_closed_loop_images_on_random_stages(seed):
    stage = random_stage(seed)
    controller = design_stage(stage, weights="auto").controller
    traj = make_trajectory("raster", 2.56, 64, R, stage.fs_hz)           # 25 Hz lines, 64 px
    speed = 2 * R * traj.raster.rate_hz
    smooth = rough(2e-9, 300e-9, 3, 1.5 * R, R / 1024)
    acq = acquire(stage, controller, traj, smooth, seed=0)
    assert acq.sensor_lag_s[0] == pytest.approx(_sensor_lag_s(stage), rel=1e-6)
    raw = form_images(dataclasses.replace(acq, sensor_lag_s=(0.0, 0.0)), "sensor")
    ims = form_images(acq, "sensor")
    for name, sign in (("trace", 1), ("retrace", -1)):
        # placed by the raw sensor reading, the image is displaced by the sensor lag times the scan speed
        shift = figures_of_merit(raw[name], smooth, traj.window_m).shift_m
        assert shift[0] == pytest.approx(sign * speed * _sensor_lag_s(stage), abs=2e-9)
        # the lag compensated from the stage's sensor model: in place
        assert abs(figures_of_merit(ims[name], smooth, traj.window_m).shift_m[0]) < 2e-9
    lines = grating(2e-6, 0.5, 20e-9, "x", 1.5 * R, R / 1024)
    for im in form_images(acquire(stage, controller, traj, lines, seed=0), "sensor").values():
        assert grating_pitch_fft(im, traj.window_m) == pytest.approx(2e-6, rel=5e-3)
