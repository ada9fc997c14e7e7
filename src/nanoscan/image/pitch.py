"""Grating pitch from edges: sub-pixel edge positions and a least-squares fit of a periodic model.

Each row (axis "x") of the window, valid pixels only, is cut at the mid level between the
grating's two heights (the medians of the pixels above and below the image's mean); an edge
is a crossing, placed with sub-pixel accuracy at the centroid of the height steps around it
(:func:`row_edges`). Rising and falling edges are fitted together by

    x_e = o_(row, kind) + n_e p

(one offset per row and edge kind, one pitch p for the whole image; n_e the period count of
the edge, from a first guess of the pitch) by linear least squares. The uncertainty of p combines
the fit's own standard error with the quantization of a point-sampled edge: a crossing between
two pixel centres is known to about pixel / sqrt(12), and identical rows (a perfect raster) do
not average it away, so that part counts once, not once per row.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nanoscan.errors import ConfigError
from nanoscan.image.form import Image
from nanoscan.image.merit import grating_pitch_fft


@dataclass(frozen=True)
class Pitch:
    """A grating pitch estimate.

    Attributes
    ----------
    pitch_m : float
        The pitch [m].
    sigma_m : float
        Its standard uncertainty [m].
    edges : int
        Edges used.
    rows : int
        Rows with at least two edges of a kind.
    """

    pitch_m: float
    sigma_m: float
    edges: int
    rows: int

    def to_dict(self) -> dict:
        """Return the estimate as a JSON-ready dict (metres)."""
        return {"pitch_m": self.pitch_m, "sigma_m": self.sigma_m, "edges": self.edges, "rows": self.rows}


def row_edges(x_m: np.ndarray, h: np.ndarray, level: float, half: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Return (positions [m], +1 rising / -1 falling) of the edges crossing ``level`` along one row.

    An edge is where the row crosses ``level`` between two pixels; its position is the centroid
    of the height steps of its sign within ``half`` pixels of the crossing, each step placed
    midway between its two pixels and weighed by its size (a sharp step: the midpoint; a ramp
    spread over pixels: its centre, to a small fraction of a pixel). NaN pixels break the row.
    """
    a, b = h[:-1] - level, h[1:] - level
    ok = np.isfinite(a) & np.isfinite(b) & (np.sign(a) != np.sign(b)) & (a != b)
    idx = np.flatnonzero(ok)
    d = np.diff(h)
    mid = 0.5 * (x_m[:-1] + x_m[1:])
    pos = np.empty(idx.size)
    kind = np.where(b[idx] > a[idx], 1, -1)
    for n, i in enumerate(idx):
        j = np.arange(max(i - half, 0), min(i + half + 1, d.size))
        w = np.where(np.isfinite(d[j]) & (np.sign(d[j]) == kind[n]), np.abs(d[j]), 0.0)
        pos[n] = float(np.sum(w * mid[j]) / np.sum(w))
    return pos, kind


def _window(image: Image, window_m: float, axis: str):
    half = window_m / 2 * (1 + 1e-12)
    rows = np.abs(image.y_m) <= half
    cols = np.abs(image.x_m) <= half
    h = np.where(image.valid, image.height_m, np.nan)[np.ix_(rows, cols)]
    x = image.x_m[cols]
    if axis == "y":
        h, x = h.T, image.y_m[rows]
    return h, x


def edge_pitch(image: Image, window_m: float, axis: str = "x", *, guess_m: float | None = None) -> Pitch:
    """Return the :class:`Pitch` of a line grating (lines across ``axis``) in the centred window.

    Parameters
    ----------
    image : Image
    window_m : float
        Side of the centred square used [m].
    axis : {"x", "y"}
        The axis the heights vary along.
    guess_m : float, optional
        First guess of the pitch (default: the FFT estimate,
        :func:`nanoscan.image.merit.grating_pitch_fft`), used only to count periods.

    Returns
    -------
    Pitch

    Raises
    ------
    ConfigError
        When fewer than three edges of a kind lie in a row (no pitch to fit).
    """
    h, x = _window(image, window_m, axis)
    fin = h[np.isfinite(h)]
    mean = float(np.mean(fin))
    level = 0.5 * (float(np.median(fin[fin > mean])) + float(np.median(fin[fin <= mean])))
    p0 = float(guess_m) if guess_m else grating_pitch_fft(image, window_m, axis)
    cols, ys, ns, nrows = [], [], [], 0
    for r in range(h.shape[0]):
        pos, kind = row_edges(x, h[r], level)
        for k in (1, -1):
            e = pos[kind == k]
            if e.size < 2:
                continue
            cols.append(np.full(e.size, len(ys)))
            ys.append(e)
            ns.append(np.round((e - e[0]) / p0))
            nrows += 1
    count = sum(e.size for e in ys)
    if count < 3 or nrows == 0:
        raise ConfigError(f"edge_pitch: the window holds {count} grating edges along {axis}; at least 3 are needed")
    return _fit(np.concatenate(ys), np.concatenate(ns), np.concatenate(cols), len(ys), nrows,
                float(abs(x[1] - x[0])))


def _fit(e, n, group, groups: int, nrows: int, pixel_m: float) -> Pitch:
    """Least squares e = o_group + n p; uncertainty from the residuals and from the pixel quantization."""
    A = np.zeros((e.size, groups + 1))
    A[np.arange(e.size), group] = 1.0
    A[:, -1] = n
    sol, *_ = np.linalg.lstsq(A, e, rcond=None)
    resid = e - A @ sol
    dof = max(e.size - groups - 1, 1)
    cov = np.linalg.pinv(A.T @ A)
    s_fit = math.sqrt(float(resid @ resid) / dof * cov[-1, -1])
    # quantization: one row's worth (rows of a perfect raster repeat it), pixel / sqrt(12) per edge
    nc = n - np.bincount(group, n, groups)[group] / np.maximum(np.bincount(group, minlength=groups), 1)[group]
    per_row = max(float(nc @ nc) / max(nrows, 1), 1e-300)
    s_q = pixel_m / math.sqrt(12.0) / math.sqrt(per_row)
    return Pitch(pitch_m=float(sol[-1]), sigma_m=math.hypot(s_fit, s_q), edges=int(e.size), rows=nrows)


def grating_axis(sample) -> str | None:
    """Return the axis a line grating's heights vary along ("x" or "y"), None for other samples."""
    px, py = getattr(sample, "period_m", (None, None)) or (None, None)
    if px and not py:
        return "x"
    if py and not px:
        return "y"
    return None


def image_pitch(image: Image, sample, window_m: float) -> Pitch | None:
    """Return the :class:`Pitch` of ``image`` when ``sample`` is a line grating (None otherwise or without edges)."""
    axis = grating_axis(sample)
    if axis is None:
        return None
    try:
        return edge_pitch(image, window_m, axis, guess_m=sample.period_m[0 if axis == "x" else 1])
    except ConfigError:
        return None
