"""The 2x2 FRF data object and its CSV format (``docs/frf-format.md``).

Format: a header row; first column ``freq_hz``; for each channel ab in xx, xy, yx, yy
(G_ab = v_a / u_b) either ``G_ab_re,G_ab_im`` or ``G_ab_db,G_ab_deg``; optional ``coh_ab``
(all four or none); lines starting with ``#`` are comments. UTF-8, a byte-order mark
accepted.
"""
from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nanoscan.errors import ArgumentError, FormatError
from nanoscan.formats.files import atomic_path, display, read_text

#: Channel names in matrix order: G[:, a, b] = v_a / u_b.
CHANNELS = ("xx", "xy", "yx", "yy")
#: (a, b) matrix index of each channel.
INDEX = {"xx": (0, 0), "xy": (0, 1), "yx": (1, 0), "yy": (1, 1)}
_KNOWN = frozenset({"freq_hz"} | {f"{p}_{ab}{q}" for ab in CHANNELS
                                  for p, q in (("G", "_re"), ("G", "_im"), ("G", "_db"), ("G", "_deg"), ("coh", ""))})


@dataclass(frozen=True)
class FRF:
    """A 2x2 frequency response: ``G[k, a, b] = v_a / u_b`` at ``freq_hz[k]``.

    Parameters
    ----------
    freq_hz : array_like, shape (n,)
        Frequencies [Hz], > 0 and strictly increasing.
    G : array_like, shape (n, 2, 2)
        Complex response [V/V] (output volts per input volt), finite.
    coherence : array_like, shape (n, 2, 2), optional
        Coherence in [0, 1] of each channel (ordinary coherence for one-at-a-time
        excitation, multiple coherence of output a in both columns for simultaneous
        excitation), or None.
    meta : dict, optional
        Free-form record (``source``, ``comments``).

    Raises
    ------
    FormatError
        A shape, finiteness, ordering or range check fails (one line naming it).
    """

    freq_hz: np.ndarray
    G: np.ndarray
    coherence: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        f = np.asarray(self.freq_hz, dtype=float)
        G = np.asarray(self.G, dtype=complex)
        if f.ndim != 1 or f.size < 1:
            raise FormatError(f"freq_hz must be a 1-D array with at least one point; got shape {f.shape}")
        if G.shape != (f.size, 2, 2):
            raise FormatError(f"G must have shape ({f.size}, 2, 2); got {G.shape}")
        if not np.all(np.isfinite(f)) or not np.all(np.isfinite(G)):
            raise FormatError("freq_hz and G must be finite (no NaN or inf)")
        if f.size > 1 and np.any(np.diff(f) <= 0):
            k = int(np.argmax(np.diff(f) <= 0)) + 1
            raise FormatError(f"freq_hz must be strictly increasing; point {k} is {f[k]} after {f[k - 1]}")
        if f[0] <= 0:
            raise FormatError(f"freq_hz must be > 0; got {f[0]}")
        object.__setattr__(self, "freq_hz", f)
        object.__setattr__(self, "G", G)
        if self.coherence is not None:
            c = np.asarray(self.coherence, dtype=float)
            if c.shape != G.shape:
                raise FormatError(f"coherence must have shape {G.shape}; got {c.shape}")
            if not np.all(np.isfinite(c)):
                raise FormatError("coherence must be finite (no NaN or inf)")
            if np.any(c < -1e-9) or np.any(c > 1 + 1e-9):
                raise FormatError(f"coherence must lie in [0, 1]; got values in [{c.min():.3g}, {c.max():.3g}]")
            object.__setattr__(self, "coherence", np.clip(c, 0.0, 1.0))

    def channel(self, ab: str) -> np.ndarray:
        """Return the complex response of channel ``ab``.

        Parameters
        ----------
        ab : {"xx", "xy", "yx", "yy"}
            Output a, input b.

        Returns
        -------
        numpy.ndarray, shape (n,)
            ``G[:, a, b]`` [V/V].

        Raises
        ------
        ValueError
            ``ab`` is not a channel name.
        """
        if ab not in INDEX:
            raise ArgumentError(f"channel must be one of {CHANNELS}; got {ab!r}")
        a, b = INDEX[ab]
        return self.G[:, a, b]


def _columns(frf: FRF, form: str) -> tuple[list[str], np.ndarray]:
    """Return (header, data matrix) of ``frf`` in ``form``."""
    header = ["freq_hz"]
    cols = [frf.freq_hz]
    for ab in CHANNELS:
        g = frf.channel(ab)
        if form == "reim":
            header += [f"G_{ab}_re", f"G_{ab}_im"]
            cols += [g.real, g.imag]
        else:
            header += [f"G_{ab}_db", f"G_{ab}_deg"]
            with np.errstate(divide="ignore"):
                cols += [20 * np.log10(np.abs(g)), np.degrees(np.unwrap(np.angle(g)))]
    if frf.coherence is not None:
        header += [f"coh_{ab}" for ab in CHANNELS]
        cols += [frf.coherence[:, a, b] for a, b in (INDEX[ab] for ab in CHANNELS)]
    return header, np.column_stack(cols)


def write_frf_csv(path, frf: FRF, *, form: str = "reim", comments: list[str] | None = None) -> None:
    """Write ``frf`` to ``path`` in the FRF CSV format, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file (replaced atomically; see :func:`nanoscan.formats.files.atomic_path`).
    frf : FRF
        The response to write.
    form : {"reim", "dbdeg"}, optional
        ``G_ab_re,G_ab_im`` (exact, the default) or ``G_ab_db,G_ab_deg`` (magnitude in dB,
        unwrapped phase in degrees).
    comments : list of str, optional
        Lines written as ``# ...`` comments after the format line.

    Raises
    ------
    ValueError
        ``form`` is not one of the two.
    FormatError
        ``form="dbdeg"`` and a channel is exactly zero somewhere (no dB value).
    OutputError
        ``path`` cannot be written.

    Examples
    --------
    >>> frf = FRF(freq_hz=[10.0, 20.0], G=np.ones((2, 2, 2)))
    >>> write_frf_csv("/tmp/f.csv", frf)                       # doctest: +SKIP
    """
    if form not in ("reim", "dbdeg"):
        raise ArgumentError(f"form must be 'reim' or 'dbdeg'; got {form!r}")
    header, data = _columns(frf, form)
    if form == "dbdeg" and not np.all(np.isfinite(data)):
        raise FormatError("a channel is exactly zero somewhere; write it with form='reim'")
    buf = io.StringIO()
    buf.write("# nanoscan FRF, G_ab = v_a / u_b (docs/frf-format.md)\n")
    for line in comments or []:
        buf.write(f"# {line}\n")
    buf.write(",".join(header) + "\n")
    for row in data:
        buf.write(",".join(repr(float(v)) for v in row) + "\n")
    with atomic_path(path) as tmp:
        Path(tmp).write_text(buf.getvalue(), encoding="utf-8")


def _parse_row(path, lineno: int, cells: list[str], header: list[str]) -> list[float]:
    """Return the numbers of one data row; FormatError names the line and the column."""
    if len(cells) != len(header):
        raise FormatError(f"{path}:{lineno}: expected {len(header)} values, got {len(cells)}")
    vals = []
    for name, c in zip(header, cells):
        try:
            v = float(c)
        except ValueError:
            raise FormatError(f"{path}:{lineno}: not a number: {c!r} (column {display(name)})") from None
        if not math.isfinite(v):
            raise FormatError(f"{path}:{lineno}: NaN or inf is not allowed (column {display(name)}: {c!r})")
        vals.append(v)
    return vals


def _read_table(path: Path):
    """Return (header, header_line, rows, line numbers, comments) of the CSV text at ``path``."""
    text = read_text(path, "FRF file")
    path = display(path)
    if "\x00" in text:
        raise FormatError(f"{path}: contains NUL bytes; not a text CSV file")
    header, header_line, rows, linenos, comments = None, 0, [], [], []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            comments.append((lineno, line[1:].strip()))
            continue
        try:
            cells = [c.strip() for c in next(csv.reader([line]))]
        except csv.Error as exc:
            raise FormatError(f"{path}:{lineno}: not a CSV row ({exc})") from None
        if header is None:
            header, header_line = cells, lineno
            continue
        rows.append(_parse_row(path, lineno, cells, header))
        linenos.append(lineno)
    if header is None:
        raise FormatError(f"{path}: no header row")
    if not rows:
        raise FormatError(f"{path}: no data rows after the header (line {header_line})")
    return header, header_line, np.array(rows, dtype=float), np.array(linenos), comments


#: The sample rates [Hz] nanoscan accepts wherever one is given: a stage's ``converters.sample_rate_hz``
#: (the stage loader's range, ``nanoscan.stage.loader.SCHEMA``), a model's ``meta.fs_hz``, an FRF's
#: ``# fs_hz:`` header or ``.mat`` variable, ``identify --fs-hz``. The one place of the range.
SAMPLE_RATE_RANGE_HZ = (100.0, 10e6)


def _num_text(x: float) -> str:
    """Return ``x`` as ``%g`` with the exponent written plainly: 100, 1e7, 2.5e-6."""
    text = f"{x:g}"
    mant, _, exp = text.partition("e")
    return f"{mant}e{int(exp)}" if exp else text


#: The range as messages and documents write it: ``[100, 1e7] Hz``.
SAMPLE_RATE_RANGE_TEXT = f"[{_num_text(SAMPLE_RATE_RANGE_HZ[0])}, {_num_text(SAMPLE_RATE_RANGE_HZ[1])}] Hz"


def is_sample_rate(value) -> bool:
    """Return whether ``value`` is a sample rate nanoscan accepts: a real number (not a bool) in
    :data:`SAMPLE_RATE_RANGE_HZ` (NaN and infinities are not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        v = float(value)
    except OverflowError:      # an integer beyond the float range
        return False
    lo, hi = SAMPLE_RATE_RANGE_HZ
    return lo <= v <= hi


def check_sample_rate(value, where: str, key: str = "fs_hz", error=FormatError) -> float:
    """Return ``value`` as a float when it is a sample rate nanoscan accepts (:func:`is_sample_rate`).

    Raises
    ------
    FormatError (or ``error``)
        One line naming ``where`` (the file), ``key``, the range and the bad value.
    """
    if not is_sample_rate(value):
        raise error(f"{where}: {key} must be a number in {SAMPLE_RATE_RANGE_TEXT} (the stage loader's range of "
                    f"converters.sample_rate_hz); got {value!r}"[:300])
    return float(value)


#: Header comment lines (``# key: json-value``) whose values decide something: each is checked on reading,
#: and a bad value is refused (the other comments are informational and kept as they are).
HEADER_KEYS = {
    "fs_hz": f"the sample rate [Hz] of the measurement, a finite number > 0 in {SAMPLE_RATE_RANGE_TEXT} "
             "(the stage loader's range)",
    "units": 'the unit of G, "V/V" (output volts per input volt, the only one this format holds)',
    "inputs": 'the names of the two inputs in column order b, e.g. ["u_x", "u_y"]',
    "outputs": 'the names of the two outputs in row order a, e.g. ["v_x", "v_y"]',
}


def _header_value(key: str, value):
    """Return whether ``value`` is a valid value of the header key ``key``."""
    if key == "fs_hz":
        return is_sample_rate(value)
    if key == "units":
        return value == "V/V"
    return (isinstance(value, list) and len(value) == 2 and all(isinstance(v, str) and v.strip() for v in value)
            and value[0] != value[1])


def parse_header(path, comments) -> dict:
    """Return ``{key: value}`` of the ``HEADER_KEYS`` comment lines of an FRF file.

    Parameters
    ----------
    path : str
        The file, for messages.
    comments : list of (int, str)
        (line number, comment text without the ``#``).

    Returns
    -------
    dict
        The keys of ``HEADER_KEYS`` the file gives (``fs_hz`` as a float).

    Raises
    ------
    FormatError
        One line naming the file and the line: a value that is not JSON (``# fs_hz: 40 kHz``),
        not allowed (``nan``, ``-1``, units other than V/V), or a key given twice.
    """
    out = {}
    for lineno, text in comments:
        key, sep, raw = text.partition(":")
        key = key.strip()
        if not sep or key not in HEADER_KEYS:
            continue
        try:
            value = json.loads(raw.strip())
        except (ValueError, RecursionError):
            raise FormatError(f"{path}:{lineno}: header '# {key}:' must hold a JSON value, {HEADER_KEYS[key]}; "
                              f"got {raw.strip()!r}"[:300]) from None
        if not _header_value(key, value):
            raise FormatError(f"{path}:{lineno}: header '# {key}:' must be {HEADER_KEYS[key]}; got {raw.strip()!r}"[:300])
        if key in out:
            raise FormatError(f"{path}:{lineno}: header '# {key}:' is given twice")
        out[key] = float(value) if key == "fs_hz" else value
    return out


def check_nyquist(frf: "FRF", fs_hz: float, where: str, source: str = "its header's fs_hz") -> None:
    """Refuse an FRF whose highest frequency lies above ``fs_hz / 2``: it cannot have been sampled at ``fs_hz``.

    Raises
    ------
    FormatError
        One line naming ``where``, the highest frequency and fs/2.
    """
    top = float(frf.freq_hz[-1])
    if top > fs_hz / 2 * (1 + 1e-12):
        raise FormatError(f"{where}: the highest frequency {top:g} Hz is above fs/2 = {fs_hz / 2:g} Hz ({source} "
                          f"{fs_hz:g} Hz): the file's rate and its data disagree; correct the fs_hz line or the data")


def _check_header(path, header: list[str], line: int) -> dict:
    """Return {column name: index}; FormatError on a bad header."""
    col = {name: i for i, name in enumerate(header)}
    if len(col) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise FormatError(f"{path}:{line}: duplicate column name {dup!r} in header")
    if header[0] != "freq_hz":
        raise FormatError(f"{path}:{line}: first column must be 'freq_hz'; got {header[0]!r}")
    unknown = [h for h in header if h not in _KNOWN]
    if unknown:
        raise FormatError(f"{path}:{line}: unknown column {unknown[0]!r}; allowed: freq_hz, G_ab_re/G_ab_im or "
                          f"G_ab_db/G_ab_deg, coh_ab for ab in xx,xy,yx,yy")
    has_coh = [f"coh_{ab}" in col for ab in CHANNELS]
    if any(has_coh) and not all(has_coh):
        missing = [f"coh_{ab}" for ab, h in zip(CHANNELS, has_coh) if not h]
        raise FormatError(f"{path}:{line}: coherence columns must come for all channels; missing {missing[0]}")
    return col


def _channel(path, arr, col, ab: str, line: int, lineno) -> np.ndarray:
    """Return the complex column of channel ``ab`` from the re/im or dB/deg columns."""
    if f"G_{ab}_re" in col and f"G_{ab}_im" in col:
        return arr[:, col[f"G_{ab}_re"]] + 1j * arr[:, col[f"G_{ab}_im"]]
    if f"G_{ab}_db" in col and f"G_{ab}_deg" in col:
        db = arr[:, col[f"G_{ab}_db"]]
        if np.any(np.abs(db) > 6000):  # 10**(6000/20) overflows a float64 long before this
            k = int(np.argmax(np.abs(db) > 6000))
            raise FormatError(f"{path}:{lineno[k]}: G_{ab}_db must be in [-6000, 6000] dB; got {float(db[k])!r}")
        deg = arr[:, col[f"G_{ab}_deg"]]
        if np.any(np.abs(deg) > 1e9):
            k = int(np.argmax(np.abs(deg) > 1e9))
            raise FormatError(f"{path}:{lineno[k]}: G_{ab}_deg must be in [-1e9, 1e9] deg; got {float(deg[k])!r}")
        return 10 ** (db / 20) * np.exp(1j * np.radians(deg))
    raise FormatError(f"{path}:{line}: missing channel {ab}: need G_{ab}_re,G_{ab}_im or G_{ab}_db,G_{ab}_deg")


def read_frf_csv(path) -> FRF:
    """Return the FRF stored at ``path`` in the FRF CSV format.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file (``docs/frf-format.md``): UTF-8 (a byte-order mark is accepted),
        ``#`` comments, a header, at least two data rows.

    Returns
    -------
    FRF
        ``meta`` holds ``source`` (the path), ``comments`` (the comment lines), ``header`` (the
        checked values of the ``HEADER_KEYS`` lines: ``fs_hz``, ``units``, ``inputs``,
        ``outputs``) and each of those values under its own key.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    FormatError
        One line naming the file, the line and the column: unreadable or not UTF-8, no
        header, an unknown or duplicate column, a missing channel, a cell that is not a
        finite number, frequencies not > 0 and strictly increasing, fewer than two rows,
        coherence outside [0, 1]; a header line of ``HEADER_KEYS`` whose value is not JSON or
        not allowed (``# fs_hz: nan``, ``# fs_hz: -1``).

    Examples
    --------
    >>> frf = read_frf_csv("stage_frf.csv")                    # doctest: +SKIP
    >>> frf.G.shape
    (2000, 2, 2)
    """
    source = Path(path)
    header, header_line, arr, lineno, comments = _read_table(source)
    path = display(source)
    col = _check_header(path, header, header_line)
    f = arr[:, 0]
    d = np.diff(f)
    if np.any(d <= 0):
        k = int(np.argmax(d <= 0)) + 1
        raise FormatError(f"{path}:{lineno[k]}: freq_hz must increase strictly; {f[k]} follows {f[k - 1]}")
    if f[0] <= 0:
        raise FormatError(f"{path}:{lineno[0]}: freq_hz must be > 0; got {f[0]}")
    G = np.zeros((f.size, 2, 2), dtype=complex)
    for ab in CHANNELS:
        G[(slice(None),) + INDEX[ab]] = _channel(path, arr, col, ab, header_line, lineno)
    if not np.all(np.isfinite(G)):
        k = int(np.argmax(~np.all(np.isfinite(G), axis=(1, 2))))
        raise FormatError(f"{path}:{lineno[k]}: the response overflows (magnitude beyond 1e308)")
    coh = None
    if "coh_xx" in col:
        coh = np.zeros(G.shape)
        for ab in CHANNELS:
            c = arr[:, col[f"coh_{ab}"]]
            if np.any((c < 0) | (c > 1)):
                k = int(np.argmax((c < 0) | (c > 1)))
                raise FormatError(f"{path}:{lineno[k]}: coh_{ab} must lie in [0, 1]; got {c[k]}")
            coh[(slice(None),) + INDEX[ab]] = c
    if len(arr) < 2:
        raise FormatError(f"{path}:{lineno[0]}: an FRF needs at least 2 frequency points; got 1 data row")
    meta = {"source": str(source), "comments": [c for _, c in comments]}
    hdr = parse_header(path, comments)
    meta.update(hdr)
    meta["header"] = dict(hdr)
    return FRF(freq_hz=f, G=G, coherence=coh, meta=meta)


__all__ = ["CHANNELS", "FRF", "HEADER_KEYS", "INDEX", "SAMPLE_RATE_RANGE_HZ", "SAMPLE_RATE_RANGE_TEXT", "check_nyquist",
           "check_sample_rate", "is_sample_rate", "parse_header", "read_frf_csv", "write_frf_csv"]
