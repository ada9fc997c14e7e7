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

from nanoscan.errors import ArgumentError, FormatError
from nanoscan.formats import lti_json
from nanoscan.formats.files import display, read_json, write_json_atomic
from nanoscan.formats.lti_json import check_document, finite_number

FORMAT = "nanoscan.controller/1"
_ALLOWED = frozenset({"format", "fs_hz", "x", "y", "xy", "meta"})


def _check_part(name: str, K, fs_hz: float) -> None:
    """Check one controller part: its size, discrete sample period and finiteness."""
    shape = (2, 2) if name == "xy" else (1, 1)
    if (K.noutputs, K.ninputs) != shape:
        raise FormatError(f"controller {name!r} must be {shape[0]}x{shape[1]}; got {K.noutputs}x{K.ninputs}")
    if not K.dt or K.dt is True:
        raise FormatError(f"controller {name!r} must be discrete time with dt = 1/fs_hz = {1 / fs_hz:g} s; "
                          f"got a continuous-time model")
    if not math.isclose(float(K.dt), 1.0 / fs_hz, rel_tol=1e-9):
        raise FormatError(f"controller {name!r} has dt = {float(K.dt):g} s but fs_hz = {fs_hz:g} needs dt = {1 / fs_hz:g} s")
    for mname in ("A", "B", "C", "D"):
        if not np.all(np.isfinite(getattr(K, mname))):
            raise FormatError(f"controller {name!r}: {mname} has a non-finite coefficient")


@dataclass(frozen=True)
class Controller:
    """A discrete controller: per-axis SISO (``x``, ``y``) or one 2x2 (``xy``); nanoscan's one controller type.

    ``design_stage`` returns it (``DesignResult.controller``), ``nanoscan design`` writes it
    (``nanoscan.controller/1``), and scan, sim, noise, robust and export read it.
    :meth:`to_control` gives the python-control ``StateSpace`` (2x2, or one axis).

    Parameters
    ----------
    fs_hz : float
        Sample rate [Hz]; every part has ``dt = 1 / fs_hz``.
    x, y : control.StateSpace, optional
        Per-axis SISO controllers e [V] -> u [V].
    xy : control.StateSpace, optional
        One 2x2 controller (inputs e_x, e_y; outputs u_x, u_y), instead of ``x`` and ``y``.
    meta : dict, optional
        The design record.

    Raises
    ------
    FormatError
        A bad sample rate, neither or both of the two forms, a part of the wrong size, not
        discrete at ``1 / fs_hz``, or with non-finite coefficients.
    """

    fs_hz: float
    x: object = None     # control.StateSpace, SISO, dt = 1/fs_hz
    y: object = None
    xy: object = None    # control.StateSpace, 2x2, dt = 1/fs_hz
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if not (finite_number(self.fs_hz) and self.fs_hz > 0):
            raise FormatError(f"fs_hz must be a sample rate > 0 Hz; got {self.fs_hz!r}")
        per_axis = self.x is not None or self.y is not None
        if per_axis == (self.xy is not None):
            raise FormatError("a controller has either both 'x' and 'y' (per-axis SISO) or one 'xy' (2x2)")
        if per_axis and (self.x is None or self.y is None):
            raise FormatError("a per-axis controller needs both 'x' and 'y'")
        for name in ("x", "y", "xy"):
            if getattr(self, name) is not None:
                _check_part(name, getattr(self, name), self.fs_hz)

    @property
    def is_mimo(self) -> bool:
        """True for one 2x2 controller, False for per-axis SISO controllers."""
        return self.xy is not None

    def to_control(self, axis: str | None = None):
        """Return the controller as a discrete python-control ``StateSpace`` (``dt = 1 / fs_hz`` [s]).

        Parameters
        ----------
        axis : {None, "x", "y"}
            None: the 2x2 controller, inputs (e_x, e_y) [V], outputs (u_x, u_y) [V] (block
            diagonal for a per-axis controller). "x" or "y": that axis's SISO part e [V] -> u [V]
            (per-axis controllers only).

        Returns
        -------
        control.StateSpace
            A new object; changing it leaves this controller as it is.

        Raises
        ------
        ValueError
            ``axis`` is not None, "x" or "y", or names an axis of a 2x2 controller.

        Examples
        --------
        >>> K = nanoscan.formats.controller_json.load("controller.json")          # doctest: +SKIP
        >>> control.bode_plot(K.to_control("x"))                      # doctest: +SKIP
        """
        import control as ct  # lazily: python-control takes about a second to import

        if axis is not None:
            if axis not in ("x", "y"):
                raise ArgumentError(f"axis must be None, 'x' or 'y'; got {axis!r}")
            if self.is_mimo:
                raise ArgumentError(f"axis {axis!r}: a 2x2 controller has no per-axis part; call to_control() for it")
            part = getattr(self, axis)
            return ct.ss(part.A, part.B, part.C, part.D, 1.0 / self.fs_hz)
        if self.is_mimo:
            return ct.ss(self.xy.A, self.xy.B, self.xy.C, self.xy.D, 1.0 / self.fs_hz)
        parts = [np.asarray(getattr(getattr(self, ax), m), dtype=float) for ax in ("x", "y") for m in "ABCD"]
        Ax, Bx, Cx, Dx, Ay, By, Cy, Dy = parts
        nx, ny = Ax.shape[0], Ay.shape[0]
        A = np.block([[Ax, np.zeros((nx, ny))], [np.zeros((ny, nx)), Ay]])
        B = np.block([[Bx, np.zeros((nx, 1))], [np.zeros((ny, 1)), By]])
        C = np.block([[Cx, np.zeros((1, ny))], [np.zeros((1, nx)), Cy]])
        D = np.block([[Dx, np.zeros((1, 1))], [np.zeros((1, 1)), Dy]])
        return ct.ss(A, B.reshape(nx + ny, 2), C.reshape(2, nx + ny), D, 1.0 / self.fs_hz,
                     inputs=["e_x", "e_y"], outputs=["u_x", "u_y"])


def to_dict(ctrl: Controller) -> dict:
    """Return the ``nanoscan.controller/1`` dict of ``ctrl`` (JSON-ready)."""
    doc = {"format": FORMAT, "fs_hz": float(ctrl.fs_hz)}
    if ctrl.is_mimo:
        doc["xy"] = lti_json.to_dict(ctrl.xy)
    else:
        doc["x"] = lti_json.to_dict(ctrl.x)
        doc["y"] = lti_json.to_dict(ctrl.y)
    doc["meta"] = ctrl.meta
    return doc


def from_dict(doc: dict, *, where: str = "controller") -> Controller:
    """Return the ``Controller`` described by a ``nanoscan.controller/1`` dict.

    Parameters
    ----------
    doc : dict
        The parsed JSON document.
    where : str, optional
        Name of the document in messages (the file path).

    Returns
    -------
    Controller

    Raises
    ------
    FormatError
        One line naming the key: wrong format tag, an unknown key, ``fs_hz`` not a number
        > 0, a part that is not a valid ``nanoscan.lti/1`` model or does not fit the rate.
    """
    check_document(doc, where, FORMAT, _ALLOWED)
    fs_hz = doc.get("fs_hz")
    if not finite_number(fs_hz) or fs_hz <= 0:
        raise FormatError(f"{where}.fs_hz: must be a number > 0; got {fs_hz!r}"[:300])
    parts = {k: lti_json.from_dict(doc[k], where=f"{where}.{k}") for k in ("x", "y", "xy") if k in doc}
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise FormatError(f"{where}.meta: must be an object; got {type(meta).__name__}")
    try:
        return Controller(fs_hz=float(fs_hz), meta=meta, **parts)
    except FormatError as exc:
        raise FormatError(f"{where}: {exc}") from None


def load(path) -> Controller:
    """Return the controller stored at ``path``.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    FormatError
        The file cannot be read, is not JSON, or is not a valid controller.
    """
    doc = read_json(path, "controller file")
    return from_dict(doc, where=display(path))


def save(ctrl: Controller, path) -> None:
    """Write ``ctrl`` to ``path`` as ``nanoscan.controller/1`` JSON, atomically."""
    write_json_atomic(path, to_dict(ctrl))


__all__ = ["FORMAT", "Controller", "from_dict", "load", "save", "to_dict"]
