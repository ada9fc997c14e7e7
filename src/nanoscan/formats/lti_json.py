"""The model JSON format ``nanoscan.lti/1``, shared by identification, design and export.

``{"format": "nanoscan.lti/1", "dt": null | seconds, "A": [[...]], "B": ..., "C": ...,
"D": ..., "inputs": [...], "outputs": [...], "meta": {...}}``. ``dt`` null means a
continuous-time model. The reader validates shapes, number types, finiteness and names,
and converts to and from python-control ``StateSpace``.

python-control is imported inside the converters, not at module level: it takes about
1.2 s to import, and ``nanoscan.formats`` is imported by every command (``stage show``
needs none of it).
"""
from __future__ import annotations

import math
import numbers

import numpy as np

from nanoscan.errors import FormatError
from nanoscan.formats.files import display, read_json, write_json_atomic

FORMAT = "nanoscan.lti/1"
_ALLOWED = frozenset({"format", "dt", "A", "B", "C", "D", "inputs", "outputs", "meta"})


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def finite_number(v) -> bool:
    """True for an int or float (not bool) that is finite as a float."""
    try:
        return _is_number(v) and math.isfinite(v)
    except OverflowError:  # an integer beyond the float range
        return False


def _rows(raw, name: str) -> np.ndarray:
    """Return the list-of-rows ``raw`` as a float matrix; FormatError names the bad entry."""
    if not isinstance(raw, list) or any(not isinstance(r, list) for r in raw):
        raise FormatError(f"{name}: must be a list of rows (list of lists); got {type(raw).__name__}")
    widths = {len(r) for r in raw}
    if len(widths) > 1:
        raise FormatError(f"{name}: rows have different lengths {sorted(widths)}")
    for i, r in enumerate(raw):
        for j, v in enumerate(r):
            if not _is_number(v):
                raise FormatError(f"{name}[{i}][{j}]: entries must be numbers; got {v!r}"[:200])
            try:
                finite = math.isfinite(v)
            except OverflowError:  # a JSON integer beyond the float range
                finite = False
            if not finite:
                raise FormatError(f"{name}[{i}][{j}]: entries must be finite (no NaN or inf); got {v!r}"[:200])
    try:
        return np.array(raw, dtype=float).reshape(len(raw), widths.pop() if widths else 0)
    except OverflowError:  # an integer beyond the float range
        raise FormatError(f"{name}: an entry is beyond the float range (1.8e308)") from None


def _matrix(doc, key, where, rows=None, cols=None) -> np.ndarray:
    if key not in doc:
        raise FormatError(f"{where}.{key}: missing field")
    M = _rows(doc[key], f"{where}.{key}")
    if rows is not None and M.shape[0] != rows and not (rows == 0 and M.size == 0):
        raise FormatError(f"{where}.{key}: expected {rows} rows; got {M.shape[0]}")
    if cols is not None and M.size and M.shape[1] != cols:
        raise FormatError(f"{where}.{key}: expected {cols} columns; got {M.shape[1]}")
    return M


def check_document(doc, where: str, fmt: str, allowed) -> None:
    """Check that ``doc`` is a JSON object with format tag ``fmt`` and only ``allowed`` keys.

    Raises
    ------
    FormatError
        One line naming ``where`` and the key.
    """
    if not isinstance(doc, dict):
        raise FormatError(f"{where}: must be a JSON object; got {type(doc).__name__}")
    if doc.get("format") != fmt:
        raise FormatError(f"{where}.format: must be {fmt!r}; got {doc.get('format')!r}"[:300])
    for key in doc:
        if key not in allowed:
            raise FormatError(f"{where}.{display(key)}: unknown key; allowed: {', '.join(sorted(allowed))}"[:300])


def _check_header(doc, where: str) -> None:
    """Check the object, its format, keys, dt and signal names."""
    check_document(doc, where, FORMAT, _ALLOWED)
    dt_s = doc.get("dt", None)
    if dt_s is not None and (not finite_number(dt_s) or dt_s <= 0):
        raise FormatError(f"{where}.dt: must be null (continuous) or a sample period > 0 s; got {dt_s!r}"[:300])
    for key in ("inputs", "outputs"):
        names = doc.get(key)
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
            raise FormatError(f"{where}.{key}: must be a non-empty list of signal names; got {names!r}"[:300])
        if len(set(names)) != len(names):
            raise FormatError(f"{where}.{key}: signal names must be unique; got {names!r}"[:300])
    if not isinstance(doc.get("meta", {}), dict):
        raise FormatError(f"{where}.meta: must be an object; got {type(doc['meta']).__name__}")


def from_dict(doc: dict, *, where: str = "model"):
    """Return the python-control ``StateSpace`` described by a ``nanoscan.lti/1`` dict.

    Parameters
    ----------
    doc : dict
        The parsed JSON document.
    where : str, optional
        Name of the document in messages (the file path).

    Returns
    -------
    control.StateSpace
        Continuous (``dt`` = 0) or discrete (``dt`` in seconds), with the signal names of
        ``inputs`` / ``outputs``; ``meta`` is attached as the attribute ``nanoscan_meta``.

    Raises
    ------
    FormatError
        One line naming the key (and entry): wrong format tag, an unknown key, a bad ``dt``,
        empty or duplicate signal names, a matrix of the wrong shape, an entry that is not a
        finite number (a string such as ``"1"`` included).
    """
    import control as ct  # lazily: see the module docstring

    _check_header(doc, where)
    ni, no = len(doc["inputs"]), len(doc["outputs"])
    A = _matrix(doc, "A", where)
    n = A.shape[0]
    if A.size and A.shape[1] != n:
        raise FormatError(f"{where}.A: must be square; got {A.shape[0]}x{A.shape[1]}")
    B = _matrix(doc, "B", where, rows=n, cols=ni)
    C = _matrix(doc, "C", where, rows=no, cols=n)
    D = _matrix(doc, "D", where, rows=no, cols=ni)
    if D.size == 0 and ni * no:
        raise FormatError(f"{where}.D: expected {no}x{ni}; got an empty matrix")
    if n == 0:
        A, B, C = np.zeros((0, 0)), np.zeros((0, ni)), np.zeros((no, 0))
    elif B.size == 0 or C.size == 0:
        raise FormatError(f"{where}.{'B' if B.size == 0 else 'C'}: expected a matrix for {n} states; got an empty one")
    dt_s = doc.get("dt", None)
    sys = ct.ss(A, B, C, D, dt_s if dt_s is not None else 0, inputs=list(doc["inputs"]), outputs=list(doc["outputs"]))
    sys.nanoscan_meta = dict(doc.get("meta", {}))
    return sys


#: What a model needs to be written as it is (a python-control ``StateSpace``, ``ident``'s ``StateArrays``).
_STATE_SPACE = ("A", "B", "C", "D", "dt", "input_labels", "output_labels")


def to_dict(sys, *, meta: dict | None = None) -> dict:
    """Return the ``nanoscan.lti/1`` dict of a state-space model (python-control ``StateSpace`` or any
    object with ``A``, ``B``, ``C``, ``D``, ``dt`` and labels; written without importing python-control),
    or of another LTI (converted with ``control.ss``).

    Parameters
    ----------
    sys : control.LTI
        The model; a transfer function is converted with ``control.ss``.
    meta : dict, optional
        The ``meta`` record; default the model's ``nanoscan_meta`` attribute (or empty).

    Returns
    -------
    dict
        JSON-ready document.

    Raises
    ------
    FormatError
        A discrete model without a numeric ``dt``, or a non-finite matrix entry.
    """
    if not all(hasattr(sys, k) for k in _STATE_SPACE):
        import control as ct  # lazily: see the module docstring; only a non-state-space LTI needs it

        sys = ct.ss(sys)
    dt_s = sys.dt
    if dt_s is True:
        raise FormatError("a discrete model needs a numeric sample period (dt=True is unspecified)")
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    for name, M in (("A", A), ("B", B), ("C", C), ("D", D)):
        if not np.all(np.isfinite(M)):
            raise FormatError(f"model.{name}: entries must be finite")
    return {
        "format": FORMAT,
        "dt": None if not dt_s else float(dt_s),
        "A": A.tolist(), "B": B.tolist(), "C": C.tolist(), "D": D.tolist(),
        "inputs": list(sys.input_labels), "outputs": list(sys.output_labels),
        "meta": dict(meta if meta is not None else getattr(sys, "nanoscan_meta", {})),
    }


def load(path):
    """Return the ``StateSpace`` stored in the ``nanoscan.lti/1`` JSON file at ``path``.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    FormatError
        The file cannot be read, is not JSON, or is not a valid model (see :func:`from_dict`).
    """
    doc = read_json(path, "model file")
    return from_dict(doc, where=display(path))


def save(sys, path, *, meta: dict | None = None) -> None:
    """Write ``sys`` to ``path`` as ``nanoscan.lti/1`` JSON, atomically (see :func:`to_dict`)."""
    write_json_atomic(path, to_dict(sys, meta=meta))


__all__ = ["FORMAT", "from_dict", "load", "save", "to_dict"]
