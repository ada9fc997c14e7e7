"""Closed-loop simulation of the XY stage: a thin, validating wrapper over the C core.

    simulate(stage, reference, controller=None, *, seed=0, effects=None, oversample=None, u_ff=None)
    simulate_drive(stage, u, *, seed=0, effects=None, oversample=None)

Sample k (period T = stage.dt): the ADC reads v[k] at t = kT; the controller computes
u = u_ff[k] + K e[k] from e[k] = r[k]/sensor_gain - v[k] (u_ff: an optional feedforward
DAC input, zero by default); with the "delay" effect on that u is applied at
k+1 (held by the DAC's zero-order hold over [(k+1)T, (k+2)T)), else over [kT, (k+1)T).
``simulate_drive`` applies u[k] over [kT, (k+1)T) (the drive is the DAC output itself, no
loop computes it). See docs/simulator.md for the physics and the C API.
"""
from __future__ import annotations

# Not in __all__, imported here only for callers that still import them from the package
# (undocumented helpers: import them from their modules): default_oversample, pi_apply, pi_operators.
from nanoscan.sim.coeffs import StageCoefficients, default_oversample, discrete_frf, stage_coefficients
from nanoscan.sim.core import EFFECTS, SimResult, simulate, simulate_drive
from nanoscan.sim.hysteresis import pi_apply, pi_operators

__all__ = [
    "EFFECTS", "SimResult", "StageCoefficients", "discrete_frf", "simulate", "simulate_drive",
    "stage_coefficients",
]
