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

from nanoscan.errors import ConfigError, InputNotFoundError
from nanoscan.formats import AXES
from nanoscan.formats.files import display, read_text, write_text_atomic
from nanoscan.formats.frf_csv import SAMPLE_RATE_RANGE_HZ, SAMPLE_RATE_RANGE_TEXT
from nanoscan.stage.model import Amplifier, Axis, Converters, Creep, Drift, Hysteresis, Mode, Sensor, Stage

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
        "sample_rate_hz": _spec_num(*SAMPLE_RATE_RANGE_HZ),   # the one range of every sample rate (formats)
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
        "lowpass_hz": _spec_num(1, INF, lo_open=False),   # finite values up to 1e9 (checked below) or inf
    },
    "sensor": {
        "gain_m_per_v": _spec_num(0, 1e-2, lo_open=True),
        "lowpass_hz": _spec_num(1, 1e8),
        "lowpass_order": _spec_int(0, 8),
        "delay_s": _spec_num(0, 1e-2),                     # 0 or at least 1e-9 s (checked below)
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
        "freq_hz": _spec_num(1e-3, 1e7),
        "damping": _spec_num(0, 1, lo_open=True, hi_open=True),
        "gain_xx": _spec_num(-1e4, 1e4),
        "gain_xy": _spec_num(-1e4, 1e4),
        "gain_yx": _spec_num(-1e4, 1e4),
        "gain_yy": _spec_num(-1e4, 1e4),
    },
    "feedthrough": {ab: _spec_num(-1e4, 1e4) for ab in ("xx", "xy", "yx", "yy")},
}
_AXIS_TABLES = ("amplifier", "sensor", "hysteresis", "creep", "drift")
_TOP = ("format", "name", "description", "converters", "axes", "modes", "feedthrough")
_PAIRS = (("xx", (0, 0)), ("xy", (0, 1)), ("yx", (1, 0)), ("yy", (1, 1)))
AMP_LOWPASS_MAX_HZ = 1e9    # beyond this a finite amplifier pole is numerically an ideal one: write inf
MIN_DELAY_S = 1e-9          # a shorter nonzero delay makes the Pade blocks overflow: write 0


def _range_text(spec) -> str:
    kind, lo, hi, lo_open, hi_open = spec
    lb = "(" if lo_open else "["
    rb = ")" if hi_open or hi == INF else "]"
    return f"{lb}{lo:g}, {hi:g}{rb}"


def _short(val) -> str:
    """Return repr(val), cut to keep messages one short line."""
    text = repr(val)
    return text if len(text) <= 80 else text[:77] + "..."


def _check_number(name: str, val, spec):
    """Return ``val`` checked against a number/integer ``spec``; ConfigError names the key."""
    kind, lo, hi, lo_open, hi_open = spec
    if kind == _INT:
        if isinstance(val, bool) or not isinstance(val, int):
            raise ConfigError(f"{name}: must be an integer in {_range_text(spec)}; got {_short(val)}")
    else:
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise ConfigError(f"{name}: must be a number in {_range_text(spec)}; got {_short(val)}")
        try:
            val = float(val)
        except OverflowError:  # a TOML integer beyond the float range
            raise ConfigError(f"{name}: must be in {_range_text(spec)}; got {_short(val)}") from None
        if math.isnan(val) or (math.isinf(val) and hi != INF):
            raise ConfigError(f"{name}: must be a finite number in {_range_text(spec)}; got {val!r}")
    if val < lo or val > hi or (lo_open and val == lo) or (hi_open and val == hi):
        raise ConfigError(f"{name}: must be in {_range_text(spec)}; got {_short(val)}")
    return val


def _check_table(table: dict, schema: dict, where: str) -> dict:
    """Return ``table`` validated against ``schema``; raise ConfigError naming the key."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table; got {_short(table)}")
    for key in table:
        if key not in schema:
            raise ConfigError(f"{where}.{_short(key)[1:-1]}: unknown key; allowed keys: {', '.join(schema)}")
    out = {}
    for key, spec in schema.items():
        name = f"{where}.{key}"
        if key not in table:
            raise ConfigError(f"{name}: missing field")
        val = table[key]
        if spec == "string":
            if not isinstance(val, str) or not val:
                raise ConfigError(f"{name}: must be a non-empty string; got {_short(val)}")
        elif spec[0] not in (_NUM, _INT):
            if not isinstance(val, str) or val not in spec:
                raise ConfigError(f"{name}: must be one of {', '.join(repr(c) for c in spec)}; got {_short(val)}")
        else:
            val = _check_number(name, val, spec)
        out[key] = val
    return out


def _parse_axis(t, where: str, conv: Converters) -> Axis:
    """Return the ``Axis`` of table ``axes.<ax>``; ConfigError names the key."""
    if not isinstance(t, dict):
        raise ConfigError(f"{where}: must be a table; got {_short(t)}")
    base = _check_table({k: v for k, v in t.items() if k not in _AXIS_TABLES}, SCHEMA["axis"], where)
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
        raise ConfigError(f"{where}.amplifier.bias_v: must be in [v_min, v_max] = [{amp.v_min:g}, {amp.v_max:g}]; "
                          f"got {amp.bias_v:g}")
    if math.isfinite(amp.lowpass_hz) and amp.lowpass_hz > AMP_LOWPASS_MAX_HZ:
        raise ConfigError(f"{where}.amplifier.lowpass_hz: must be in [1, {AMP_LOWPASS_MAX_HZ:g}] or inf (ideal); "
                          f"got {amp.lowpass_hz:g}")
    creep = Creep(**parts["creep"])
    if not creep.tau_min_s < creep.tau_max_s:
        raise ConfigError(f"{where}.creep.tau_max_s: must exceed tau_min_s = {creep.tau_min_s:g}; got {creep.tau_max_s:g}")
    sen = Sensor(**parts["sensor"])
    if 0 < sen.delay_s < MIN_DELAY_S:
        raise ConfigError(f"{where}.sensor.delay_s: must be 0 or in [{MIN_DELAY_S:g}, 0.01]; got {sen.delay_s:g}")
    return Axis(travel_m=base["travel_m"], amplifier=amp, sensor=sen,
                hysteresis=Hysteresis(**parts["hysteresis"]), creep=creep, drift=Drift(**parts["drift"]))


def _parse_modes(modes_doc, conv: Converters) -> tuple:
    """Return the tuple of ``Mode`` of the ``[[modes]]`` array."""
    if not isinstance(modes_doc, list) or not modes_doc:
        raise ConfigError("modes: must be a non-empty array of [[modes]] tables")
    modes, names = [], set()
    for i, m in enumerate(modes_doc):
        t = _check_table(m, SCHEMA["mode"], f"modes[{i}]")
        mode = Mode(name=t["name"], freq_hz=t["freq_hz"], damping=t["damping"],
                    gain=((t["gain_xx"], t["gain_xy"]), (t["gain_yx"], t["gain_yy"])))
        if mode.name in names:
            raise ConfigError(f"modes[{i}].name: duplicate mode name {_short(mode.name)}")
        names.add(mode.name)
        if mode.freq_hz >= conv.sample_rate_hz * 4:
            raise ConfigError(f"modes[{i}].freq_hz: must be below 4 x sample_rate_hz = {conv.sample_rate_hz * 4:g}; "
                              f"got {mode.freq_hz:g}")
        modes.append(mode)
    for b, ax in enumerate(AXES):
        if not any(m.gain[0][b] != 0 or m.gain[1][b] != 0 for m in modes):
            raise ConfigError(f"modes: no mode is excited by input {ax!r} (all gain_x{ax}, gain_y{ax} are 0); "
                              f"each input needs at least one")
    return tuple(modes)


def _check_top(doc) -> None:
    """Check the top level: keys known, none missing (in file order), format and strings."""
    if not isinstance(doc, dict) or not doc:
        raise ConfigError(f"the stage description is empty; it needs the keys {', '.join(_TOP)} "
                          f"(nanoscan stage dump yong2009 writes a template)")
    for key in doc:
        if key not in _TOP:
            raise ConfigError(f"{_short(key)[1:-1]}: unknown key; allowed top-level keys: {', '.join(sorted(_TOP))}")
    for key in _TOP:
        if key not in doc:
            raise ConfigError(f"{key}: missing field")
    if doc["format"] != FORMAT:
        raise ConfigError(f"format: must be {FORMAT!r}; got {_short(doc['format'])}")
    for key in ("name", "description"):
        if not isinstance(doc[key], str):
            raise ConfigError(f"{key}: must be a string; got {_short(doc[key])}")


def parse_stage(doc: dict, *, source: str = "") -> Stage:
    """Return the ``Stage`` described by a parsed TOML document ``doc``.

    Parameters
    ----------
    doc : dict
        The parsed document (``tomllib.loads``).
    source : str, optional
        Where it came from (a path or ``preset:NAME``), kept in ``Stage.source``.

    Returns
    -------
    Stage

    Raises
    ------
    ConfigError
        One line naming the key, the allowed range and the bad value.
    """
    _check_top(doc)
    conv = Converters(**_check_table(doc["converters"], SCHEMA["converters"], "converters"))
    axes_doc = doc["axes"]
    if not isinstance(axes_doc, dict):
        raise ConfigError(f"axes: must be a table with x and y; got {_short(axes_doc)}")
    for key in axes_doc:
        if key not in AXES:
            raise ConfigError(f"axes.{_short(key)[1:-1]}: unknown axis; allowed: x, y")
    for ax in AXES:
        if ax not in axes_doc:
            raise ConfigError(f"axes.{ax}: missing field")
    axes = {ax: _parse_axis(axes_doc[ax], f"axes.{ax}", conv) for ax in AXES}
    modes = _parse_modes(doc["modes"], conv)
    ft = _check_table(doc["feedthrough"], SCHEMA["feedthrough"], "feedthrough")
    D = ((ft["xx"], ft["xy"]), (ft["yx"], ft["yy"]))
    stage = Stage(name=doc["name"], description=doc["description"], converters=conv, axes=axes,
                  modes=modes, feedthrough=D, source=source)
    dc = stage.dc_gain()
    for a, ax in enumerate(AXES):
        if abs(dc[a, a]) < 1e-9:
            raise ConfigError(f"axis {ax}: the direct DC gain (sum of gain_{ax}{ax} of the modes + feedthrough.{ax}{ax}) "
                              f"is zero; the stage cannot be driven")
    return stage


def presets() -> list[str]:
    """Return the names of the built-in presets (``["yong2009"]``)."""
    base = resources.files("nanoscan.stage") / "presets"
    return sorted(p.name[:-5] for p in base.iterdir() if p.name.endswith(".toml"))


def loads(text: str, *, source: str = "<string>") -> Stage:
    """Return the ``Stage`` described by TOML ``text``.

    Parameters
    ----------
    text : str
        TOML in the ``nanoscan.stage/1`` format (a leading byte-order mark is accepted).
    source : str, optional
        Where the text came from, for messages and ``Stage.source``.

    Returns
    -------
    Stage

    Raises
    ------
    ConfigError
        Not valid TOML, or a field is missing, unknown or out of range (one line naming it).
    """
    try:
        doc = tomllib.loads(text.removeprefix("\ufeff"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{display(source)}: not valid TOML: {display(exc)}") from None
    except RecursionError:
        raise ConfigError(f"{display(source)}: not valid TOML here: nested too deeply") from None
    return parse_stage(doc, source=source)


def load(name_or_path) -> Stage:
    """Return the stage of a built-in preset name or a TOML file.

    Parameters
    ----------
    name_or_path : str or os.PathLike
        A preset name (``"yong2009"``, see :func:`presets`) or the path of a
        ``nanoscan.stage/1`` TOML file (UTF-8; a byte-order mark is accepted).

    Returns
    -------
    Stage
        The validated stage; ``source`` is ``"preset:NAME"`` or the path.

    Raises
    ------
    FileNotFoundError
        Neither a preset nor an existing file.
    FormatError
        The file cannot be read or is not UTF-8 (one line naming it).
    ConfigError
        Not valid TOML, or a field is missing, unknown or out of range (one line naming the file
        and the key).

    Examples
    --------
    >>> stage = load("yong2009")
    >>> stage.fs_hz
    40000.0
    """
    s = str(name_or_path)
    if s in presets():
        text = (resources.files("nanoscan.stage") / "presets" / f"{s}.toml").read_text(encoding="utf-8")
        return loads(text, source=f"preset:{s}")
    path = Path(s)
    if not path.exists():
        raise InputNotFoundError(f"stage {_short(s)}: neither a built-in preset ({', '.join(presets())}) nor an existing file")
    try:
        return loads(read_text(path, "stage file"), source=str(path))
    except ConfigError as exc:    # a bad field: the message names the key; say which file holds it
        shown = display(path)
        if str(exc).startswith(f"{shown}:"):
            raise
        raise type(exc)(f"{shown}: {exc}") from None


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


def _lines(stage: Stage, note) -> list[str]:
    """Return the TOML lines of ``stage``; ``note(table, key, path)`` gives a trailing comment or ''.

    ``table`` is the schema table (``"amplifier"``, ``"mode"``, ``""`` for the top level),
    ``path`` the full key (``"axes.x.amplifier.gain"``, ``"modes[0].freq_hz"``).
    """
    def kv(table, key, val, path):
        c = note(table, key, path)
        return f"{key} = {_fmt(val)}" + (f"  # {c}" if c else "")

    out = [kv("", k, v, k) for k, v in (("format", FORMAT), ("name", stage.name), ("description", stage.description))]
    out += ["", "[converters]"]
    out += [kv("converters", k, getattr(stage.converters, k), f"converters.{k}") for k in SCHEMA["converters"]]
    for ax in AXES:
        axis = stage.axes[ax]
        out += ["", f"[axes.{ax}]", kv("axis", "travel_m", axis.travel_m, f"axes.{ax}.travel_m")]
        for sub in _AXIS_TABLES:
            obj = getattr(axis, sub)
            out += ["", f"[axes.{ax}.{sub}]"] + [kv(sub, k, getattr(obj, k), f"axes.{ax}.{sub}.{k}") for k in SCHEMA[sub]]
    for i, m in enumerate(stage.modes):
        vals = [("name", m.name), ("freq_hz", m.freq_hz), ("damping", m.damping)]
        vals += [(f"gain_{ab}", m.gain[a][b]) for ab, (a, b) in _PAIRS]
        out += ["", "[[modes]]"] + [kv("mode", k, v, f"modes[{i}].{k}") for k, v in vals]
    out += ["", "[feedthrough]"]
    out += [kv("feedthrough", ab, stage.feedthrough[a][b], f"feedthrough.{ab}") for ab, (a, b) in _PAIRS]
    return out


def dumps(stage: Stage) -> str:
    """Return ``stage`` as TOML text that :func:`loads` reads back to an equal stage.

    Parameters
    ----------
    stage : Stage

    Returns
    -------
    str
        Plain TOML (no comments); see :func:`dumps_template` for the commented form.
    """
    return "\n".join(_lines(stage, lambda table, key, path: "")) + "\n"


#: Unit and meaning of every key, as the commented template writes them (docs/stage-format.md).
KEY_DOCS = {
    ("", "format"): "format tag; keep as is",
    ("", "name"): "short name of your stage (reports and file names use it)",
    ("", "description"): "one line describing the stage",
    ("converters", "bits"): "integer 4..32: DAC and ADC resolution [bits]",
    ("converters", "range_v"): "(0, 1000] V: the converters span +-range_v",
    ("converters", "sample_rate_hz"): f"{SAMPLE_RATE_RANGE_TEXT}: controller sample rate",
    ("converters", "computation_delay_samples"): "integer 0..16: samples between ADC read and DAC write",
    ("axis", "travel_m"): "(0, 0.01] m: full travel of the axis",
    ("amplifier", "drive"): '"charge" or "voltage": kind of piezo drive',
    ("amplifier", "gain"): "[-1e4, 1e4] V/V, nonzero: equivalent voltage gain, sign included",
    ("amplifier", "bias_v"): "V, within [v_min, v_max]: actuator bias (u = 0)",
    ("amplifier", "v_min"): "V: lowest actuator voltage",
    ("amplifier", "v_max"): "V, > v_min: highest actuator voltage",
    ("amplifier", "lowpass_hz"): "[1, 1e9] Hz or inf (ideal): first-order small-signal bandwidth",
    ("sensor", "gain_m_per_v"): "(0, 0.01] m/V: sensor static gain (position per sensor volt)",
    ("sensor", "lowpass_hz"): "[1, 1e8] Hz: Butterworth low-pass of the sensor demodulator",
    ("sensor", "lowpass_order"): "integer 0..8: order of that low-pass (0 = none)",
    ("sensor", "delay_s"): "0 or [1e-9, 0.01] s: transport delay of the measurement",
    ("sensor", "noise_m_per_rthz"): "[0, 1e-6] m/rtHz: white noise density; sigma = density x sqrt(fs/2)",
    ("hysteresis", "model"): '"prandtl-ishlinskii": play-operator hysteresis',
    ("hysteresis", "loop_width"): "[0, 0.5]: largest loop width / output span for a full-range cycle",
    ("hysteresis", "operators"): "integer 1..64: number of play operators",
    ("creep", "per_decade"): "[0, 0.1]: growth after a step per decade of time, fraction of the step",
    ("creep", "tau_min_s"): "[1e-5, 1e6] s: creep law starts this long after a step",
    ("creep", "tau_max_s"): "s, > tau_min_s: ... and holds up to this long",
    ("drift", "rate_m_per_s"): "[-1e-6, 1e-6] m/s: linear thermal drift",
    ("drift", "random_m"): "[0, 1e-5] m: sigma of the random (Ornstein-Uhlenbeck) wander",
    ("drift", "tau_s"): "(0, 1e6] s: correlation time of that wander",
    ("mode", "name"): "unique name of the mode",
    ("mode", "freq_hz"): "[1e-3, 4 fs) Hz: natural frequency",
    ("mode", "damping"): "(0, 1): damping ratio",
    ("mode", "gain_xx"): "[-1e4, 1e4] V/V: the mode's share of G_xx = v_x/u_x at DC",
    ("mode", "gain_xy"): "V/V: share of G_xy = v_x/u_y (cross-coupling)",
    ("mode", "gain_yx"): "V/V: share of G_yx = v_y/u_x (cross-coupling)",
    ("mode", "gain_yy"): "V/V: share of G_yy = v_y/u_y at DC",
    ("feedthrough", "xx"): "[-1e4, 1e4] V/V: static residual D_xx (modes above the band)",
    ("feedthrough", "xy"): "V/V: static residual D_xy",
    ("feedthrough", "yx"): "V/V: static residual D_yx",
    ("feedthrough", "yy"): "V/V: static residual D_yy",
}
TEMPLATE_NAME = "my-stage"


def dumps_template(stage: Stage, *, name: str = TEMPLATE_NAME) -> str:
    """Return ``stage`` as a commented TOML template to edit into one's own stage description.

    Every key carries a comment with its unit, allowed range and meaning; the name is the
    placeholder ``name`` (the stage's values stay, so the template loads as it is).

    Parameters
    ----------
    stage : Stage
        Where the values come from (e.g. the ``yong2009`` preset).
    name : str, optional
        The placeholder name (default ``"my-stage"``).

    Returns
    -------
    str
        TOML that :func:`loads` reads back to ``stage`` with ``name`` and a new description.
    """
    origin = stage.source or stage.name
    head = [f"# A nanoscan stage description (nanoscan.stage/1), written from {origin}.",
            "# Replace the values by your stage's; every key is required. Units are SI (m, s, Hz, V).",
            "# The signal chain and how to measure each value: docs/stage-format.md.", ""]
    copy = Stage(name=name, description=f"describe your stage here (values from {stage.name})",
                 converters=stage.converters, axes=dict(stage.axes), modes=stage.modes,
                 feedthrough=stage.feedthrough, source=stage.source)
    return "\n".join(head + _lines(copy, lambda table, key, path: KEY_DOCS.get((table, key), ""))) + "\n"


def dumps_sourced(stage: Stage) -> str:
    """Return ``stage`` as TOML with the source of every value in a comment.

    For a stage built by ``Stage.from_model`` the comments are its ``provenance`` (settings,
    default and where it comes from, or fit); modes and feed-through are marked as fitted.

    Parameters
    ----------
    stage : Stage

    Returns
    -------
    str
        TOML that :func:`loads` reads back to ``stage``.
    """
    prov = stage.provenance
    fit = prov.get("fit", {})

    def note(table, key, path):
        if path in prov:
            return prov[path]["source"]
        if table in ("mode", "feedthrough") and fit:
            return "fit: least squares to the model's response" if key != "name" else ""
        return ""
    head = [f"# A nanoscan stage description (nanoscan.stage/1), built from {stage.source or stage.name}."]
    if fit:
        err = ", ".join(f"{k} {v:.3g}" for k, v in fit.get("rel_error", {}).items())
        head += [f"# Fit: {fit.get('method', '')}.", f"# Worst misfit / channel peak over {fit.get('band_hz')} Hz: {err}."]
    return "\n".join(head + [""] + _lines(stage, note)) + "\n"


def save(stage: Stage, path) -> None:
    """Write ``stage`` to ``path`` as TOML (:func:`dumps`), atomically.

    Raises
    ------
    OutputError
        ``path`` cannot be written (a link, a FIFO, a directory, no permission).
    """
    write_text_atomic(path, dumps(stage))
