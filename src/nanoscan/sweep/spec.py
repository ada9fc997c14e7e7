"""Sweep specs (TOML, ``docs/sweeps.md``): what to vary, over which points, and what each point does.

::

    format = "nanoscan.sweep/1"
    name = "mc-yong2009"
    stage = "yong2009"                 # preset name or stage TOML (relative to the spec file)
    controller = "controller.json"     # or a [design] table: designed per distinct settings
    mode = "random"                    # "random" (points drawn) or "grid" (every combination)
    points = 1000                      # random mode: how many
    seed = 1                           # random mode: seed of the draws

    [scan]                             # fixed scan settings (a parameter of the same name overrides)
    rate_hz = 100.0
    lines = 64
    range_m = 10e-6
    seed = 0

    [design]                           # fixed design settings, passed to nanoscan.design.design_stage
    weights = "paper"

    [parameters.f1_scale]              # random: nominal, spread, law; grid: values = [...]
    nominal = 1.0
    spread = 0.1
    law = "uniform"

Parameter names: the stage parameters of ``nanoscan.robust.vary.PARAMETERS``, the scan settings
``rate_hz``, ``lines``, ``range_m``, ``seed``, and design settings ``design.<name>`` with name in
``DESIGN_KEYS``. A parameter with ``values = [...]`` is a choice (grid: every value; random: one
drawn uniformly).
"""
from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nanoscan.errors import ConfigError, InputNotFoundError
from nanoscan.robust.montecarlo import Distribution, parse_distribution
from nanoscan.robust.vary import PARAMETERS

FORMAT = "nanoscan.sweep/1"
SCAN_KEYS = {"rate_hz": 100.0, "lines": 64, "range_m": 10e-6, "seed": 0}    # run_scan's defaults, 64 lines
DESIGN_KEYS = ("weights", "wu", "method", "controller_order", "discretization", "integrator_route", "on")
#: Largest number of points a sweep may have, random or grid.
MAX_POINTS = 10**7
TOP_KEYS = {"format", "name", "stage", "controller", "mode", "points", "seed", "scan", "design", "parameters",
            "batch_size"}


@dataclass(frozen=True)
class Spec:
    """A validated sweep spec; ``doc`` is the canonical dict (paths resolved) that the hash covers."""

    doc: dict
    source: str = ""

    @property
    def hash(self) -> str:
        """SHA-256 (first 16 hex digits) of the canonical JSON of ``doc``."""
        return spec_hash(self.doc)

    @property
    def parameters(self) -> dict:
        return self.doc["parameters"]

    def n_points(self) -> int:
        """Return the number of points of the sweep."""
        if self.doc["mode"] == "random":
            return int(self.doc["points"])
        return math.prod(len(p["values"]) for p in self.parameters.values())


def spec_hash(doc: dict) -> str:
    """Return the first 16 hex digits of the SHA-256 of ``doc`` as sorted-key JSON."""
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def changed_keys(old: dict, new: dict, prefix: str = "") -> list:
    """Return the dotted keys whose values differ between two spec dicts."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += changed_keys(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}")
    return out


def _kind(name: str, where: str) -> str:
    if name in PARAMETERS:
        return "stage"
    if name in SCAN_KEYS:
        return "scan"
    if name.startswith("design.") and name[7:] in DESIGN_KEYS and name != "design.on":
        return "design"
    allowed = ", ".join(list(PARAMETERS) + list(SCAN_KEYS) + [f"design.{k}" for k in DESIGN_KEYS if k != "on"])
    raise ConfigError(f"{where}.{name}: unknown parameter; allowed: {allowed}")


def _parameter(name: str, table, mode: str, where: str) -> dict:
    kind = _kind(name, where)
    if not isinstance(table, dict):
        raise ConfigError(f"{where}.{name}: must be a table (values = [...] or nominal/spread/law); got {table!r}")
    if "values" in table:
        vals = table["values"]
        if set(table) != {"values"} or not isinstance(vals, list) or not vals:
            raise ConfigError(f"{where}.{name}: a choice is exactly 'values = [v1, v2, ...]' (non-empty)")
        for v in vals:
            if isinstance(v, bool) or not isinstance(v, (int, float, str)) or (isinstance(v, float) and not math.isfinite(v)):
                raise ConfigError(f"{where}.{name}.values: entries must be finite numbers or strings; got {v!r}")
        return {"kind": kind, "values": vals}
    if mode == "grid":
        raise ConfigError(f"{where}.{name}: a grid parameter needs 'values = [...]'; got keys {sorted(table)}")
    if kind != "stage":
        raise ConfigError(f"{where}.{name}: only stage parameters take a distribution; use 'values = [...]'")
    d = parse_distribution(name, table, where=where)
    return {"kind": kind, "nominal": d.nominal, "spread": d.spread, "law": d.law}


def _path(value, base: Path, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}: must be a preset name or a path; got {value!r}")
    p = Path(value)
    if not p.is_absolute() and (base / p).exists():
        return str((base / p).resolve())
    return value


def _file_digest(path: str) -> str | None:
    p = Path(path)
    return hashlib.sha256(p.read_bytes()).hexdigest()[:16] if p.is_file() else None


def _check_int(doc, key, lo, hi, default):
    v = doc.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigError(f"{key}: must be an integer in [{lo}, {hi}]; got {v!r}")
    return v


def _tables(doc: dict, base: Path) -> dict:
    """Return the canonical scan, design and controller entries of ``doc``."""
    scan = doc.get("scan", {})
    if not isinstance(scan, dict) or set(scan) - set(SCAN_KEYS):
        bad = sorted(set(scan) - set(SCAN_KEYS)) if isinstance(scan, dict) else [scan]
        raise ConfigError(f"scan.{bad[0]}: unknown key; allowed: {', '.join(SCAN_KEYS)}")
    design = doc.get("design")
    if design is not None and (not isinstance(design, dict) or set(design) - set(DESIGN_KEYS)):
        bad = sorted(set(design) - set(DESIGN_KEYS)) if isinstance(design, dict) else [design]
        raise ConfigError(f"design.{bad[0]}: unknown key; allowed: {', '.join(DESIGN_KEYS)}")
    if design is not None and design.get("on", "nominal") not in ("nominal", "point"):
        raise ConfigError(f"design.on: must be 'nominal' or 'point'; got {design.get('on')!r}")
    ctrl = doc.get("controller")
    if (ctrl is None) == (design is None):
        raise ConfigError("controller: give exactly one of 'controller = \"file.json\"' and a [design] table")
    out = {"scan": {**SCAN_KEYS, **scan}, "design": design, "controller": None, "controller_sha256": None}
    if ctrl is not None:
        out["controller"] = _path(ctrl, base, "controller")
        out["controller_sha256"] = _file_digest(out["controller"])
        if out["controller_sha256"] is None:
            raise ConfigError(f"controller: file not found: {ctrl!r}")
    return out


def parse_spec(doc: dict, *, base=".", source: str = "<dict>") -> Spec:
    """Return the validated :class:`Spec` of a spec dict (paths relative to ``base``).

    Raises
    ------
    ConfigError
        One line naming the key: unknown key or parameter, negative spread, bad mode or count.
    """
    if not isinstance(doc, dict):
        raise ConfigError(f"{source}: a sweep spec is a TOML table")
    if doc.get("format") != FORMAT:
        raise ConfigError(f"format: must be {FORMAT!r}; got {doc.get('format')!r}")
    extra = sorted(set(doc) - TOP_KEYS)
    if extra:
        raise ConfigError(f"{extra[0]}: unknown key; allowed: {', '.join(sorted(TOP_KEYS))}")
    base = Path(base)
    mode = doc.get("mode", "grid")
    if mode not in ("grid", "random"):
        raise ConfigError(f"mode: must be 'grid' or 'random'; got {mode!r}")
    params = doc.get("parameters", {})
    if not isinstance(params, dict):
        raise ConfigError("parameters: must be a table of parameter tables")
    canon = {"format": FORMAT, "name": str(doc.get("name", "")), "mode": mode,
             "stage": _path(doc.get("stage", "yong2009"), base, "stage"),
             "parameters": {k: _parameter(k, v, mode, "parameters") for k, v in params.items()},
             "batch_size": _check_int(doc, "batch_size", 0, 100000, 0)}
    canon["stage_sha256"] = _file_digest(canon["stage"])
    if mode == "random":
        canon["points"] = _check_int(doc, "points", 1, MAX_POINTS, 100)
        canon["seed"] = _check_int(doc, "seed", 0, 2**63 - 1, 0)
    canon.update(_tables(doc, base))
    return Spec(canon, source)


#: Largest raster a point may simulate: lines * fs_hz / rate_hz samples (scan.trajectory's cap).
MAX_SAMPLES = 50_000_000


def _values_of(spec: Spec, key: str) -> list:
    """Return every value ``key`` takes over the sweep: the grid's or choice's values, else the fixed one."""
    par = spec.parameters.get(key)
    if par is not None and "values" in par:
        return list(par["values"])
    if key.startswith("design."):
        design = spec.doc["design"] or {}
        return [design[key[7:]]] if key[7:] in design else []
    return [spec.doc["scan"][key]]


def _number(where: str, v, lo: float, hi: float, *, integer: bool = False, lo_open: bool = True) -> float:
    ok_type = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok_type or not math.isfinite(v) or not (v > lo if lo_open else v >= lo) or v > hi:
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{where}: must be {kind} in {'(' if lo_open else '['}{lo:g}, {hi:g}]; got {v!r}")
    return v


def _check_scan_values(spec: Spec, stage) -> None:
    from nanoscan.scan.raster_scan import stage_scan_range_limit   # imported lazily: scan loads the simulator
    fs_hz = float(stage.fs_hz)
    rates = [_number(f"{_where(spec, 'rate_hz')}", v, 0.0, fs_hz / 10.0) for v in _values_of(spec, "rate_hz")]
    lines = [_number(f"{_where(spec, 'lines')}", v, 1, 65536, integer=True, lo_open=False)
             for v in _values_of(spec, "lines")]
    limit = stage_scan_range_limit(stage)
    for v in _values_of(spec, "range_m"):
        _number(f"{_where(spec, 'range_m')} (the travel of stage {stage.name!r})", v, 0.0, limit)
    for v in _values_of(spec, "seed"):
        _number(_where(spec, "seed"), v, 0, 2**63 - 1, integer=True, lo_open=False)
    n = max(lines) * fs_hz / min(rates)
    if n > MAX_SAMPLES:
        raise ConfigError(f"scan: lines {max(lines)} at rate_hz {min(rates):g} is {n:.3g} samples a point; "
                          f"the limit is {MAX_SAMPLES:.0e}")


def _where(spec: Spec, key: str) -> str:
    if key in spec.parameters:
        return f"parameters.{key}.values"
    return f"design.{key[7:]}" if key.startswith("design.") else f"scan.{key}"


def _check_design_values(spec: Spec) -> None:
    from nanoscan.design.stage_design import METHODS   # imported lazily: design loads python-control
    allowed = {"weights": ("paper", "auto"), "method": METHODS, "discretization": ("tustin", "zoh"),
               "integrator_route": ("shift", "disturbance")}
    for key, choices in allowed.items():
        for v in _values_of(spec, f"design.{key}"):
            if v not in choices:
                raise ConfigError(f"{_where(spec, 'design.' + key)}: must be one of {', '.join(choices)}; got {v!r}")
    for v in _values_of(spec, "design.wu"):
        _number(_where(spec, "design.wu"), v, 0.0, 1e6)
    for v in _values_of(spec, "design.controller_order"):
        _number(_where(spec, "design.controller_order"), v, 1, 200, integer=True, lo_open=False)


def _check_stage_values(spec: Spec) -> None:
    for name, par in spec.parameters.items():
        if par["kind"] != "stage":
            continue
        lo, hi = PARAMETERS[name]["bracket"]
        lo = -1e9 if lo is None else lo
        if "values" in par:
            for v in par["values"]:
                _number(f"parameters.{name}.values", v, lo, hi, lo_open=name != "extra_delay_samples")
            continue
        _number(f"parameters.{name}.nominal", par["nominal"], lo, hi, lo_open=name != "extra_delay_samples")
        if par["law"] == "uniform":
            for edge in (par["nominal"] - par["spread"], par["nominal"] + par["spread"]):
                _number(f"parameters.{name}: nominal +- spread", edge, lo, hi,
                        lo_open=name != "extra_delay_samples")


def check_spec(spec: Spec) -> None:
    """Check a parsed spec whole, before its first point: the files it names and every value it takes.

    The stage and controller files are loaded; every fixed value and every grid or choice value
    of the scan and design settings is checked against the range its command accepts, the stage
    parameters against their brackets (``nanoscan.robust.vary.PARAMETERS``), the grid's size
    against ``MAX_POINTS`` and a point's raster against ``MAX_SAMPLES``.

    Raises
    ------
    ConfigError
        The first problem, in one line naming its key, the allowed range and the bad value.
    """
    from nanoscan.formats import controller_json    # imported lazily: spec parsing stays light
    from nanoscan.stage import load as load_stage   # imported lazily: as above
    if spec.n_points() > MAX_POINTS:
        raise ConfigError(f"parameters: the grid has {spec.n_points():.3g} points; at most {MAX_POINTS:.0e}")
    try:
        stage = load_stage(spec.doc["stage"])
    except (ValueError, OSError) as exc:
        raise ConfigError(f"stage: {' '.join(str(exc).split())}") from None
    if spec.doc["controller"] is not None:
        try:
            controller_json.load(spec.doc["controller"])
        except (ValueError, OSError) as exc:
            raise ConfigError(f"controller: {' '.join(str(exc).split())}") from None
    _check_stage_values(spec)
    _check_scan_values(spec, stage)
    _check_design_values(spec)


def load_spec(path) -> Spec:
    """Return the :class:`Spec` of the TOML file ``path``.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ConfigError
        On invalid TOML or an invalid spec (one line): the spec is checked whole
        (:func:`check_spec`), so a bad value or file is refused before the first point.
    """
    p = Path(path)
    if not p.is_file():
        raise InputNotFoundError(f"sweep spec not found: {path}")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        spec = parse_spec(doc, base=p.parent, source=str(path))
        check_spec(spec)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return spec


def point_values(spec: Spec, index: int) -> dict:
    """Return the parameter values of point ``index`` (grid: row-major over the parameters in order)."""
    params = spec.parameters
    if spec.doc["mode"] == "grid":
        sizes = [len(p["values"]) for p in params.values()]
        idx = np.unravel_index(index, sizes) if sizes else ()
        return {k: p["values"][int(i)] for (k, p), i in zip(params.items(), idx)}
    rng = np.random.default_rng([int(spec.doc["seed"]), int(index)])
    out = {}
    for k, p in params.items():
        if "values" in p:
            out[k] = p["values"][int(rng.integers(len(p["values"])))]
        else:
            out[k] = Distribution(k, p["nominal"], p["spread"], p["law"]).draw(rng)
    return out


def grid_shape(spec: Spec) -> tuple:
    """Return the grid's shape (one entry per parameter), () for a random sweep."""
    if spec.doc["mode"] != "grid":
        return ()
    return tuple(len(p["values"]) for p in spec.parameters.values())


__all__ = ["FORMAT", "MAX_POINTS", "Spec", "changed_keys", "check_spec", "grid_shape", "load_spec", "parse_spec", "point_values", "spec_hash"]
