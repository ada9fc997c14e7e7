"""Varied copies of a stage: the parameters of the robustness analysis.

Each parameter is a factor (or a shift) applied to the exact stage; 1 (0 for the delay) is the
stage itself. ``f1_scale`` scales the first X and the first Y mode frequencies together (the
other modes stay), ``damping_scale`` every mode's damping ratio, ``gain_x_scale`` /
``gain_y_scale`` the plant's gain from the X / Y input (every modal gain and feed-through of that
input column: an amplifier or actuator gain change; the amplifier's voltage gain and limits, which
the simulator uses for saturation, stay), ``extra_delay_samples`` adds a transport delay of that
many controller samples (a real number) to both sensors.
"""
from __future__ import annotations

import dataclasses
import math

from nanoscan.errors import ConfigError
from nanoscan.formats import AXES

#: The parameters, their nominal value and the search bracket of the boundary search.
PARAMETERS = {
    "f1_scale": {"nominal": 1.0, "bracket": (0.2, 5.0), "log": True},
    "damping_scale": {"nominal": 1.0, "bracket": (0.01, 100.0), "log": True},
    "gain_x_scale": {"nominal": 1.0, "bracket": (0.01, 100.0), "log": True},
    "gain_y_scale": {"nominal": 1.0, "bracket": (0.01, 100.0), "log": True},
    "extra_delay_samples": {"nominal": 0.0, "bracket": (None, 40.0), "log": False},
}


def first_modes(stage) -> tuple:
    """Return the names of the first X and first Y modes of ``stage`` (lowest frequency of each axis).

    Parameters
    ----------
    stage : nanoscan.stage.Stage

    Returns
    -------
    tuple of str
        One or two mode names (one if an axis has no mode of its own).
    """
    names = []
    for ax in AXES:
        own = stage.modes_of(ax)
        if own:
            names.append(own[0].name)
    return tuple(dict.fromkeys(names))


def check_values(values: dict) -> dict:
    """Return ``values`` with every key a known parameter and every value finite (scales > 0).

    Raises
    ------
    ConfigError
        On an unknown name, a non-number, or a scale <= 0.
    """
    out = {}
    for k, v in values.items():
        if k not in PARAMETERS:
            raise ConfigError(f"stage parameter {k!r}: unknown; allowed: {', '.join(PARAMETERS)}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"stage parameter {k}: must be a finite number; got {v!r}")
        if k != "extra_delay_samples" and v <= 0:
            raise ConfigError(f"stage parameter {k}: must be > 0; got {v!r}")
        out[k] = float(v)
    return out


def _scaled_mode(mode, f1_names, f1: float, zeta: float, gx: float, gy: float):
    (gxx, gxy), (gyx, gyy) = mode.gain
    gain = ((gxx * gx, gxy * gy), (gyx * gx, gyy * gy))
    freq = mode.freq_hz * (f1 if mode.name in f1_names else 1.0)
    return dataclasses.replace(mode, freq_hz=freq, damping=mode.damping * zeta, gain=gain)


def vary_stage(stage, **values):
    """Return a copy of ``stage`` with the parameters ``values`` applied (see the module docstring).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The exact stage.
    **values : float
        ``f1_scale``, ``damping_scale``, ``gain_x_scale``, ``gain_y_scale`` (factors > 0, default 1)
        and ``extra_delay_samples`` (samples of ``stage.fs_hz``, default 0; the sensor delays stay >= 0).

    Returns
    -------
    nanoscan.stage.Stage
        The varied stage (named ``<name>~varied``), or ``stage`` itself when every value is nominal.

    Raises
    ------
    ConfigError
        On an unknown parameter, a scale <= 0 or a delay making a sensor delay negative.
    """
    v = check_values(values)
    if all(v.get(k, p["nominal"]) == p["nominal"] for k, p in PARAMETERS.items()):
        return stage
    f1, zeta = v.get("f1_scale", 1.0), v.get("damping_scale", 1.0)
    gx, gy = v.get("gain_x_scale", 1.0), v.get("gain_y_scale", 1.0)
    names = first_modes(stage)
    modes = tuple(_scaled_mode(m, names, f1, zeta, gx, gy) for m in stage.modes)
    (dxx, dxy), (dyx, dyy) = stage.feedthrough
    feed = ((dxx * gx, dxy * gy), (dyx * gx, dyy * gy))
    extra_s = v.get("extra_delay_samples", 0.0) / stage.fs_hz
    axes = {}
    for ax in AXES:
        a = stage.axes[ax]
        delay = a.sensor.delay_s + extra_s
        if delay < -1e-15:
            raise ConfigError(f"extra_delay_samples: must be >= {-a.sensor.delay_s * stage.fs_hz:g} "
                              f"(sensor {ax} delay {a.sensor.delay_s:g} s); got {v['extra_delay_samples']:g}")
        axes[ax] = dataclasses.replace(a, sensor=dataclasses.replace(a.sensor, delay_s=max(0.0, delay)))
    return dataclasses.replace(stage, name=f"{stage.name}~varied", modes=modes, feedthrough=feed, axes=axes)
