"""Sample topographies: a height map on a regular grid, seen by the tip through bilinear interpolation.

Kinds (``parse_sample("grating:pitch=2e-6,height=20e-9")``):

- ``grating``: calibration grating, lines of width ``duty * pitch`` and height ``height``
  (``axis=x``: lines across X; ``y``: across Y; ``xy``: square pillars);
- ``steps``: terraces ``width`` wide, each ``height`` higher than the last (``axis`` as above);
- ``rough``: a Gaussian random surface of RMS ``rms`` and correlation length ``corr``
  (autocorrelation exp(-r^2 / corr^2)), from ``seed``;
- a file: ``.gsf`` (sizes from its header), ``.npy`` (heights in m, ``pixel=`` needed) or a
  16-bit greyscale ``.png`` (``pixel=`` and ``zscale=`` metres per count needed), e.g.
  ``map.png:pixel=10e-9,zscale=1e-12``.

The synthetic maps are box-averaged over each grid cell (edges fall where the parameters
put them, not on the grid), centred on (0, 0), the scan's centre.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import uniform_filter1d

KINDS = ("grating", "steps", "rough")
#: Synthetic maps for a scan: MAP_MARGIN x the scan wide (room for open-loop offsets: the open-loop
#: 10 um raster of yong2009 spans 13 um in Y) with MAP_NODES nodes per scan width (10 nm on 10 um;
#: our choice, 5 x finer than a 128-pixel image's 78 nm).
MAP_MARGIN = 1.5
MAP_NODES = 1024
FILE_SUFFIXES = (".gsf", ".npy", ".png")
AXIS_CHOICES = ("x", "y", "xy")
# Defaults: a TGZ-like calibration grating (2 um pitch, 20 nm high) on the paper's 10 um scan.
_DEFAULTS = {
    "grating": {"pitch": 2e-6, "duty": 0.5, "height": 20e-9, "axis": "x"},
    "steps": {"height": 5e-9, "width": 2e-6, "axis": "x"},
    "rough": {"rms": 2e-9, "corr": 200e-9, "seed": 0},
    "file": {"pixel": None, "zscale": None},
}


@dataclass(frozen=True, eq=False)
class Sample:
    """A sample topography on a regular grid of nodes (lengths in metres).

    Attributes
    ----------
    height_m : (ny, nx) array
        Height at node (j, i), i.e. at x = x0_m + i * dx_m, y = y0_m + j * dy_m.
    dx_m, dy_m : float
        Node spacing [m].
    x0_m, y0_m : float
        Position of node (0, 0) [m].
    kind : str
        "grating", "steps", "rough" or "file".
    params : dict
        The parameters it was made from (SI units).
    period_m : (2,) tuple or None
        Period along X and Y for periodic samples (None along a non-periodic axis).
    """

    height_m: np.ndarray
    dx_m: float
    dy_m: float
    x0_m: float
    y0_m: float
    kind: str
    params: dict = field(default_factory=dict)
    period_m: tuple = (None, None)

    @property
    def extent_m(self) -> tuple:
        """Return ((x_min, x_max), (y_min, y_max)) of the node grid [m]."""
        ny, nx = self.height_m.shape
        return ((self.x0_m, self.x0_m + (nx - 1) * self.dx_m), (self.y0_m, self.y0_m + (ny - 1) * self.dy_m))

    def height_at(self, x_m, y_m) -> np.ndarray:
        """Return the bilinear interpolation of the height map at (x_m, y_m) [m].

        Parameters
        ----------
        x_m, y_m : array_like
            Positions [m], broadcast together; outside the grid the edge value holds.

        Returns
        -------
        ndarray
            Heights [m], of the broadcast shape.
        """
        h = self.height_m
        ny, nx = h.shape
        fx = np.clip((np.asarray(x_m, dtype=float) - self.x0_m) / self.dx_m, 0.0, nx - 1.0)
        fy = np.clip((np.asarray(y_m, dtype=float) - self.y0_m) / self.dy_m, 0.0, ny - 1.0)
        i = np.minimum(fx.astype(np.intp), nx - 2)
        j = np.minimum(fy.astype(np.intp), ny - 2)
        tx, ty = fx - i, fy - j
        top = h[j, i] * (1 - tx) + h[j, i + 1] * tx
        bot = h[j + 1, i] * (1 - tx) + h[j + 1, i + 1] * tx
        return top * (1 - ty) + bot * ty

    def blurred(self, width_x_m: float, width_y_m: float) -> "Sample":
        """Return the sample averaged over a centred box about ``width_x_m`` x ``width_y_m`` wide.

        The box spans an odd number of nodes (so nothing moves), at least one.

        Parameters
        ----------
        width_x_m, width_y_m : float
            Box widths [m].

        Returns
        -------
        Sample
        """
        h = self.height_m
        for axis, w, d in ((1, width_x_m, self.dx_m), (0, width_y_m, self.dy_m)):
            size = 2 * int(round(w / (2 * d))) + 1
            if size > 1:
                h = uniform_filter1d(h, size, axis=axis, mode="nearest")
        return Sample(h, self.dx_m, self.dy_m, self.x0_m, self.y0_m, self.kind, self.params, self.period_m)


def _nodes(extent_m: float, pixel_m: float) -> tuple[np.ndarray, float]:
    """Return centred node coordinates covering ``extent_m`` at about ``pixel_m`` spacing."""
    n = int(math.ceil(extent_m / pixel_m)) + 1
    n = max(n, 2)
    d = extent_m / (n - 1)
    return (np.arange(n) - (n - 1) / 2.0) * d, d


def _box_square_wave(x: np.ndarray, d: float, pitch: float, duty: float) -> np.ndarray:
    """Return the mean over [x - d/2, x + d/2] of the 0/1 wave that is 1 on [k p, (k + duty) p)."""
    def integral(u):
        k = np.floor(u / pitch)
        return k * duty * pitch + np.minimum(u - k * pitch, duty * pitch)
    return (integral(x + d / 2) - integral(x - d / 2)) / d


def _box_staircase(x: np.ndarray, d: float, width: float) -> np.ndarray:
    """Return the mean over [x - d/2, x + d/2] of floor(u / width)."""
    def integral(u):
        k = np.floor(u / width)
        return width * k * (k - 1) / 2.0 + k * (u - k * width)
    return (integral(x + d / 2) - integral(x - d / 2)) / d


def _separable(profile, axis: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    px, py = profile(x), profile(y)
    if axis == "x":
        return np.broadcast_to(px[None, :], (y.size, x.size)).copy()
    if axis == "y":
        return np.broadcast_to(py[:, None], (y.size, x.size)).copy()
    return py[:, None] * px[None, :]


def _periods(axis: str, p: float) -> tuple:
    return (p if "x" in axis else None, p if "y" in axis else None)


def grating(pitch_m: float, duty: float, height_m: float, axis: str, extent_m: float, pixel_m: float) -> Sample:
    """Return a calibration grating: lines ``duty * pitch_m`` wide, ``height_m`` high.

    Parameters
    ----------
    pitch_m : float
        Period [m]. Line k covers [k pitch, (k + duty) pitch) along the axis.
    duty : float
        Fraction of the period that is raised, in (0, 1).
    height_m : float
        Step height [m].
    axis : {"x", "y", "xy"}
        Direction along which the height varies ("xy": square pillars).
    extent_m, pixel_m : float
        Side of the square map centred on (0, 0), and node spacing [m].

    Returns
    -------
    Sample
    """
    x, d = _nodes(extent_m, pixel_m)
    h = height_m * _separable(lambda u: _box_square_wave(u, d, pitch_m, duty), axis, x, x)
    return Sample(h, d, d, x[0], x[0], "grating",
                  {"pitch": pitch_m, "duty": duty, "height": height_m, "axis": axis}, _periods(axis, pitch_m))


def steps(height_m: float, width_m: float, axis: str, extent_m: float, pixel_m: float) -> Sample:
    """Return terraces ``width_m`` wide, each ``height_m`` above the one before.

    Parameters
    ----------
    height_m, width_m : float
        Step height and terrace width [m].
    axis : {"x", "y", "xy"}
        Direction of the staircase ("xy": the sum of both).
    extent_m, pixel_m : float
        Side of the square map centred on (0, 0), and node spacing [m].

    Returns
    -------
    Sample
    """
    x, d = _nodes(extent_m, pixel_m)
    prof = _box_staircase(x, d, width_m)
    if axis == "xy":
        h = prof[None, :] + prof[:, None]
    else:
        h = _separable(lambda u: _box_staircase(u, d, width_m), axis, x, x)
    return Sample(height_m * h, d, d, x[0], x[0], "steps", {"height": height_m, "width": width_m, "axis": axis})


def rough(rms_m: float, corr_m: float, seed: int, extent_m: float, pixel_m: float) -> Sample:
    """Return a Gaussian random surface of RMS ``rms_m`` and correlation length ``corr_m``.

    White noise from ``numpy.random.default_rng(seed)`` filtered in the Fourier domain to the
    power spectrum of the autocorrelation exp(-r^2 / corr^2), then scaled to RMS ``rms_m``
    exactly (mean zero).

    Parameters
    ----------
    rms_m, corr_m : float
        RMS height and correlation length [m].
    seed : int
    extent_m, pixel_m : float
        Side of the square map centred on (0, 0), and node spacing [m].

    Returns
    -------
    Sample
    """
    x, d = _nodes(extent_m, pixel_m)
    n = x.size
    white = np.random.default_rng(seed).standard_normal((n, n))
    k = 2 * np.pi * np.fft.fftfreq(n, d)
    kk = k[:, None] ** 2 + k[None, :] ** 2
    # PSD of exp(-r^2/c^2) is proportional to exp(-k^2 c^2 / 4): the amplitude filter is its root.
    h = np.real(np.fft.ifft2(np.fft.fft2(white) * np.exp(-kk * corr_m ** 2 / 8.0)))
    h -= h.mean()
    h *= rms_m / np.sqrt(np.mean(h ** 2))
    return Sample(h, d, d, x[0], x[0], "rough", {"rms": rms_m, "corr": corr_m, "seed": seed})
