"""The summary of a stage that ``nanoscan stage show`` prints and the paper report records."""
from __future__ import annotations

import math

from nanoscan.formats import AXES


def _db_ratio(num: complex, den: complex) -> float | None:
    """Return 20 log10 |num / den|, or None where a side is zero (no coupling, or no direct path)."""
    if num == 0 or den == 0:
        return None
    return 20 * math.log10(abs(num / den))


def _axis_summary(stage, ax: str) -> dict:
    a = stage.axes[ax]
    return {
        "drive": a.amplifier.drive, "amplifier_gain": a.amplifier.gain, "bias_v": a.amplifier.bias_v,
        "v_range": [a.amplifier.v_min, a.amplifier.v_max], "u_range_v": list(a.amplifier.u_limits()),
        "travel_m": a.travel_m, "sensor_gain_m_per_v": a.sensor.gain_m_per_v,
        "sensor_lowpass_hz": a.sensor.lowpass_hz, "sensor_delay_s": a.sensor.delay_s,
        "noise_m_per_rthz": a.sensor.noise_m_per_rthz,
        "noise_sigma_m": a.sensor.noise_m_per_rthz * math.sqrt(stage.fs_hz / 2),
        "hysteresis_loop_width": a.hysteresis.loop_width, "creep_per_decade": a.creep.per_decade,
        "drift_rate_m_per_s": a.drift.rate_m_per_s,
    }


def stage_summary(stage) -> dict:
    """Return the summary printed by ``nanoscan stage show`` (JSON-ready, SI plus Hz/dB).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage.

    Returns
    -------
    dict
        ``name``, ``description``, ``source``; ``modes_hz`` and ``damping`` per axis (modes
        dominating the axis's direct path, by frequency); ``dc_gain`` (``xx``, ``xy``, ``yx``,
        ``yy``, V/V); ``cross_coupling_db_100hz`` (``yx`` = |G_yx/G_xx|, ``xy`` = |G_xy/G_yy|
        at 100 Hz in dB, ``None`` for a stage without cross-coupling); ``converters``; and per
        axis the drive, ranges, sensor and nonlinear settings (``axes``).
    """
    dc = stage.dc_gain()
    G100 = stage.frf([100.0])[0]
    c = stage.converters
    return {
        "name": stage.name,
        "description": stage.description,
        "source": stage.source,
        "modes_hz": {ax: [m.freq_hz for m in stage.modes_of(ax)] for ax in AXES},
        "damping": {ax: [m.damping for m in stage.modes_of(ax)] for ax in AXES},
        "dc_gain": {"xx": dc[0, 0], "xy": dc[0, 1], "yx": dc[1, 0], "yy": dc[1, 1]},
        # Cross-coupling relative to the direct path of the same input: |G_yx/G_xx| (input x), |G_xy/G_yy| (input y).
        "cross_coupling_db_100hz": {"yx": _db_ratio(G100[1, 0], G100[0, 0]), "xy": _db_ratio(G100[0, 1], G100[1, 1])},
        "converters": {"bits": c.bits, "range_v": c.range_v, "sample_rate_hz": c.sample_rate_hz,
                       "computation_delay_samples": c.computation_delay_samples},
        "axes": {ax: _axis_summary(stage, ax) for ax in AXES},
    }
