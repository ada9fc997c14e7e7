"""Gwyddion Simple Field files (``.gsf``): writer and strict reader.

The format (Gwyddion user guide, "Gwyddion Simple Field",
http://gwyddion.net/documentation/user-guide-en/gsf.html):

1. the magic line ``Gwyddion Simple Field 1.0`` ending in a line feed;
2. a text header of ``name = value`` lines (UTF-8, LF-terminated, no NUL); ``XRes`` and
   ``YRes`` (pixels) are mandatory, ``XReal``/``YReal`` (physical size, default 1),
   ``XOffset``/``YOffset``, ``XYUnits``/``ZUnits`` and ``Title`` optional;
3. one to four NUL bytes, so that the data start at a multiple of 4 bytes from the start;
4. ``XRes * YRes`` little-endian IEEE 32-bit floats, row by row (row 0 first, X fastest).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nanoscan.errors import FormatError, InputNotFoundError
from nanoscan.formats import atomic_path

MAGIC = b"Gwyddion Simple Field 1.0\n"
DTYPE = np.dtype("<f4")
_KNOWN = ("XRes", "YRes", "XReal", "YReal", "XOffset", "YOffset", "XYUnits", "ZUnits", "Title")
#: Length units a reader accepts, as metres per unit.
UNIT_M = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "\u00b5m": 1e-6, "nm": 1e-9, "pm": 1e-12}


@dataclass(frozen=True, eq=False)
class GsfField:
    """One GSF channel, lengths in metres.

    Attributes
    ----------
    data : (YRes, XRes) float32 array
        Values in ``z_units`` (row 0 is the first row of the file).
    x_real_m, y_real_m : float
        Physical width and height of the field [m] (``XReal``, ``YReal`` times their unit).
    x_offset_m, y_offset_m : float
        Position of the field's top-left corner [m] (``XOffset``, ``YOffset``).
    z_scale_m : float
        Metres per data unit (1 for ``ZUnits = m``), or NaN when ZUnits is not a length.
    title : str
    extra : dict
        Header fields the specification does not define, as strings.
    """

    data: np.ndarray
    x_real_m: float
    y_real_m: float
    x_offset_m: float = 0.0
    y_offset_m: float = 0.0
    z_scale_m: float = 1.0
    title: str = ""
    extra: dict = field(default_factory=dict)


def padding_bytes(header_length: int) -> int:
    """Return the number of NUL bytes (1 to 4) that end a header of ``header_length`` bytes.

    Parameters
    ----------
    header_length : int
        Bytes of the magic line and the text header.

    Returns
    -------
    int
        4 - header_length mod 4: the data then start at a multiple of 4.
    """
    return 4 - header_length % 4


def _header_value(name: str, value) -> str:
    text = repr(float(value)) if isinstance(value, (float, np.floating)) else str(value)
    if "\n" in text or "\0" in text or "=" in text or "\n" in name or "=" in name:
        raise FormatError(f"GSF header field {name!r} must not contain '=', a newline or NUL; got {text!r}")
    return f"{name} = {text}\n"


def encode_gsf(data, x_real_m: float, y_real_m: float, *, title: str = "", x_offset_m: float = 0.0,
               y_offset_m: float = 0.0, extra: dict | None = None) -> bytes:
    """Return the bytes of a GSF file holding ``data`` (heights in metres).

    Parameters
    ----------
    data : (ny, nx) array
        Heights [m]; stored as little-endian float32, row 0 first.
    x_real_m, y_real_m : float
        Physical width and height of the field [m], > 0.
    title : str
        Channel title (no '=', newline or NUL).
    x_offset_m, y_offset_m : float
        Position of the field's corner [m].
    extra : dict, optional
        Further header fields (written after the standard ones).

    Returns
    -------
    bytes

    Raises
    ------
    FormatError
        Data not 2-D or empty, a size not finite and positive, or a forbidden character.
    """
    a = np.asarray(data, dtype=float)
    if a.ndim != 2 or a.size == 0:
        raise FormatError(f"GSF data must be a non-empty 2-D array; got shape {a.shape}")
    for name, v in (("XReal", x_real_m), ("YReal", y_real_m)):
        if not (math.isfinite(v) and v > 0):
            raise FormatError(f"GSF {name} must be a finite size > 0 m; got {v!r}")
    fields = {"XRes": a.shape[1], "YRes": a.shape[0], "XReal": float(x_real_m), "YReal": float(y_real_m),
              "XOffset": float(x_offset_m), "YOffset": float(y_offset_m), "XYUnits": "m", "ZUnits": "m",
              "Title": title or "nanoscan"}
    fields.update(extra or {})
    header = MAGIC + "".join(_header_value(k, v) for k, v in fields.items()).encode("utf-8")
    return header + b"\0" * padding_bytes(len(header)) + a.astype(DTYPE).tobytes(order="C")


def write_gsf(path, data, x_real_m: float, y_real_m: float, **kwargs) -> Path:
    """Write ``data`` to ``path`` as a GSF file (atomically); return the path.

    Parameters
    ----------
    path : str or Path
    data, x_real_m, y_real_m, **kwargs
        As :func:`encode_gsf`.

    Returns
    -------
    Path
    """
    blob = encode_gsf(data, x_real_m, y_real_m, **kwargs)
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(blob)
    return path


def _parse_header(blob: bytes, where: str) -> tuple[dict, int]:
    """Return ({name: value string}, offset of the data) of a GSF byte string."""
    if not blob.startswith(MAGIC):
        raise FormatError(f"{where}: not a Gwyddion Simple Field file (no 'Gwyddion Simple Field 1.0' line)")
    end = blob.find(b"\0", len(MAGIC))
    if end < 0:
        raise FormatError(f"{where}: the GSF header has no NUL padding (truncated file)")
    fields = {}
    for n, line in enumerate(blob[len(MAGIC):end].split(b"\n"), start=2):
        if not line.strip():
            continue
        text = line.decode("utf-8", errors="replace")
        if "=" not in text:
            raise FormatError(f"{where}: header line {n} must be 'name = value'; got {text!r}")
        name, value = text.split("=", 1)
        fields[name.strip()] = value.strip()
    pad = padding_bytes(end)
    if blob[end:end + pad] != b"\0" * pad:
        raise FormatError(f"{where}: the GSF header must end in {pad} NUL byte(s) (data at a multiple of 4)")
    return fields, end + pad


def _number(fields: dict, name: str, where: str, default=None, kind=float):
    if name not in fields:
        if default is None:
            raise FormatError(f"{where}: the mandatory GSF field {name} is missing")
        return default
    try:
        v = kind(fields[name])
    except ValueError:
        raise FormatError(f"{where}: GSF field {name} must be a {kind.__name__}; got {fields[name]!r}") from None
    if kind is int and v < 1:
        raise FormatError(f"{where}: GSF field {name} must be a positive integer; got {v}")
    return v


def _unit(fields: dict, name: str, where: str, strict: bool) -> float:
    unit = fields.get(name, "m")
    if unit in UNIT_M:
        return UNIT_M[unit]
    if strict:
        raise FormatError(f"{where}: GSF {name} must be a length unit ({', '.join(UNIT_M)}); got {unit!r}")
    return math.nan


def read_gsf(path) -> GsfField:
    """Return the :class:`GsfField` stored in the GSF file at ``path``.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    GsfField
        Sizes converted to metres by ``XYUnits`` (m, mm, um, nm, pm; default m).

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    FormatError
        No magic line, a missing or bad XRes/YRes, wrong padding, or a data size other than
        4 * XRes * YRes bytes.
    """
    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError(f"GSF file not found: {path}")
    blob = path.read_bytes()
    fields, start = _parse_header(blob, str(path))
    nx, ny = _number(fields, "XRes", str(path), kind=int), _number(fields, "YRes", str(path), kind=int)
    size = len(blob) - start
    if size != 4 * nx * ny:
        raise FormatError(f"{path}: GSF data must be 4 * XRes * YRes = {4 * nx * ny} bytes; got {size}")
    xy = _unit(fields, "XYUnits", str(path), strict=True)
    data = np.frombuffer(blob, dtype=DTYPE, offset=start).reshape(ny, nx).copy()
    return GsfField(data=data, x_real_m=_number(fields, "XReal", str(path), 1.0) * xy,
                    y_real_m=_number(fields, "YReal", str(path), 1.0) * xy,
                    x_offset_m=_number(fields, "XOffset", str(path), 0.0) * xy,
                    y_offset_m=_number(fields, "YOffset", str(path), 0.0) * xy,
                    z_scale_m=_unit(fields, "ZUnits", str(path), strict=False), title=fields.get("Title", ""),
                    extra={k: v for k, v in fields.items() if k not in _KNOWN})
