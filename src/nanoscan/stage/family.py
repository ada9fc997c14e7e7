"""A documented random family of XY stages, for evidence beyond ``yong2009`` (issue 11).

``random_stage(seed)`` draws one stage description (a ``nanoscan.stage/1`` document, the
structure of the ``yong2009`` preset) and returns the ``Stage`` the loader builds from it, so
every drawn stage is a valid stage file (``stage_toml`` gives its text). ``family(n, seed)``
draws ``n`` of them from one seed. The ranges (``FamilySpec``, issue 11's list):

* sample rate 20-100 kHz (log-uniform, rounded to 100 Hz); one sample of computation delay;
* first mode of each axis from 500 Hz to fs/10 (log-uniform); the Y first mode within +-2 % of
  the X one (a near-degenerate X/Y pair) in half the stages, else within a factor e^+-0.3;
* 1-4 modes per axis: above the first, each at 1.6-2.6 x the one below (kept below 0.4 fs),
  8-30 dB below it; damping 0.002-0.05 (log-uniform) for every mode;
* cross-coupling -50 to -15 dB at the first mode (uniform in dB): a mode of axis a moves the
  other sensor by c_o and is driven by the other input by c_i, gains g phi_a psi_b (rank one);
* sensor delay 0-3 samples (uniform; exactly 0 in a tenth of the axes), a 2nd-order sensor
  low-pass at 0.2-0.35 fs, amplifier bandwidth 0.5-1 fs;
* charge or voltage drive (hysteresis loop 1-2 % or 8-15 % of span), either gain sign per axis
  (the sign of the amplifier gain and of that input's modal gains);
* static direct gain 1.5-3 V/V per axis (modal sum plus a feedthrough of +-10 % of it);
* everything else as ``yong2009`` (16-bit +-10 V converters, 25 um travel, 2.5 um/V sensors,
  sensor noise 0.5-2 x 3.2e-11 m/sqrt(Hz), creep and drift).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nanoscan.stage.loader import FORMAT, dumps, parse_stage
from nanoscan.stage.model import AXES, Stage
from nanoscan.errors import ArgumentError


@dataclass(frozen=True)
class FamilySpec:
    """Ranges of the random stage family (module docstring; SI units, frequencies in Hz)."""

    sample_rate_hz: tuple = (20e3, 100e3)
    first_mode_min_hz: float = 500.0
    first_mode_max_fraction_of_fs: float = 0.1
    damping: tuple = (0.002, 0.05)
    coupling_db: tuple = (-50.0, -15.0)
    modes_per_axis: tuple = (1, 4)
    near_degenerate_probability: float = 0.5
    near_degenerate_spread: float = 0.02
    sensor_delay_samples: tuple = (0.0, 3.0)
    direct_gain: tuple = (1.5, 3.0)


def _loguniform(rng, lo, hi):
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _axis_doc(rng, fs_hz, sign):
    charge = bool(rng.random() < 0.5)
    k = float(rng.uniform(0.0, 3.0))
    delay = 0.0 if rng.random() < 0.1 else k / fs_hz
    return {
        "travel_m": 25e-6,
        "amplifier": {"drive": "charge" if charge else "voltage", "gain": 20.0 * sign, "bias_v": 40.0,
                      "v_min": 0.0, "v_max": 100.0, "lowpass_hz": round(rng.uniform(0.5, 1.0) * fs_hz, 1)},
        "sensor": {"gain_m_per_v": 2.5e-6, "lowpass_hz": round(rng.uniform(0.2, 0.35) * fs_hz, 1), "lowpass_order": 2,
                   "delay_s": delay, "noise_m_per_rthz": 3.2e-11 * _loguniform(rng, 0.5, 2.0)},
        "hysteresis": {"model": "prandtl-ishlinskii",
                       "loop_width": rng.uniform(0.01, 0.02) if charge else rng.uniform(0.08, 0.15), "operators": 10},
        "creep": {"per_decade": 0.01, "tau_min_s": 0.01, "tau_max_s": 1000.0},
        "drift": {"rate_m_per_s": 2e-9, "random_m": 2e-9, "tau_s": 20.0},
    }


def _axis_modes(rng, spec, a, f1, fs_hz, sign, sign_other, total):
    """Return the [[modes]] tables of axis ``a`` (0: x, 1: y), their static direct sum ``total`` [V/V]."""
    n = int(rng.integers(spec.modes_per_axis[0], spec.modes_per_axis[1] + 1))
    freqs, rel = [f1], [1.0]
    while len(freqs) < n:
        f = freqs[-1] * rng.uniform(1.6, 2.6)
        if f >= 0.4 * fs_hz:
            break
        freqs.append(f)
        rel.append(rel[-1] * 10 ** (-rng.uniform(8.0, 30.0) / 20))
    rel = np.array(rel) * rng.choice([-1.0, 1.0], size=len(rel))
    rel[0] = 1.0
    # The modes' static sum is the axis's direct gain |total|; its sign comes from ``sgn`` (the input's sign).
    g = abs(total) / float(np.sum(rel))
    out = []
    for j, (f, r) in enumerate(zip(freqs, rel)):
        c_o = 10 ** (rng.uniform(*spec.coupling_db) / 20) * rng.choice([-1.0, 1.0])
        c_i = 10 ** (rng.uniform(*spec.coupling_db) / 20) * rng.choice([-1.0, 1.0])
        phi = [1.0, c_o] if a == 0 else [c_o, 1.0]      # sensor (output) shape
        psi = [1.0, c_i] if a == 0 else [c_i, 1.0]      # actuator (input) shape
        sgn = [sign, sign_other] if a == 0 else [sign_other, sign]
        gain = {f"gain_{AXES[o]}{AXES[i]}": float(g * r * phi[o] * psi[i] * sgn[i]) for o in range(2) for i in range(2)}
        out.append({"name": f"{AXES[a]}{j + 1}", "freq_hz": round(float(f), 3),
                    "damping": _loguniform(rng, *spec.damping), **gain})
    return out


def random_stage_doc(seed, spec: FamilySpec = FamilySpec(), *, name: str | None = None) -> dict:
    """Return the ``nanoscan.stage/1`` document of the stage drawn with ``seed`` (module docstring).

    Parameters
    ----------
    seed : int or numpy.random.Generator
        Seed of the draw (the same seed, the same stage).
    spec : FamilySpec
        The ranges.
    name : str, optional
        The stage's name (default ``family-<seed>``).

    Returns
    -------
    dict
        The document, as ``tomllib`` would read it from the stage file.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    fs_hz = round(_loguniform(rng, *spec.sample_rate_hz), -2)
    f_hi = spec.first_mode_max_fraction_of_fs * fs_hz
    f1x = _loguniform(rng, spec.first_mode_min_hz, f_hi)
    if rng.random() < spec.near_degenerate_probability:
        f1y = f1x * (1 + rng.uniform(-spec.near_degenerate_spread, spec.near_degenerate_spread))
    else:
        f1y = f1x * float(np.exp(rng.uniform(-0.3, 0.3)))
    f1y = float(np.clip(f1y, spec.first_mode_min_hz * 0.98, f_hi))
    signs = [float(rng.choice([-1.0, 1.0])) for _ in AXES]
    direct = [rng.uniform(*spec.direct_gain) * s for s in signs]
    ft = [d * rng.uniform(-0.1, 0.1) for d in direct]
    modes = (_axis_modes(rng, spec, 0, f1x, fs_hz, signs[0], signs[1], direct[0] - ft[0])
             + _axis_modes(rng, spec, 1, f1y, fs_hz, signs[1], signs[0], direct[1] - ft[1]))
    label = name or (f"family-{seed}" if not isinstance(seed, np.random.Generator) else "family")
    return {
        "format": FORMAT, "name": label,
        "description": f"random stage of nanoscan.stage.family (f1 {f1x:.0f}/{f1y:.0f} Hz, fs {fs_hz / 1e3:g} kHz)",
        "converters": {"bits": 16, "range_v": 10.0, "sample_rate_hz": float(fs_hz), "computation_delay_samples": 1},
        "axes": {ax: _axis_doc(rng, fs_hz, signs[i]) for i, ax in enumerate(AXES)},
        "modes": modes,
        "feedthrough": {"xx": float(ft[0]), "xy": 0.0, "yx": 0.0, "yy": float(ft[1])},
    }


def random_stage(seed, spec: FamilySpec = FamilySpec(), *, name: str | None = None) -> Stage:
    """Return the ``Stage`` drawn with ``seed``: ``random_stage_doc`` through the stage loader.

    Parameters
    ----------
    seed : int or numpy.random.Generator
    spec : FamilySpec
    name : str, optional

    Returns
    -------
    Stage
        A valid stage (the loader's checks applied), ``source`` ``family:<seed>``.
    """
    return parse_stage(random_stage_doc(seed, spec, name=name), source=f"family:{seed}")


def stage_toml(stage: Stage) -> str:
    """Return the stage file text of a drawn stage (``nanoscan.stage.dumps``)."""
    return dumps(stage)


def family(n: int, seed: int = 0, spec: FamilySpec = FamilySpec()) -> list:
    """Return ``n`` stages drawn from the seeds ``seed, seed + 1, ...`` (one stage per seed).

    Parameters
    ----------
    n : int
        Number of stages (>= 1).
    seed : int
        First seed.
    spec : FamilySpec

    Returns
    -------
    list of Stage
    """
    if not (isinstance(n, int) and n >= 1):
        raise ArgumentError(f"n must be an integer >= 1; got {n!r}")
    return [random_stage(seed + i, spec) for i in range(n)]
