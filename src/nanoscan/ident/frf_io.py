"""The 2x2 FRF data object and its CSV format (``docs/frf-format.md``).

Format: a header row; first column ``freq_hz``; for each channel ab in xx, xy,
yx, yy (G_ab = v_a / u_b) either ``G_ab_re,G_ab_im`` or ``G_ab_db,G_ab_deg``;
optional ``coh_ab``; lines starting with ``#`` are comments.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nanoscan._io import atomic_path
from nanoscan.errors import FormatError

#: Channel names in matrix order: G[:, a, b] = v_a / u_b.
CHANNELS = ("xx", "xy", "yx", "yy")
_INDEX = {"xx": (0, 0), "xy": (0, 1), "yx": (1, 0), "yy": (1, 1)}


@dataclass(frozen=True)
class FRF:
    """A 2x2 frequency response: ``G[k, a, b] = v_a / u_b`` at ``freq_hz[k]``.

    ``coherence`` is None or a real array of the same shape as ``G`` with values
    in [0, 1] (ordinary coherence of each channel for one-at-a-time excitation,
    multiple coherence of output a in both columns for simultaneous excitation).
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
        """Return the complex response of channel ``ab`` (one of xx, xy, yx, yy)."""
        if ab not in _INDEX:
            raise ValueError(f"channel must be one of {CHANNELS}; got {ab!r}")
        a, b = _INDEX[ab]
        return self.G[:, a, b]


def write_frf_csv(path, frf: FRF, *, form: str = "reim", comments: list[str] | None = None) -> None:
    """Write ``frf`` to ``path`` in the FRF CSV format, atomically.

    ``form`` is ``"reim"`` (``G_ab_re,G_ab_im``) or ``"dbdeg"`` (``G_ab_db,G_ab_deg``).
    """
    if form not in ("reim", "dbdeg"):
        raise ValueError(f"form must be 'reim' or 'dbdeg'; got {form!r}")
    header = ["freq_hz"]
    for ab in CHANNELS:
        header += [f"G_{ab}_re", f"G_{ab}_im"] if form == "reim" else [f"G_{ab}_db", f"G_{ab}_deg"]
    if frf.coherence is not None:
        header += [f"coh_{ab}" for ab in CHANNELS]
    cols = [frf.freq_hz]
    for ab in CHANNELS:
        g = frf.channel(ab)
        if form == "reim":
            cols += [g.real, g.imag]
        else:
            with np.errstate(divide="ignore"):
                cols += [20 * np.log10(np.abs(g)), np.degrees(np.unwrap(np.angle(g)))]
    if frf.coherence is not None:
        for ab in CHANNELS:
            a, b = _INDEX[ab]
            cols.append(frf.coherence[:, a, b])
    data = np.column_stack(cols)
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


def read_frf_csv(path) -> FRF:
    """Return the FRF stored at ``path``; raise ``FormatError`` naming the line on bad input."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"FRF file not found: {path}")
    lines = path.read_text(encoding="utf-8").splitlines()
    header = None
    rows: list[list[float]] = []
    comments = []
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            comments.append(line[1:].strip())
            continue
        cells = next(csv.reader([line]))
        cells = [c.strip() for c in cells]
        if header is None:
            header = cells
            header_line = lineno
            continue
        if len(cells) != len(header):
            raise FormatError(f"{path}:{lineno}: expected {len(header)} values, got {len(cells)}")
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            bad = next(c for c in cells if not _is_float(c))
            raise FormatError(f"{path}:{lineno}: not a number: {bad!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise FormatError(f"{path}:{lineno}: NaN or inf is not allowed")
        rows.append(vals)
        rows[-1].append(lineno)  # remember the line for later messages
    if header is None:
        raise FormatError(f"{path}: no header row")
    if not rows:
        raise FormatError(f"{path}: no data rows after the header (line {header_line})")
    col = {name: i for i, name in enumerate(header)}
    if len(col) != len(header):
        raise FormatError(f"{path}:{header_line}: duplicate column names in header")
    if header[0] != "freq_hz":
        raise FormatError(f"{path}:{header_line}: first column must be 'freq_hz'; got {header[0]!r}")
    known = {"freq_hz"}
    for ab in CHANNELS:
        known |= {f"G_{ab}_re", f"G_{ab}_im", f"G_{ab}_db", f"G_{ab}_deg", f"coh_{ab}"}
    unknown = [h for h in header if h not in known]
    if unknown:
        raise FormatError(f"{path}:{header_line}: unknown column {unknown[0]!r}; allowed: freq_hz, G_ab_re/G_ab_im or G_ab_db/G_ab_deg, coh_ab for ab in xx,xy,yx,yy")
    arr = np.array(rows, dtype=float)
    lineno = arr[:, -1].astype(int)
    arr = arr[:, :-1]
    f = arr[:, 0]
    d = np.diff(f)
    if np.any(d <= 0):
        k = int(np.argmax(d <= 0)) + 1
        raise FormatError(f"{path}:{lineno[k]}: freq_hz must increase strictly; {f[k]} follows {f[k - 1]}")
    if f[0] <= 0:
        raise FormatError(f"{path}:{lineno[0]}: freq_hz must be > 0; got {f[0]}")
    G = np.zeros((f.size, 2, 2), dtype=complex)
    coh = None
    has_coh = [f"coh_{ab}" in col for ab in CHANNELS]
    if any(has_coh) and not all(has_coh):
        missing = [f"coh_{ab}" for ab, h in zip(CHANNELS, has_coh) if not h]
        raise FormatError(f"{path}:{header_line}: coherence columns must come for all channels; missing {missing[0]}")
    for ab in CHANNELS:
        a, b = _INDEX[ab]
        if f"G_{ab}_re" in col and f"G_{ab}_im" in col:
            G[:, a, b] = arr[:, col[f"G_{ab}_re"]] + 1j * arr[:, col[f"G_{ab}_im"]]
        elif f"G_{ab}_db" in col and f"G_{ab}_deg" in col:
            mag = 10 ** (arr[:, col[f"G_{ab}_db"]] / 20)
            G[:, a, b] = mag * np.exp(1j * np.radians(arr[:, col[f"G_{ab}_deg"]]))
        else:
            raise FormatError(f"{path}:{header_line}: missing channel {ab}: need G_{ab}_re,G_{ab}_im or G_{ab}_db,G_{ab}_deg")
    if all(has_coh):
        coh = np.zeros(G.shape)
        for ab in CHANNELS:
            a, b = _INDEX[ab]
            c = arr[:, col[f"coh_{ab}"]]
            if np.any((c < 0) | (c > 1)):
                k = int(np.argmax((c < 0) | (c > 1)))
                raise FormatError(f"{path}:{lineno[k]}: coh_{ab} must lie in [0, 1]; got {c[k]}")
            coh[:, a, b] = c
    return FRF(freq_hz=f, G=G, coherence=coh, meta={"source": str(path), "comments": comments})


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False
