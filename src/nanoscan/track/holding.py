"""A low-gain integral loop that only holds the stage while the feedforward does the tracking.

With the tracking left to the feedforward, the feedback need only reject slow disturbances
(creep, drift, the frame-scale part of hysteresis): an integrator per axis whose loop gain
crosses 0 dB at ``crossover_hz`` on the model's DC gain,

    K(z) = k_i T / (1 - z^-1),   k_i = 2 pi f_c / G_aa(0),

passes the sensor noise to the true position only below f_c (the noise floor drops with the
bandwidth) and, far below the first resonance, tolerates its shift: the loop gain at the
resonance is about (f_c / f_r) / (2 zeta). ``docs/tracking.md`` shows what it buys.
"""
from __future__ import annotations

import math

import control as ct
import numpy as np

from nanoscan.formats.controller_json import Controller
from nanoscan.errors import ConfigError
from nanoscan.track.loop import continuous_frf


def holding_controller(model, fs_hz: float, *, crossover_hz: float = 40.0) -> Controller:
    """Return a per-axis integral :class:`~nanoscan.formats.Controller` with crossover ``crossover_hz``.

    Parameters
    ----------
    model : control.StateSpace
        The identified continuous 2x2 model (its DC gains set the integral gains).
    fs_hz : float
        Sample rate [Hz].
    crossover_hz : float
        Loop-gain crossover [Hz], in (0, fs_hz / 100].

    Returns
    -------
    Controller
        ``meta`` records the method and the crossover.

    Raises
    ------
    ConfigError
        For a crossover out of range or a model with no DC gain on an axis.
    """
    if not (isinstance(crossover_hz, (int, float)) and 0 < crossover_hz <= fs_hz / 100):
        raise ConfigError(f"crossover_hz must be in (0, {fs_hz / 100:g}] Hz; got {crossover_hz!r}")
    g0 = continuous_frf(model, [0.0])[0].real
    dt_s = 1.0 / fs_hz
    parts = {}
    for a, ax in enumerate(("x", "y")):
        if not math.isfinite(g0[a, a]) or abs(g0[a, a]) < 1e-12:
            raise ConfigError(f"model DC gain G_{ax}{ax}(0) must be nonzero and finite; got {g0[a, a]!r}")
        ki = 2.0 * np.pi * crossover_hz / g0[a, a]
        parts[ax] = ct.ss([[1.0]], [[dt_s]], [[ki]], [[ki * dt_s]], dt_s)       # u[k] = k_i T sum_{i<=k} e[i]
    return Controller(fs_hz=float(fs_hz), x=parts["x"], y=parts["y"],
                      meta={"method": "integral (holding loop for feedforward)", "crossover_hz": float(crossover_hz)})
