"""Shared helpers of the robustness and sweep tests (no tests here): random stages, simple controllers."""
from __future__ import annotations

import dataclasses

import control as ct
import numpy as np

from nanoscan.formats.controller_json import Controller
from nanoscan.formats import AXES

NO_EFFECTS = {"hysteresis": False, "creep": False, "drift": False, "noise": False, "quantization": False,
              "saturation": False, "delay": True}


def random_stage(base, rng, *, quarter_delays: bool = True, coupled: bool = True):
    """Return ``base`` with every mode's frequency, damping and gains and the sensor delays drawn at random.

    Sensor delays are multiples of T/4 between 0 and 3.5 samples (whole substeps of the simulator
    at oversample 4, so the simulator's delay is exact); ``coupled=False`` zeroes the cross gains.
    """
    modes = []
    for m in base.modes:
        g = np.array(m.gain) * rng.uniform(0.7, 1.3, size=(2, 2))
        if not coupled:
            g = np.diag(np.diag(g))
        modes.append(dataclasses.replace(m, freq_hz=m.freq_hz * rng.uniform(0.7, 1.4),
                                         damping=m.damping * rng.uniform(0.7, 3.0),
                                         gain=tuple(tuple(float(v) for v in row) for row in g)))
    feed = np.array(base.feedthrough) * rng.uniform(0.7, 1.3, size=(2, 2))
    if not coupled:
        feed = np.diag(np.diag(feed))
    axes = {}
    for ax in AXES:
        a = base.axes[ax]
        q = int(rng.integers(0, 15)) if quarter_delays else 4 * int(rng.integers(0, 4))
        sensor = dataclasses.replace(a.sensor, delay_s=q / 4 / base.fs_hz)
        axes[ax] = dataclasses.replace(a, sensor=sensor)
    return dataclasses.replace(base, name="random", modes=tuple(modes), axes=axes,
                               feedthrough=tuple(tuple(float(v) for v in row) for row in feed))


def integral_controller(stage, crossover_hz: float = 20.0) -> Controller:
    """Return per-axis integral controllers K_a(z) = k T z / (z - 1) crossing over near ``crossover_hz``."""
    T = 1.0 / stage.fs_hz
    g0 = np.diag(stage.dc_gain())
    parts = {}
    for i, ax in enumerate(AXES):
        k = 2 * np.pi * crossover_hz / g0[i]
        parts[ax] = ct.ss([[1.0]], [[1.0]], [[k * T]], [[k * T]], T)
    return Controller(fs_hz=stage.fs_hz, x=parts["x"], y=parts["y"])
