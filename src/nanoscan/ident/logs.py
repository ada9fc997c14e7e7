"""Time-domain logs for the FRF estimate: the log CSV (t,u_x,u_y,v_x,v_y), see docs/identification.md.

The MATLAB ``.mat`` form of a log is read by :func:`nanoscan.ident.matfiles.read_log_mat`;
:func:`nanoscan.ident.readers.read_log` picks the reader by the file's suffix.
"""
from __future__ import annotations

import csv
import math
import numpy as np

from nanoscan.errors import FormatError
from nanoscan.formats import read_text

#: The columns of a log CSV: time [s], the two inputs [V], the two outputs [V].
LOG_COLUMNS = ("t", "u_x", "u_y", "v_x", "v_y")


def _header(path, lineno: int, cells: list[str]) -> list[int]:
    missing = [c for c in LOG_COLUMNS if c not in cells]
    if missing:
        raise FormatError(f"{path}:{lineno}: missing column {missing[0]!r}; need {','.join(LOG_COLUMNS)}")
    return [cells.index(c) for c in LOG_COLUMNS]


def _row(path, lineno: int, cells: list[str], width: int, idx: list[int]) -> list[float]:
    if len(cells) != width:
        raise FormatError(f"{path}:{lineno}: expected {width} values, got {len(cells)}")
    try:
        vals = [float(cells[k]) for k in idx]
    except ValueError:
        raise FormatError(f"{path}:{lineno}: not a number in columns {','.join(LOG_COLUMNS)}") from None
    if not all(math.isfinite(v) for v in vals):
        raise FormatError(f"{path}:{lineno}: NaN or inf is not allowed")
    return vals


def read_log_csv(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (t, u, v) from a log CSV with columns t,u_x,u_y,v_x,v_y (any order, '#' comments).

    Parameters
    ----------
    path : str or os.PathLike
        The log: UTF-8 CSV (a byte-order mark accepted), a header naming at least the five
        columns, one row per sample.

    Returns
    -------
    t : ndarray, shape (N,)
        Sample times [s].
    u : ndarray, shape (N, 2)
        Inputs u_x, u_y [V].
    v : ndarray, shape (N, 2)
        Outputs v_x, v_y [V].

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    FormatError
        The file cannot be read, a column is missing, a row has the wrong width, a value is
        not a finite number, or there are no data rows (one line naming file and line).
    """
    text = read_text(path, "log file")
    header, idx, rows = None, None, []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        try:
            cells = [c.strip() for c in next(csv.reader([line]))]
        except csv.Error as exc:
            raise FormatError(f"{path}:{lineno}: not a CSV row ({exc})") from None
        if header is None:
            header, idx = cells, _header(path, lineno, cells)
            continue
        rows.append(_row(path, lineno, cells, len(header), idx))
    if header is None or not rows:
        raise FormatError(f"{path}: no data rows (need a header {','.join(LOG_COLUMNS)} and samples)")
    arr = np.array(rows)
    return arr[:, 0], arr[:, 1:3], arr[:, 3:5]
