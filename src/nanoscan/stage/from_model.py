"""A simulatable stage from measurements only: an identified model plus a few settings.

``Stage.from_model(model, settings)`` turns the high-order 2x2 model that ``nanoscan identify``
writes (``nanoscan.lti/1``, u [V] -> v [V]) into a :class:`~nanoscan.stage.model.Stage`:

1. the lightly damped pole pairs of the model (damping < 0.3, within the identified band up to
   1.2 x its top) become the stage's modes; pairs closer than 0.1 % in frequency and damping
   (one physical mode seen from both inputs) are merged;
2. the rest of the model (its well-damped and real poles, right-half-plane zeros) is the lag of
   the measurement chain: per output a sensor transport delay on a quarter-sample grid (so the
   simulator realizes it exactly) and a Butterworth low-pass, per input an amplifier pole,
   chosen by the smallest fit residual;
3. the modal gains (a real 2x2 matrix per mode) and the feed-through are fitted to the model's
   response by linear least squares, relative to each channel's size, over the band;
4. converters, actuator, sensor gain and noise, travel and the nonlinear effects come from the
   settings, or from the defaults below; every value records where it came from
   (``Stage.provenance``), so a report can list them.

The settings file is a small TOML with the tables of the stage format, every key optional::

    name = "my-stage"
    [converters]            # bits, range_v, sample_rate_hz, computation_delay_samples
    sample_rate_hz = 50000.0
    [sensor]                # both axes; [axes.x.sensor] etc. for one axis
    gain_m_per_v = 2.0e-6
    noise_m_per_rthz = 2e-11
    [amplifier]             # drive, gain, bias_v, v_min, v_max, lowpass_hz (fitted when absent)
    gain = 15.0
    [axes.y]
    travel_m = 20e-6
"""
from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import warnings
from types import MappingProxyType

import numpy as np

from nanoscan.errors import ConfigError, InputNotFoundError
from nanoscan.formats import AXES, lti_json
from nanoscan.formats.files import display, read_text
from nanoscan.formats.frf_csv import check_sample_rate
from nanoscan.formats.meta import DefaultUsedWarning, meta_value
from nanoscan.stage.loader import FORMAT, SCHEMA, _check_number, parse_stage
from nanoscan.stage.model import Stage, butterworth_frf

#: Pole pairs below this damping ratio are modes (as ``nanoscan identify`` counts resonances).
MODE_DAMPING_MAX = 0.3
#: Pairs within this relative distance in frequency and damping are one mode.
MERGE_TOL = 1e-3
#: Modes up to this multiple of the identified band's top are kept (beyond it the fit is blind).
BAND_MARGIN = 1.2
#: The delay is searched on this grid (fraction of a sample) up to MAX_DELAY_SAMPLES.
DELAY_STEP_SAMPLES = 0.25
MAX_DELAY_SAMPLES = 8.0
#: The searched sensor low-pass is a Butterworth of this order (a capacitive sensor's demodulator).
SENSOR_LOWPASS_ORDER = 2
#: A fit worse than this (max error over the band / the channel's peak, direct channels) warns.
FIT_WARN = 0.05

_SOURCE_PAPER = "default: the paper's stage (Yong, Liu & Moheimani, Sec. 3), as the yong2009 preset"
#: The settings every stage needs, with the value used when the settings do not give it.
DEFAULTS = {
    "converters": {
        "bits": (16, "default: 16-bit DS2001/DS2102 converters of the paper (Sec. 3)"),
        "range_v": (10.0, "default: +-10 V, the paper's dSPACE converters"),
        "sample_rate_hz": (40000.0, "default: 40 kHz, the paper's loop rate (Sec. 3)"),
        "computation_delay_samples": (1, "default: one sample of compute latency, the yong2009 assumption"),
    },
    "axis": {"travel_m": (None, "default: what the actuator reaches, sensor gain x |DC gain| x input span "
                                "(capped at 0.01 m)")},
    "amplifier": {
        "drive": ("voltage", "default: voltage drive (only labels the axis; the dynamics are in the model)"),
        "gain": (20.0, _SOURCE_PAPER + ": equivalent gain 20"),
        "bias_v": (40.0, _SOURCE_PAPER + ": 40 V bias (Sec. 4)"),
        "v_min": (0.0, _SOURCE_PAPER + ": P-888.50 range 0..100 V"),
        "v_max": (100.0, _SOURCE_PAPER + ": P-888.50 range 0..100 V"),
        "lowpass_hz": (None, "fit: the model's lag per input as a first-order amplifier pole (inf when none fits better)"),
    },
    "sensor": {
        "gain_m_per_v": (2.5e-6, _SOURCE_PAPER + ": ADE 8810 static gain 2.5 um/V"),
        "lowpass_hz": (None, "fit: with delay_s, the lag of the model as a 2nd-order Butterworth low-pass "
                             "(none when that fits better)"),
        "lowpass_order": (None, "fit: 2 with a fitted low-pass, 0 without"),
        "delay_s": (None, "fit: the model's residual lag as a transport delay, on a quarter-sample grid"),
        "noise_m_per_rthz": (3.2e-11, "default: the yong2009 calibration (docs/calibration.md)"),
    },
    "hysteresis": {
        "model": ("prandtl-ishlinskii", "default: the only model"),
        "loop_width": (0.0, "default: off; a linear model says nothing about hysteresis"),
        "operators": (10, "default: as yong2009 (no effect with loop_width 0)"),
    },
    "creep": {
        "per_decade": (0.0, "default: off; a linear model says nothing about creep"),
        "tau_min_s": (0.01, "default: as yong2009 (no effect with per_decade 0)"),
        "tau_max_s": (1000.0, "default: as yong2009 (no effect with per_decade 0)"),
    },
    "drift": {
        "rate_m_per_s": (0.0, "default: off"),
        "random_m": (0.0, "default: off"),
        "tau_s": (20.0, "default: as yong2009 (no effect with random_m 0)"),
    },
}
_AXIS_TABLES = ("amplifier", "sensor", "hysteresis", "creep", "drift")


# -- settings --------------------------------------------------------------------------------

def _read_settings(settings) -> tuple[dict, str]:
    """Return (settings dict, its name for messages) from None, a dict or a TOML path."""
    if settings is None:
        return {}, "settings"
    if isinstance(settings, dict):
        return settings, "settings"
    if not isinstance(settings, (str, os.PathLike)):
        raise ConfigError(f"settings: must be None, a dict or the path of a TOML file; got {type(settings).__name__}")
    if not os.path.exists(settings):
        raise InputNotFoundError(f"settings file not found: {display(settings)}")
    text = read_text(settings, "settings file")
    try:
        return tomllib.loads(text.removeprefix("\ufeff")), display(settings)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{display(settings)}: not valid TOML: {display(exc)}") from None
    except RecursionError:
        raise ConfigError(f"{display(settings)}: not valid TOML here: nested too deeply") from None


def _partial(table, schema: dict, prefix: str) -> dict:
    """Return ``table`` with every present key checked against ``schema`` (keys are optional).

    ``prefix`` names the table in messages (``"settings.toml: axes.x.sensor."``).
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{prefix.rstrip('.')}: must be a table; got {table!r}"[:200])
    out = {}
    for key, val in table.items():
        if key not in schema:
            raise ConfigError(f"{prefix}{display(key)}: unknown key; allowed keys: {', '.join(schema)}"[:300])
        spec = schema[key]
        if spec[0] in ("number", "integer"):
            out[key] = _check_number(f"{prefix}{key}", val, spec)
        elif not isinstance(val, str) or val not in spec:
            raise ConfigError(f"{prefix}{key}: must be one of {', '.join(map(repr, spec))}; got {val!r}"[:300])
        else:
            out[key] = val
    return out


def _axis_part(t: dict, prefix: str) -> dict:
    """Return {"axis": {...}, "amplifier": {...}, ...} of one axis table (or the top level)."""
    part = {sub: _partial(t.get(sub, {}), SCHEMA[sub], f"{prefix}{sub}.") for sub in _AXIS_TABLES}
    part["axis"] = _partial({k: t[k] for k in ("travel_m",) if k in t}, SCHEMA["axis"], prefix)
    return part


def _check_settings(doc: dict, where: str) -> dict:
    """Return the settings as {"name", "description", "converters", "all": {...}, "x": {...}, "y": {...}}."""
    axis_keys = ("travel_m", *_AXIS_TABLES)
    top = {"name", "description", "converters", "axes", *axis_keys}
    for key in doc:
        if key not in top:
            raise ConfigError(f"{where}: {display(key)}: unknown key; allowed: {', '.join(sorted(top))}"[:300])
    out = {"converters": _partial(doc.get("converters", {}), SCHEMA["converters"], f"{where}: converters.")}
    for key in ("name", "description"):
        if key in doc and (not isinstance(doc[key], str) or (key == "name" and not doc[key])):
            raise ConfigError(f"{where}: {key}: must be a{' non-empty' if key == 'name' else ''} string; "
                              f"got {doc[key]!r}"[:200])
        out[key] = doc.get(key)
    out["all"] = _axis_part({k: doc[k] for k in doc if k in axis_keys}, f"{where}: ")
    axes = doc.get("axes", {})
    if not isinstance(axes, dict):
        raise ConfigError(f"{where}: axes: must be a table with keys x and/or y; got {axes!r}"[:200])
    for ax in axes:
        if ax not in AXES:
            raise ConfigError(f"{where}: axes.{display(ax)}: unknown axis; allowed: x, y")
    for ax in AXES:
        t = axes.get(ax, {})
        if not isinstance(t, dict):
            raise ConfigError(f"{where}: axes.{ax}: must be a table; got {t!r}"[:200])
        for k in t:
            if k not in axis_keys:
                raise ConfigError(f"{where}: axes.{ax}.{display(k)}: unknown key; allowed: {', '.join(axis_keys)}")
        out[ax] = _axis_part(t, f"{where}: axes.{ax}.")
    return out


def _resolve(settings: dict, where: str, measured: dict | None = None) -> tuple[dict, dict]:
    """Return (stage document without modes/feedthrough, provenance {key: (value, source)}).

    ``measured`` ({"converters.<key>": (value, source)}, e.g. the FRF header's sample rate) fills
    what the settings leave out; a settings value that contradicts it is refused.
    """
    prov: dict = {}
    conv = {}
    measured = measured or {}
    for key, (default, src) in DEFAULTS["converters"].items():
        given = key in settings["converters"]
        meas = measured.get(f"converters.{key}")
        if given and meas is not None and not math.isclose(float(settings["converters"][key]), float(meas[0]),
                                                            rel_tol=1e-9):
            raise ConfigError(f"{where}: converters.{key} = {settings['converters'][key]:g} contradicts "
                              f"{meas[1]}, {float(meas[0]):g}; give one value (or drop the setting)")
        conv[key] = settings["converters"][key] if given else (meas[0] if meas is not None else default)
        prov[f"converters.{key}"] = (conv[key], f"settings ({where})" if given else meas[1] if meas is not None else src)
    axes = {}
    for ax in AXES:
        t = {}
        for sub in ("axis",) + _AXIS_TABLES:
            vals = {}
            for key, (default, src) in DEFAULTS[sub].items():
                for scope, label in ((settings[ax][sub], f"axes.{ax}."), (settings["all"][sub], "")):
                    if key in scope:
                        vals[key], source = scope[key], f"settings ({where}: {label}{'' if sub == 'axis' else sub + '.'}{key})"
                        break
                else:
                    vals[key], source = default, src
                path = f"axes.{ax}." + ("" if sub == "axis" else f"{sub}.") + key
                prov[path] = (vals[key], source)
            if sub == "axis":
                t.update(vals)
            else:
                t[sub] = vals
        axes[ax] = t
    doc = {"format": FORMAT, "name": settings.get("name") or "from-model",
           "description": settings.get("description") or "", "converters": conv, "axes": axes}
    return doc, prov


# -- model -----------------------------------------------------------------------------------

def _read_model(model):
    """Return (StateSpace, its name) of a path, dict or python-control model; check 2x2, continuous, stable."""
    import control as ct  # lazily: python-control takes about a second to import

    if isinstance(model, (str, os.PathLike)):
        sys, name = lti_json.load(model), display(model)
    elif isinstance(model, dict):
        sys, name = lti_json.from_dict(model), "model"
    elif isinstance(model, ct.StateSpace):
        sys, name = model, "model"
    else:
        raise ConfigError(f"model: must be a model.json path, a nanoscan.lti/1 dict or a StateSpace; "
                          f"got {type(model).__name__}")
    if (sys.noutputs, sys.ninputs) != (2, 2):
        raise ConfigError(f"{name}: the stage model must be 2x2 (u_x, u_y -> v_x, v_y); got {sys.noutputs}x{sys.ninputs}")
    if sys.dt:
        raise ConfigError(f"{name}: the stage model must be continuous-time (dt null); got dt = {sys.dt}")
    fs_hz = (getattr(sys, "nanoscan_meta", None) or {}).get("fs_hz")
    if fs_hz is not None:        # the rate the model records (null: none), in the stage loader's range
        check_sample_rate(fs_hz, name, "meta.fs_hz")
    poles = np.linalg.eigvals(np.asarray(sys.A, dtype=float)) if sys.nstates else np.zeros(0)
    if poles.size and np.max(poles.real) >= 0:
        p = poles[np.argmax(poles.real)]
        raise ConfigError(f"{name}: the model is unstable: pole at {p.real:.4g}{p.imag:+.4g}j rad/s "
                          f"({abs(p) / (2 * math.pi):.4g} Hz); a stage must be stable")
    return sys, name, poles


def _modes_of(poles: np.ndarray, band_hz: tuple, name: str) -> list[tuple[float, float]]:
    """Return [(freq_hz, damping)] of the model's lightly damped pairs, merged and sorted."""
    pairs = poles[poles.imag > 0]
    wn = np.abs(pairs)
    zeta = -pairs.real / wn
    f = wn / (2 * math.pi)
    keep = (zeta < MODE_DAMPING_MAX) & (f <= BAND_MARGIN * band_hz[1])   # parse_stage refuses f >= 4 fs
    modes: list[tuple[float, float]] = []
    for fi, zi in sorted(zip(f[keep], zeta[keep])):
        if modes and abs(fi / modes[-1][0] - 1) < MERGE_TOL and abs(zi / modes[-1][1] - 1) < 10 * MERGE_TOL:
            continue
        modes.append((float(fi), float(zi)))
    if not modes:
        raise ConfigError(f"{name}: the model has no resonance (no pole pair with damping < {MODE_DAMPING_MAX} "
                          f"up to {BAND_MARGIN * band_hz[1]:g} Hz); a stage needs at least one mode")
    return modes


def _model_frf(sys, f: np.ndarray) -> np.ndarray:
    """Return the (K, 2, 2) response of ``sys`` at ``f`` [Hz] (eigen-decomposition, no python-control)."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    if A.size == 0:
        return np.broadcast_to(D.astype(complex), (f.size, 2, 2)).copy()
    lam, V = np.linalg.eig(A)
    Bt = np.linalg.solve(V, B)
    Ct = C @ V
    s = 2j * math.pi * f
    return np.einsum("pn,kn,nm->kpm", Ct, 1.0 / (s[:, None] - lam[None, :]), Bt) + D[None]


def _grid(band_hz: tuple, modes) -> np.ndarray:
    """Return the fit frequencies: log-spaced over the band plus dense points at each mode."""
    lo, hi = band_hz
    pts = [np.geomspace(lo, hi, 600)]
    for fm, z in modes:
        if lo <= fm <= hi:
            pts.append(fm * (1 + np.linspace(-6, 6, 49) * max(z, 1e-4)))
    f = np.unique(np.concatenate(pts))
    return f[(f >= lo) & (f <= hi)]


def _basis(f: np.ndarray, modes) -> np.ndarray:
    """Return the (K, 1 + n) fit basis: a constant (feed-through) and each mode's w^2/(s^2 + 2 z w s + w^2)."""
    s = 2j * math.pi * f
    return np.stack([np.ones_like(s)] + [(2 * math.pi * fm) ** 2 / (s**2 + 4 * math.pi * z * fm * s + (2 * math.pi * fm) ** 2)
                                         for fm, z in modes], axis=1)


def _fit_channel(g: np.ndarray, basis: np.ndarray, lag: np.ndarray):
    """Return (coefficients (1 + n,), relative cost) of one channel's modal fit behind ``lag(f)``."""
    w = 1.0 / (np.abs(g) + 1e-2 * np.max(np.abs(g)) + 1e-300)           # relative, with a floor
    Pw = basis * (lag * w)[:, None]
    M = np.vstack([Pw.real, Pw.imag])
    y = np.concatenate([(g * w).real, (g * w).imag])
    x, *_ = np.linalg.lstsq(M, y, rcond=None)
    return x, float(np.sum((M @ x - y) ** 2)) / y.size


def _best(G, basis, candidates: dict, fixed: list, channels) -> object:
    """Return the key of ``candidates`` (lag arrays) with the smallest summed cost over ``channels``."""
    costs = {key: sum(_fit_channel(G[:, a, b], basis, lag * fixed[(a, b)])[1] for a, b in channels)
             for key, lag in candidates.items()}
    return min(costs, key=costs.get)


def _fit(G, f, modes, fs_hz: float, band_hz, lags, amps):
    """Return (gains (n, 2, 2), D (2, 2), [(delay_s, lowpass_hz or None)] per output, [amp_hz or None] per input).

    G_ab = S_a(s) A_b(s) (sum_i g_i,ab M_i(s) + D_ab): output a's lag S_a is its sensor's
    (delay on a quarter-sample grid 0..MAX_DELAY_SAMPLES, and a 2nd-order Butterworth at
    0.2..10 x the band's top or none), input b's lag A_b its amplifier's (first order at
    0.5..20 x the band's top, or none). ``lags[a]`` = (delay_s, lowpass_hz) and ``amps[b]`` fix
    them where not None (``lowpass_hz`` 0: none). Sensors, then amplifiers, then sensors again
    are searched with the others held (the cost separates by channel).
    """
    basis, s = _basis(f, modes), 2j * math.pi * f
    sens_c, amp_c = [], []
    for delay_s, lowpass_hz in lags:
        delays = [delay_s] if delay_s is not None else \
            [k * DELAY_STEP_SAMPLES / fs_hz for k in range(int(MAX_DELAY_SAMPLES / DELAY_STEP_SAMPLES) + 1)]
        cutoffs = ([None] + list(band_hz[1] * np.geomspace(0.2, 10, 18)) if lowpass_hz is None
                   else [None] if lowpass_hz == 0 else [lowpass_hz])
        filt = {fc: (1.0 if fc is None else butterworth_frf(fc, SENSOR_LOWPASS_ORDER, s)) for fc in cutoffs}
        sens_c.append({(d, fc): np.exp(-s * d) * filt[fc] for fc in cutoffs for d in delays})
    for amp_hz in amps:
        poles = [None] + list(band_hz[1] * np.geomspace(0.5, 20, 12)) if amp_hz is None else \
            [None if math.isinf(amp_hz) else amp_hz]
        amp_c.append({fa: (np.ones_like(s) if fa is None else 1.0 / (1.0 + s / (2 * math.pi * fa))) for fa in poles})
    sens, amp = [(0.0, None)] * 2, [None, None]
    for step in ("sensors", "amplifiers", "sensors"):
        for k in range(2):
            if step == "sensors":
                fixed = {(k, b): amp_c[b][amp[b]] for b in range(2)}
                sens[k] = _best(G, basis, sens_c[k], fixed, [(k, 0), (k, 1)])
            else:
                fixed = {(a, k): sens_c[a][sens[a]] for a in range(2)}
                amp[k] = _best(G, basis, amp_c[k], fixed, [(0, k), (1, k)])
    coef = np.zeros((basis.shape[1], 2, 2))
    for a in range(2):
        for b in range(2):
            coef[:, a, b] = _fit_channel(G[:, a, b], basis, sens_c[a][sens[a]] * amp_c[b][amp[b]])[0]
    return coef[1:], coef[0], sens, amp


def _reach_m(doc: dict, dc: np.ndarray, a: int, ax: str) -> float:
    """Return the span [m] axis ``ax`` reaches: sensor gain x |DC gain| x amplifier-input span."""
    amp = doc["axes"][ax]["amplifier"]
    u = sorted(((amp["v_min"] - amp["bias_v"]) / amp["gain"], (amp["v_max"] - amp["bias_v"]) / amp["gain"]))
    return doc["axes"][ax]["sensor"]["gain_m_per_v"] * abs(dc[a, a]) * (u[1] - u[0])


def _set_travel(doc: dict, prov: dict, gains, D, where: str) -> None:
    """Fill the default travel (the reachable span); refuse a travel the actuator cannot reach."""
    dc = D + np.sum(gains, axis=0)
    for a, ax in enumerate(AXES):
        amp = doc["axes"][ax]["amplifier"]
        travel = doc["axes"][ax]["travel_m"]
        if amp["gain"] == 0 or not amp["v_min"] < amp["v_max"]:
            if travel is None:
                doc["axes"][ax]["travel_m"] = 1e-6   # a placeholder: parse_stage names the bad setting
            continue
        reach = _reach_m(doc, dc, a, ax)
        if travel is None:
            doc["axes"][ax]["travel_m"] = min(reach, 1e-2) if reach > 0 else 1e-6
            prov[f"axes.{ax}.travel_m"] = (doc["axes"][ax]["travel_m"], DEFAULTS["axis"]["travel_m"][1])
        elif travel > reach * (1 + 1e-9):
            raise ConfigError(f"{where}: axes.{ax}.travel_m: the actuator cannot reach {travel:g} m: sensor gain "
                              f"{doc['axes'][ax]['sensor']['gain_m_per_v']:g} m/V x DC gain {abs(dc[a, a]):.4g} V/V x "
                              f"input span {(amp['v_max'] - amp['v_min']) / abs(amp['gain']):.4g} V = {reach:.4g} m")


def _lag_settings(doc: dict, where: str) -> list:
    """Return [(delay_s or None, lowpass_hz: None to search, 0 for none, or Hz)] per axis."""
    out = []
    for ax in AXES:
        sen = doc["axes"][ax]["sensor"]
        if sen["lowpass_order"] not in (None, 0, SENSOR_LOWPASS_ORDER):
            raise ConfigError(f"{where}: axes.{ax}.sensor.lowpass_order: a stage from a model has a low-pass of "
                              f"order {SENSOR_LOWPASS_ORDER} or none (0); got {sen['lowpass_order']}")
        fc = 0 if sen["lowpass_order"] == 0 else sen["lowpass_hz"]
        out.append((sen["delay_s"], fc))
    return out


def _fill_fit(doc: dict, prov: dict, modes, gains, D, found, amp_found) -> dict:
    """Write the fitted modes, feed-through, sensor and amplifier lags into ``doc``; return the lags per axis."""
    pairs = (("xx", (0, 0)), ("xy", (0, 1)), ("yx", (1, 0)), ("yy", (1, 1)))
    doc["modes"] = [{"name": f"m{i + 1}", "freq_hz": fm, "damping": z,
                     **{f"gain_{ab}": float(gains[i][a, b]) for ab, (a, b) in pairs}}
                    for i, (fm, z) in enumerate(modes)]
    doc["feedthrough"] = {ab: float(D[a, b]) for ab, (a, b) in pairs}
    fitted = {}
    for ax, (delay, fc) in zip(AXES, found):
        fitted[ax] = {"delay_s": float(delay), "lowpass_hz": 1e8 if fc is None else float(fc),
                      "lowpass_order": 0 if fc is None else SENSOR_LOWPASS_ORDER}
        for key, val in fitted[ax].items():
            sen = doc["axes"][ax]["sensor"]
            if sen[key] is None or (key == "lowpass_hz" and fc is None):
                source = DEFAULTS["sensor"][key][1] if sen[key] is None else prov[f"axes.{ax}.sensor.{key}"][1]
                sen[key] = val
                prov[f"axes.{ax}.sensor.{key}"] = (val, source)
    for ax, fa in zip(AXES, amp_found):
        amp = doc["axes"][ax]["amplifier"]
        if amp["lowpass_hz"] is None:
            amp["lowpass_hz"] = math.inf if fa is None else float(fa)
            prov[f"axes.{ax}.amplifier.lowpass_hz"] = (amp["lowpass_hz"], DEFAULTS["amplifier"]["lowpass_hz"][1])
        fitted[ax]["amplifier_lowpass_hz"] = amp["lowpass_hz"]
    return fitted


def stage_from_model(model, settings=None, *, name: str | None = None, measured: dict | None = None):
    """Return a simulatable ``Stage`` built from an identified 2x2 model and settings.

    Parameters
    ----------
    model : str, os.PathLike, dict or control.StateSpace
        The ``nanoscan.lti/1`` model (``nanoscan identify --out model.json``): continuous,
        2x2, u [V] -> v [V], stable. Its ``meta.fmin_hz`` / ``meta.fmax_hz`` give the band
        the fit uses (10 Hz - 10 kHz where absent).
    settings : None, dict or str or os.PathLike, optional
        Converter, actuator, sensor and nonlinear settings (a TOML path or the parsed dict;
        see the module docstring). Every absent key takes its default from ``DEFAULTS``.
    name : str, optional
        How the model is named in the stage's description, provenance and messages (default:
        its path, or "model").
    measured : dict, optional
        Values the measurement itself records, ``{"converters.sample_rate_hz": (value,
        source)}`` (the FRF header's ``fs_hz``): they fill what the settings leave out, and a
        setting that contradicts one is refused (``ConfigError`` naming both).

    Returns
    -------
    Stage
        ``provenance`` maps every setting (``converters.sample_rate_hz``,
        ``axes.x.sensor.delay_s``, ...) to ``{"value", "source"}`` and holds ``fit``: the
        modes kept, the delay found and the worst relative misfit per channel.

    Raises
    ------
    FileNotFoundError
        The model or settings file does not exist.
    FormatError
        The model file is not a valid ``nanoscan.lti/1`` model, or the sample rate it records
        (``meta.fs_hz``, when not null) is outside the stage loader's range
        (``nanoscan.formats.frf_csv.SAMPLE_RATE_RANGE_HZ``).
    ConfigError
        One line: the model is not 2x2, continuous or stable, has no resonance; a setting is
        unknown or out of range (sensor gain of zero included); the travel is beyond what the
        actuator reaches.

    Examples
    --------
    >>> from nanoscan.stage import Stage
    >>> stage = Stage.from_model("model.json", "settings.toml")        # doctest: +SKIP
    >>> stage.provenance["axes.x.sensor.delay_s"]                       # doctest: +SKIP
    {'value': 8.125e-05, 'source': 'fit: ...'}
    """
    sys, read_name, poles = _read_model(model)
    name = read_name if name is None else str(name)
    raw, where = _read_settings(settings)
    doc, prov = _resolve(_check_settings(raw, where), where, measured)
    doc["description"] = doc["description"] or f"built from the identified model {name} (Stage.from_model)"
    meta = getattr(sys, "nanoscan_meta", {}) or {}
    used: list = []
    band = tuple(float(meta_value(meta, k, d, where=name, kind="positive", warn=False, record=used))
                 for k, d in (("fmin_hz", 10.0), ("fmax_hz", 10e3)))
    if used:   # one warning for the band
        warnings.warn("; ".join(used) + " (the band of the paper's 10 Hz-10 kHz measurement)", DefaultUsedWarning,
                      stacklevel=3)
    fs_hz = float(doc["converters"]["sample_rate_hz"])
    modes = _modes_of(poles, band, name)
    f = _grid(band, modes)
    G = _model_frf(sys, f)
    amps = [doc["axes"][ax]["amplifier"]["lowpass_hz"] for ax in AXES]
    gains, D, found, amp_found = _fit(G, f, modes, fs_hz, band, _lag_settings(doc, where), amps)
    fitted = _fill_fit(doc, prov, modes, gains, D, found, amp_found)
    _set_travel(doc, prov, gains, D, where)
    try:
        stage = parse_stage(doc, source=f"model:{name}")
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return _with_provenance(stage, prov, G, f, modes, fitted, name)


def _with_provenance(stage, prov, G, f, modes, lag, name):
    """Return ``stage`` with its provenance record (settings and the fit's figures)."""
    Gs = stage.frf(f)
    err = {ab: float(np.max(np.abs(Gs[:, a, b] - G[:, a, b])) / max(np.max(np.abs(G[:, a, b])), 1e-300))
           for ab, (a, b) in (("xx", (0, 0)), ("xy", (0, 1)), ("yx", (1, 0)), ("yy", (1, 1)))}
    if max(err["xx"], err["yy"]) > FIT_WARN:
        warnings.warn(f"{name}: the stage reproduces the model's direct channels only to "
                      f"{100 * max(err['xx'], err['yy']):.1f} % of their peak (xx {err['xx']:.3g}, yy {err['yy']:.3g}); "
                      f"check the modes kept and the delay", stacklevel=3)
    record = {k: MappingProxyType({"value": v, "source": src}) for k, (v, src) in prov.items()}
    record["fit"] = MappingProxyType({
        "model": name, "band_hz": (float(f[0]), float(f[-1])), "modes_hz": tuple(m[0] for m in modes),
        "damping": tuple(m[1] for m in modes),
        "delay_s": MappingProxyType({ax: lag[ax]["delay_s"] for ax in AXES}),
        "sensor_lowpass_hz": MappingProxyType({ax: lag[ax]["lowpass_hz"] if lag[ax]["lowpass_order"] else None
                                               for ax in AXES}),
        "rel_error": MappingProxyType(err),
        "method": "lightly damped pairs of the model as modes; delay (quarter-sample grid) and sensor low-pass "
                  "searched; modal gains and feed-through by linear least squares relative to each channel",
    })
    return dataclasses.replace(stage, provenance=MappingProxyType(record))


def _stage_from_model_classmethod(cls, model, settings=None, *, name: str | None = None,
                                  measured: dict | None = None) -> Stage:
    """Return a simulatable stage built from an identified 2x2 model plus settings.

    See :func:`nanoscan.stage.from_model.stage_from_model` (parameters, defaults, errors)
    and ``docs/stage-format.md``.

    Parameters
    ----------
    model : str, os.PathLike, dict or control.StateSpace
        ``nanoscan.lti/1`` model.json as ``nanoscan identify`` writes it.
    settings : None, dict, str or os.PathLike, optional
        Converter, actuator and sensor settings (a small TOML file or its dict).
    name : str, optional
        The stage's name (default: taken from the model).
    measured : dict, optional
        Values the measurement itself fixes (e.g. ``{"fs_hz": ...}`` from an FRF header);
        a setting that contradicts one is refused.

    Returns
    -------
    Stage
        With ``provenance`` listing every value's source and the fit's figures.

    Raises
    ------
    ConfigError, FormatError, FileNotFoundError
        One line naming the problem (unstable model, sensor gain 0, unreachable travel, ...).
    """
    return stage_from_model(model, settings, name=name, measured=measured)


# ``Stage.from_model`` (documented API) lives here, above the model it builds, so that
# ``stage/model.py`` does not import this module back; ``nanoscan.stage`` imports this module.
Stage.from_model = classmethod(_stage_from_model_classmethod)
