"""Example discrete controllers for tests, benchmarks and docs (not designs: see nanoscan.design).

``integral_notch(fs_hz)`` is an 8-state-per-axis controller with the features that make a
40 kHz realization hard: an integrator at z = 1, a lag pole at a few Hz (z = 1 - 5e-4) and
lightly damped poles at the 2.7 kHz resonance. ``integral(fs_hz, ki)`` is a pure integral
controller, stabilizing on the yong2009 stage for small ``ki``.
"""
from __future__ import annotations

import math

import control as ct
import numpy as np

from nanoscan.formats.controller_json import Controller
# scipy's realizations whatever is installed: python-control's ss(tf) switches to SLICOT TD04AD
# (other coordinates) when slycot imports, and the tests of the exported code rely on these
from nanoscan.design.slycot_free import as_ss


def _axis_8(f_res_hz: float, sign: float, ki: float):
    w = 2 * math.pi * f_res_hz
    s = ct.tf("s")
    integ = ki / s
    lag = (s / (2 * math.pi * 300) + 1) / (s / (2 * math.pi * 3.16) + 1)          # W_p-like, pole at 3.16 Hz
    res = (s**2 + 2 * 0.3 * w * s + w**2) / (s**2 + 2 * 0.01 * w * s + w**2)      # lightly damped poles at f_res
    w2 = 2 * math.pi * 6000.0
    notch = (s**2 + 2 * 0.05 * w2 * s + w2**2) / (s**2 + 2 * 0.5 * w2 * s + w2**2)
    wl = 2 * math.pi * 9000.0
    roll = wl**2 / (s**2 + 2 * 0.7 * wl * s + wl**2)
    # series of small state spaces: a single 8th-order transfer function would put its
    # coefficients over 30 decades (a numerical trap of its own)
    sys = as_ss(sign * integ)
    for f in (lag, res, notch, roll):
        sys = ct.series(sys, as_ss(f))
    return sys


def integral_notch(fs_hz: float = 40000.0, *, ki: float = 300.0, method: str = "tustin") -> Controller:
    """Return an 8-state-per-axis discrete controller (integrator, lag, resonant pair, notch, roll-off)."""
    kx = ct.sample_system(_axis_8(2682.13, 1.0, ki), 1.0 / fs_hz, method=method)
    ky = ct.sample_system(_axis_8(2712.65, -1.0, ki), 1.0 / fs_hz, method=method)
    return Controller(fs_hz=fs_hz, x=kx, y=ky,
                      meta={"design": "nanoscan.export.examples.integral_notch (test controller, not a design)"})


def integral(fs_hz: float = 40000.0, *, ki: float = 300.0) -> Controller:
    """Return the per-axis integral controller u = +-ki/s e (forward Euler; sign follows the stage's gain)."""
    dt_s = 1.0 / fs_hz
    kx = ct.ss([[1.0]], [[1.0]], [[ki * dt_s]], [[0.0]], dt_s)
    ky = ct.ss([[1.0]], [[1.0]], [[-ki * dt_s]], [[0.0]], dt_s)
    return Controller(fs_hz=fs_hz, x=kx, y=ky, meta={"design": "integral ki = %g /s" % ki})


def mimo_from(ctrl: Controller) -> Controller:
    """Return the per-axis controller ``ctrl`` as one 2x2 controller with a small cross term."""
    Kx, Ky = ctrl.x, ctrl.y
    K = ct.append(Kx, Ky)
    B = np.array(K.B, float)
    B[: Kx.nstates, 1] = 0.05 * B[: Kx.nstates, 0]        # x controller also sees e_y a little
    Km = ct.ss(K.A, B, K.C, K.D, K.dt)
    return Controller(fs_hz=ctrl.fs_hz, xy=Km, meta=dict(ctrl.meta, coupling="0.05 cross term"))


def notch_integral(fs_hz: float = 40000.0, *, ki: float = 1500.0, method: str = "tustin") -> Controller:
    """Return a stabilizing per-axis controller for yong2009: integrator, notch on the first mode, roll-off.

    ``+-ki/s * notch(f1, zeta 0.02 -> 0.7) * lowpass(6 kHz, 2nd order)`` per axis, Tustin at ``fs_hz``,
    sign following the axis' DC gain. A baseline to exercise the exported code in closed loop,
    not the paper's H-infinity design.
    """
    out = {}
    for ax, f1, sign in (("x", 2682.13, 1.0), ("y", 2712.65, -1.0)):
        s = ct.tf("s")
        w = 2 * math.pi * f1
        wl = 2 * math.pi * 6000.0
        sys = as_ss(sign * ki / s)
        for f in ((s**2 + 2 * 0.02 * w * s + w**2) / (s**2 + 2 * 0.7 * w * s + w**2),
                  wl**2 / (s**2 + 2 * 0.7 * wl * s + wl**2)):
            sys = ct.series(sys, as_ss(f))
        out[ax] = ct.sample_system(sys, 1.0 / fs_hz, method=method)
    return Controller(fs_hz=fs_hz, x=out["x"], y=out["y"],
                      meta={"design": f"nanoscan.export.examples.notch_integral ki = {ki:g} /s (baseline, not a design)"})


def slow_lags(fs_hz: float = 40000.0, *, ki: float = 300.0) -> Controller:
    """Return a per-axis integrator with two lag-lead pairs whose poles sit at 1 Hz and 2 Hz.

    At 40 kHz these poles are z = 0.99984 and 0.99969: a biquad holding both stores
    a1 = -1.99953, a2 = 0.99953, which float32 cannot represent to better than a few
    percent of the response; the modal delta form stores -1.6e-4 and -3.1e-4 instead.
    """
    s = ct.tf("s")
    out = {}
    for ax, sign in (("x", 1.0), ("y", -1.0)):
        sys = as_ss(sign * ki / s)
        for f in ((s / (2 * math.pi * 100) + 1) / (s / (2 * math.pi * 1.0) + 1),
                  (s / (2 * math.pi * 200) + 1) / (s / (2 * math.pi * 2.0) + 1)):
            sys = ct.series(sys, as_ss(f))
        out[ax] = ct.sample_system(sys, 1.0 / fs_hz, method="tustin")
    return Controller(fs_hz=fs_hz, x=out["x"], y=out["y"], meta={"design": "nanoscan.export.examples.slow_lags"})
