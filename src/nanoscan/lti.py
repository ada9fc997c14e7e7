"""The model JSON format ``nanoscan.lti/1``, shared by identification, design and export.

``{"format": "nanoscan.lti/1", "dt": null | seconds, "A": [[...]], "B": ..., "C": ...,
"D": ..., "inputs": [...], "outputs": [...], "meta": {...}}``. ``dt`` null means a
continuous-time model. The loader validates shapes, finiteness and names, and converts
to and from python-control ``StateSpace``.
"""
from __future__ import annotations

import math

import numpy as np

from nanoscan._io import read_json, write_json_atomic
from nanoscan.errors import FormatError

FORMAT = "nanoscan.lti/1"


def _matrix(doc, key, where, rows=None, cols=None) -> np.ndarray:
    if key not in doc:
        raise FormatError(f"{where}.{key}: missing field")
    raw = doc[key]
    if not isinstance(raw, list) or any(not isinstance(r, list) for r in raw):
        raise FormatError(f"{where}.{key}: must be a list of rows (list of lists); got {type(raw).__name__}")
    widths = {len(r) for r in raw}
    if len(widths) > 1:
        raise FormatError(f"{where}.{key}: rows have different lengths {sorted(widths)}")
    try:
        M = np.array(raw, dtype=float).reshape(len(raw), widths.pop() if widths else 0)
    except (TypeError, ValueError):
        raise FormatError(f"{where}.{key}: entries must be numbers") from None
    if rows is not None and M.shape[0] != rows and not (rows == 0 and M.size == 0):
        raise FormatError(f"{where}.{key}: expected {rows} rows; got {M.shape[0]}")
    if cols is not None and M.size and M.shape[1] != cols:
        raise FormatError(f"{where}.{key}: expected {cols} columns; got {M.shape[1]}")
    if not np.all(np.isfinite(M)):
        raise FormatError(f"{where}.{key}: entries must be finite (no NaN or inf)")
    return M


def from_dict(doc: dict, *, where: str = "model"):
    """Return the python-control ``StateSpace`` described by a ``nanoscan.lti/1`` dict.

    The ``meta`` dict is attached as the attribute ``nanoscan_meta``.
    """
    import control as ct

    if not isinstance(doc, dict):
        raise FormatError(f"{where}: must be a JSON object; got {type(doc).__name__}")
    if doc.get("format") != FORMAT:
        raise FormatError(f"{where}.format: must be {FORMAT!r}; got {doc.get('format')!r}")
    allowed = {"format", "dt", "A", "B", "C", "D", "inputs", "outputs", "meta"}
    for key in doc:
        if key not in allowed:
            raise FormatError(f"{where}.{key}: unknown key; allowed: {', '.join(sorted(allowed))}")
    dt = doc.get("dt", None)
    if dt is not None:
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
            raise FormatError(f"{where}.dt: must be null (continuous) or a sample period > 0 s; got {dt!r}")
    for key in ("inputs", "outputs"):
        names = doc.get(key)
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
            raise FormatError(f"{where}.{key}: must be a non-empty list of signal names; got {names!r}")
        if len(set(names)) != len(names):
            raise FormatError(f"{where}.{key}: signal names must be unique; got {names!r}")
    ni, no = len(doc["inputs"]), len(doc["outputs"])
    A = _matrix(doc, "A", where)
    n = A.shape[0]
    if A.size and A.shape[1] != n:
        raise FormatError(f"{where}.A: must be square; got {A.shape[0]}x{A.shape[1]}")
    B = _matrix(doc, "B", where, rows=n, cols=ni)
    C = _matrix(doc, "C", where, rows=no, cols=n)
    D = _matrix(doc, "D", where, rows=no, cols=ni)
    if n == 0:
        A, B, C = np.zeros((0, 0)), np.zeros((0, ni)), np.zeros((no, 0))
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise FormatError(f"{where}.meta: must be an object; got {type(meta).__name__}")
    sys = ct.ss(A, B, C, D, dt if dt is not None else 0, inputs=list(doc["inputs"]), outputs=list(doc["outputs"]))
    sys.nanoscan_meta = dict(meta)
    return sys


def to_dict(sys, *, meta: dict | None = None) -> dict:
    """Return the ``nanoscan.lti/1`` dict of a python-control ``StateSpace`` (or LTI)."""
    import control as ct

    if not isinstance(sys, ct.StateSpace):
        sys = ct.ss(sys)
    dt = sys.dt
    if dt is True:
        raise FormatError("a discrete model needs a numeric sample period (dt=True is unspecified)")
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    for name, M in (("A", A), ("B", B), ("C", C), ("D", D)):
        if not np.all(np.isfinite(M)):
            raise FormatError(f"model.{name}: entries must be finite")
    return {
        "format": FORMAT,
        "dt": None if not dt else float(dt),
        "A": A.tolist(), "B": B.tolist(), "C": C.tolist(), "D": D.tolist(),
        "inputs": list(sys.input_labels), "outputs": list(sys.output_labels),
        "meta": dict(meta if meta is not None else getattr(sys, "nanoscan_meta", {})),
    }


def load(path):
    """Return the ``StateSpace`` stored in the ``nanoscan.lti/1`` JSON file at ``path``."""
    doc = read_json(path, "model file")
    return from_dict(doc, where=str(path))


def save(sys, path, *, meta: dict | None = None) -> None:
    """Write ``sys`` to ``path`` as ``nanoscan.lti/1`` JSON, atomically."""
    write_json_atomic(path, to_dict(sys, meta=meta))
