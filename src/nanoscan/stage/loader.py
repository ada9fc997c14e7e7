"""Load, validate and save stage descriptions (TOML, ``docs/stage-format.md``).

Every field is checked at the boundary: an unknown key, a missing field, or a value
out of range raises ``ConfigError`` with one line naming the key, the allowed range
and the bad value.
"""
from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path

from nanoscan.errors import ConfigError
from nanoscan.formats.files import read_text, write_text_atomic
from nanoscan.stage.model import (
    AXES, Amplifier, Axis, Converters, Creep, Drift, Hysteresis, Mode, Sensor, Stage,
)

FORMAT = "nanoscan.stage/1"
INF = math.inf

# (type, lo, hi, lo_open, hi_open) for numbers; a tuple of choices for strings.
_NUM = "number"
_INT = "integer"


def _spec_num(lo, hi, lo_open=False, hi_open=False):
    return (_NUM, lo, hi, lo_open, hi_open)


def _spec_int(lo, hi):
    return (_INT, lo, hi, False, False)


SCHEMA = {
    "converters": {
        "bits": _spec_int(4, 32),
        "range_v": _spec_num(0, 1000, lo_open=True),
        "sample_rate_hz": _spec_num(100, 10e6),
        "computation_delay_samples": _spec_int(0, 16),
    },
    "axis": {
        "travel_m": _spec_num(0, 1e-2, lo_open=True),
    },
    "amplifier": {
        "drive": ("charge", "voltage"),
        "gain": _spec_num(-1e4, 1e4),
        "bias_v": _spec_num(-1e4, 1e4),
        "v_min": _spec_num(-1e4, 1e4),
        "v_max": _spec_num(-1e4, 1e4),
        "lowpass_hz": _spec_num(1, INF, lo_open=False),
    },
    "sensor": {
        "gain_m_per_v": _spec_num(0, 1e-2, lo_open=True),
        "lowpass_hz": _spec_num(1, 1e8),
        "lowpass_order": _spec_int(0, 8),
        "delay_s": _spec_num(0, 1e-2),
        "noise_m_per_rthz": _spec_num(0, 1e-6),
    },
    "hysteresis": {
        "model": ("prandtl-ishlinskii",),
        "loop_width": _spec_num(0, 0.5),
        "operators": _spec_int(1, 64),
    },
    "creep": {
        "per_decade": _spec_num(0, 0.1),
        "tau_min_s": _spec_num(1e-5, 1e6, lo_open=False),
        "tau_max_s": _spec_num(1e-5, 1e7),
    },
    "drift": {
        "rate_m_per_s": _spec_num(-1e-6, 1e-6),
        "random_m": _spec_num(0, 1e-5),
        "tau_s": _spec_num(0, 1e6, lo_open=True),
    },
    "mode": {
        "name": "string",
        "freq_hz": _spec_num(0, 1e7, lo_open=True),
        "damping": _spec_num(0, 1, lo_open=True, hi_open=True),
        "gain_xx": _spec_num(-1e4, 1e4),
        "gain_xy": _spec_num(-1e4, 1e4),
        "gain_yx": _spec_num(-1e4, 1e4),
        "gain_yy": _spec_num(-1e4, 1e4),
    },
    "feedthrough": {ab: _spec_num(-1e4, 1e4) for ab in ("xx", "xy", "yx", "yy")},
}
_AXIS_TABLES = ("amplifier", "sensor", "hysteresis", "creep", "drift")


def _range_text(spec) -> str:
    kind, lo, hi, lo_open, hi_open = spec
    lb = "(" if lo_open else "["
    rb = ")" if hi_open or hi == INF else "]"
    return f"{lb}{lo:g}, {hi:g}{rb}"


def _check_table(table: dict, schema: dict, where: str) -> dict:
    """Return ``table`` validated against ``schema``; raise ConfigError naming the key."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table; got {table!r}")
    for key in table:
        if key not in schema:
            raise ConfigError(f"{where}.{key}: unknown key; allowed keys: {', '.join(schema)}")
    out = {}
    for key, spec in schema.items():
        name = f"{where}.{key}"
        if key not in table:
            raise ConfigError(f"{name}: missing field")
        val = table[key]
        if spec == "string":
            if not isinstance(val, str) or not val:
                raise ConfigError(f"{name}: must be a non-empty string; got {val!r}")
        elif isinstance(spec, tuple) and spec and isinstance(spec[0], str) and spec[0] not in (_NUM, _INT):
            if val not in spec:
                raise ConfigError(f"{name}: must be one of {', '.join(repr(c) for c in spec)}; got {val!r}")
        else:
            kind, lo, hi, lo_open, hi_open = spec
            if kind == _INT:
                if isinstance(val, bool) or not isinstance(val, int):
                    raise ConfigError(f"{name}: must be an integer in {_range_text(spec)}; got {val!r}")
            else:
                if isinstance(val, bool) or not isinstance(val, (int, float)):
                    raise ConfigError(f"{name}: must be a number in {_range_text(spec)}; got {val!r}")
                val = float(val)
                if math.isnan(val) or (math.isinf(val) and hi != INF):
                    raise ConfigError(f"{name}: must be a finite number in {_range_text(spec)}; got {val!r}")
            bad = val < lo or val > hi or (lo_open and val == lo) or (hi_open and val == hi)
            if bad:
                raise ConfigError(f"{name}: must be in {_range_text(spec)}; got {val!r}")
        out[key] = val
    return out


def parse_stage(doc: dict, *, source: str = "") -> Stage:
    """Return the ``Stage`` described by a parsed TOML document ``doc``."""
    top = {"format", "name", "description", "converters", "axes", "modes", "feedthrough"}
    for key in doc:
        if key not in top:
            raise ConfigError(f"{key}: unknown key; allowed top-level keys: {', '.join(sorted(top))}")
    for key in top:
        if key not in doc:
            raise ConfigError(f"{key}: missing field")
    if doc["format"] != FORMAT:
        raise ConfigError(f"format: must be {FORMAT!r}; got {doc['format']!r}")
    for key in ("name", "description"):
        if not isinstance(doc[key], str):
            raise ConfigError(f"{key}: must be a string; got {doc[key]!r}")
    conv = Converters(**_check_table(doc["converters"], SCHEMA["converters"], "converters"))
    axes_doc = doc["axes"]
    if not isinstance(axes_doc, dict):
        raise ConfigError(f"axes: must be a table with x and y; got {axes_doc!r}")
    for key in axes_doc:
        if key not in AXES:
            raise ConfigError(f"axes.{key}: unknown axis; allowed: x, y")
    axes = {}
    for ax in AXES:
        if ax not in axes_doc:
            raise ConfigError(f"axes.{ax}: missing field")
        t = axes_doc[ax]
        where = f"axes.{ax}"
        if not isinstance(t, dict):
            raise ConfigError(f"{where}: must be a table; got {t!r}")
        plain = {k: v for k, v in t.items() if k not in _AXIS_TABLES}
        base = _check_table(plain, SCHEMA["axis"], where)
        parts = {}
        for sub in _AXIS_TABLES:
            if sub not in t:
                raise ConfigError(f"{where}.{sub}: missing field")
            parts[sub] = _check_table(t[sub], SCHEMA[sub], f"{where}.{sub}")
        amp = Amplifier(**parts["amplifier"])
        if amp.gain == 0:
            raise ConfigError(f"{where}.amplifier.gain: must be nonzero; got 0")
        if not amp.v_min < amp.v_max:
            raise ConfigError(f"{where}.amplifier.v_max: must exceed v_min = {amp.v_min:g}; got {amp.v_max:g}")
        if not amp.v_min <= amp.bias_v <= amp.v_max:
            raise ConfigError(f"{where}.amplifier.bias_v: must be in [v_min, v_max] = [{amp.v_min:g}, {amp.v_max:g}]; got {amp.bias_v:g}")
        creep = Creep(**parts["creep"])
        if not creep.tau_min_s < creep.tau_max_s:
            raise ConfigError(f"{where}.creep.tau_max_s: must exceed tau_min_s = {creep.tau_min_s:g}; got {creep.tau_max_s:g}")
        sen = Sensor(**parts["sensor"])
        if sen.lowpass_hz >= conv.sample_rate_hz * 100:
            pass  # a very wide sensor is allowed (it is then close to a wire)
        axes[ax] = Axis(travel_m=base["travel_m"], amplifier=amp, sensor=sen,
                        hysteresis=Hysteresis(**parts["hysteresis"]), creep=creep, drift=Drift(**parts["drift"]))
    modes_doc = doc["modes"]
    if not isinstance(modes_doc, list) or not modes_doc:
        raise ConfigError("modes: must be a non-empty array of [[modes]] tables")
    modes = []
    names = set()
    for i, m in enumerate(modes_doc):
        t = _check_table(m, SCHEMA["mode"], f"modes[{i}]")
        mode = Mode(name=t["name"], freq_hz=t["freq_hz"], damping=t["damping"],
                    gain=((t["gain_xx"], t["gain_xy"]), (t["gain_yx"], t["gain_yy"])))
        if mode.name in names:
            raise ConfigError(f"modes[{i}].name: duplicate mode name {mode.name!r}")
        names.add(mode.name)
        if mode.freq_hz >= conv.sample_rate_hz * 4:
            raise ConfigError(f"modes[{i}].freq_hz: must be below 4 x sample_rate_hz = {conv.sample_rate_hz * 4:g}; got {mode.freq_hz:g}")
        modes.append(mode)
    for b, ax in enumerate(AXES):
        if not any(m.gain[0][b] != 0 or m.gain[1][b] != 0 for m in modes):
            raise ConfigError(f"modes: no mode is excited by input {ax!r} (all gain_x{ax}, gain_y{ax} are 0); each input needs at least one")
    ft = _check_table(doc["feedthrough"], SCHEMA["feedthrough"], "feedthrough")
    D = ((ft["xx"], ft["xy"]), (ft["yx"], ft["yy"]))
    stage = Stage(name=doc["name"], description=doc["description"], converters=conv, axes=axes,
                  modes=tuple(modes), feedthrough=D, source=source)
    dc = stage.dc_gain()
    for a, ax in enumerate(AXES):
        if abs(dc[a, a]) < 1e-9:
            raise ConfigError(f"axis {ax}: the direct DC gain (sum of gain_{ax}{ax} of the modes + feedthrough.{ax}{ax}) is zero; the stage cannot be driven")
    return stage


def presets() -> list[str]:
    """Return the names of the built-in presets."""
    base = resources.files("nanoscan.stage") / "presets"
    return sorted(p.name[:-5] for p in base.iterdir() if p.name.endswith(".toml"))


def loads(text: str, *, source: str = "<string>") -> Stage:
    """Return the ``Stage`` described by TOML ``text``."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    return parse_stage(doc, source=source)


def load(name_or_path) -> Stage:
    """Return the stage of a built-in preset name (``"yong2009"``) or a TOML file path."""
    s = str(name_or_path)
    if s in presets():
        text = (resources.files("nanoscan.stage") / "presets" / f"{s}.toml").read_text(encoding="utf-8")
        return loads(text, source=f"preset:{s}")
    path = Path(s)
    if not path.exists():
        raise FileNotFoundError(f"stage {s!r}: neither a built-in preset ({', '.join(presets())}) nor an existing file")
    return loads(path.read_text(encoding="utf-8"), source=str(path))


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, int):
        return str(v)
    if v == INF:
        return "inf"
    return repr(float(v))


def dumps(stage: Stage) -> str:
    """Return ``stage`` as TOML text that ``loads`` reads back to an equal stage."""
    lines = [f"format = {_fmt(FORMAT)}", f"name = {_fmt(stage.name)}", f"description = {_fmt(stage.description)}", ""]
    lines.append("[converters]")
    for k in SCHEMA["converters"]:
        lines.append(f"{k} = {_fmt(getattr(stage.converters, k))}")
    for ax in AXES:
        axis = stage.axes[ax]
        lines += ["", f"[axes.{ax}]", f"travel_m = {_fmt(axis.travel_m)}"]
        for sub in _AXIS_TABLES:
            obj = getattr(axis, sub)
            lines += ["", f"[axes.{ax}.{sub}]"]
            for k in SCHEMA[sub]:
                lines.append(f"{k} = {_fmt(getattr(obj, k))}")
    for m in stage.modes:
        lines += ["", "[[modes]]", f"name = {_fmt(m.name)}", f"freq_hz = {_fmt(m.freq_hz)}",
                  f"damping = {_fmt(m.damping)}"]
        for ab, (a, b) in (("xx", (0, 0)), ("xy", (0, 1)), ("yx", (1, 0)), ("yy", (1, 1))):
            lines.append(f"gain_{ab} = {_fmt(m.gain[a][b])}")
    lines += ["", "[feedthrough]"]
    for ab, (a, b) in (("xx", (0, 0)), ("xy", (0, 1)), ("yx", (1, 0)), ("yy", (1, 1))):
        lines.append(f"{ab} = {_fmt(stage.feedthrough[a][b])}")
    return "\n".join(lines) + "\n"


def save(stage: Stage, path) -> None:
    """Write ``stage`` to ``path`` as TOML, atomically."""
    write_text_atomic(path, dumps(stage))
