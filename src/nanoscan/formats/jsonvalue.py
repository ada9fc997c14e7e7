"""The one JSON-value converter of nanoscan (numpy values, tuples and non-finite floats)."""
from __future__ import annotations

import math

import numpy as np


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

    Examples
    --------
    >>> jsonable({"a": np.float64(1.5), 2: (np.int64(3), float("inf"))})
    {'a': 1.5, '2': [3, None]}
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
