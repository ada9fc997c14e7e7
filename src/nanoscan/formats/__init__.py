"""Shared formats and helpers: the bottom layer every other part of nanoscan imports.

Nothing here imports another nanoscan package (only ``nanoscan.errors``). The file formats
(FRF CSV, ``nanoscan.lti/1``, ``nanoscan.controller/1``), the atomic file writers and the
JSON-value converter live here in one place.
"""
from __future__ import annotations

import math

import numpy as np

#: The two axes of an XY stage, in the order of every 2-vector and 2x2 matrix of nanoscan.
AXES = ("x", "y")


def jsonable(obj):
    """Return ``obj`` with numpy scalars/arrays and tuples turned into plain JSON values.

    Dict keys become strings; non-finite floats become ``None`` (JSON has no NaN or
    Infinity, and strict readers refuse them).

    Parameters
    ----------
    obj : object
        A dict, list, tuple, numpy array or scalar, or a plain value.

    Returns
    -------
    object
        The same structure built of dict, list, str, int, float, bool and None only.
    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


__all__ = ["AXES", "jsonable"]
