"""The controller file ``nanoscan.controller/1`` (written by design, read by sim, scan, export).

``{"format": "nanoscan.controller/1", "fs_hz": 40000, "x": LTI, "y": LTI, "meta": {...}}``
with one discrete SISO ``nanoscan.lti/1`` controller per axis (input e = r/sensor_gain - v
in volts, output u in volts, ``dt = 1/fs``), or ``"xy": LTI`` for a 2x2 design (inputs
e_x, e_y; outputs u_x, u_y). The design record lives in ``meta``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nanoscan import lti
from nanoscan._io import read_json, write_json_atomic
from nanoscan.errors import FormatError

FORMAT = "nanoscan.controller/1"


@dataclass(frozen=True)
class Controller:
    """A discrete controller: per-axis SISO (``x``, ``y``) or one 2x2 (``xy``)."""

    fs_hz: float
    x: object = None     # control.StateSpace, SISO, dt = 1/fs_hz
    y: object = None
    xy: object = None    # control.StateSpace, 2x2, dt = 1/fs_hz
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if not (isinstance(self.fs_hz, (int, float)) and math.isfinite(self.fs_hz) and self.fs_hz > 0):
            raise FormatError(f"fs_hz must be a sample rate > 0 Hz; got {self.fs_hz!r}")
        per_axis = self.x is not None or self.y is not None
        if per_axis == (self.xy is not None):
            raise FormatError("a controller has either both 'x' and 'y' (per-axis SISO) or one 'xy' (2x2)")
        if per_axis and (self.x is None or self.y is None):
            raise FormatError("a per-axis controller needs both 'x' and 'y'")
        for name in ("x", "y", "xy"):
            K = getattr(self, name)
            if K is None:
                continue
            shape = (2, 2) if name == "xy" else (1, 1)
            if (K.noutputs, K.ninputs) != shape:
                raise FormatError(f"controller {name!r} must be {shape[0]}x{shape[1]}; got {K.noutputs}x{K.ninputs}")
            if not K.dt or K.dt is True:
                raise FormatError(f"controller {name!r} must be discrete time with dt = 1/fs_hz = {1 / self.fs_hz:g} s; got a continuous-time model")
            if not math.isclose(float(K.dt), 1.0 / self.fs_hz, rel_tol=1e-9):
                raise FormatError(f"controller {name!r} has dt = {float(K.dt):g} s but fs_hz = {self.fs_hz:g} needs dt = {1 / self.fs_hz:g} s")
            for mname in ("A", "B", "C", "D"):
                if not np.all(np.isfinite(getattr(K, mname))):
                    raise FormatError(f"controller {name!r}: {mname} has a non-finite coefficient")

    @property
    def is_mimo(self) -> bool:
        """True for one 2x2 controller, False for per-axis SISO controllers."""
        return self.xy is not None


def to_dict(ctrl: Controller) -> dict:
    """Return the ``nanoscan.controller/1`` dict of ``ctrl``."""
    doc = {"format": FORMAT, "fs_hz": float(ctrl.fs_hz)}
    if ctrl.is_mimo:
        doc["xy"] = lti.to_dict(ctrl.xy)
    else:
        doc["x"] = lti.to_dict(ctrl.x)
        doc["y"] = lti.to_dict(ctrl.y)
    doc["meta"] = ctrl.meta
    return doc


def from_dict(doc: dict, *, where: str = "controller") -> Controller:
    """Return the ``Controller`` described by a ``nanoscan.controller/1`` dict."""
    if not isinstance(doc, dict):
        raise FormatError(f"{where}: must be a JSON object")
    if doc.get("format") != FORMAT:
        raise FormatError(f"{where}.format: must be {FORMAT!r}; got {doc.get('format')!r}")
    allowed = {"format", "fs_hz", "x", "y", "xy", "meta"}
    for key in doc:
        if key not in allowed:
            raise FormatError(f"{where}.{key}: unknown key; allowed: {', '.join(sorted(allowed))}")
    fs = doc.get("fs_hz")
    if isinstance(fs, bool) or not isinstance(fs, (int, float)):
        raise FormatError(f"{where}.fs_hz: must be a number > 0; got {fs!r}")
    parts = {k: lti.from_dict(doc[k], where=f"{where}.{k}") for k in ("x", "y", "xy") if k in doc}
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise FormatError(f"{where}.meta: must be an object")
    return Controller(fs_hz=float(fs), meta=meta, **parts)


def load(path) -> Controller:
    """Return the controller stored at ``path``."""
    doc = read_json(path, "controller file")
    return from_dict(doc, where=str(path))


def save(ctrl: Controller, path) -> None:
    """Write ``ctrl`` to ``path`` atomically."""
    write_json_atomic(path, to_dict(ctrl))
