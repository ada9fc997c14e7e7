"""Image formation: from recorded heights and positions to pixel images.

Pixel grid: ``pixels`` x ``pixels`` over the scan's square, pixel (j, i) centred at
x_i = -R/2 + (i + 1/2) R / n, y_j = -R/2 + (j + 1/2) R / n (row 0 at the lowest Y, the
raster's first line). Two placements:

- ``"reference"`` (most instruments): a sample is put where the reference says the tip is.
  On a raster, row j is line j and, along it, the heights are linearly interpolated at the
  pixel centres from the samples' reference X (trace: X rising; retrace: X falling);
- ``"sensor"``: a sample is put where the position sensor says it is, its lag compensated
  from the stage file's sensor model (the reading at t + lag: :func:`sensor_positions`), and
  the image is re-gridded from these scattered points (``scipy.interpolate.griddata``, linear).

Spiral and Lissajous images are always re-gridded from scattered points (at the reference
or the sensor positions). A pixel with no sample within ``VALID_RADIUS_PX`` pixels of its
centre is invalid: NaN, never filled from far samples (``valid`` False).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import griddata
from scipy.spatial import cKDTree

from nanoscan.errors import ConfigError
from nanoscan.image.acquire import Acquisition
from nanoscan.image.samples import Sample
from nanoscan.track.shape import check_linear_window

PLACEMENTS = ("reference", "sensor")
#: A pixel is valid when a sample lies within this many pixel sides of its centre (our choice:
#: one pixel side, the distance between neighbouring pixel centres).
VALID_RADIUS_PX = 1.0


@dataclass(frozen=True, eq=False)
class Image:
    """A height image on a regular pixel grid (lengths in metres).

    Attributes
    ----------
    height_m : (ny, nx) array
        Height of pixel (j, i) [m]; row 0 at the lowest Y.
    x_m, y_m : (nx,), (ny,) arrays
        Pixel centres [m].
    title : str
        "trace", "retrace", "image" or "ideal".
    valid : (ny, nx) bool array
        False where no sample lies within ``VALID_RADIUS_PX`` pixels (the height is NaN there).
    placement : str
        "reference", "sensor" or "ideal".
    """

    height_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    title: str
    valid: np.ndarray
    placement: str

    @property
    def pixel_m(self) -> tuple[float, float]:
        """Return the pixel size (dx, dy) [m]."""
        return float(self.x_m[1] - self.x_m[0]), float(self.y_m[1] - self.y_m[0])

    @property
    def valid_fraction(self) -> float:
        """Return the fraction of pixels that are valid (a sample within ``VALID_RADIUS_PX``)."""
        return float(np.mean(self.valid))

    @property
    def size_m(self) -> tuple[float, float]:
        """Return the physical width and height of the image [m] (pixels x pixel size)."""
        dx, dy = self.pixel_m
        return dx * self.x_m.size, dy * self.y_m.size


def pixel_centres(range_m: float, pixels: int) -> np.ndarray:
    """Return the ``pixels`` pixel centres [m] spanning [-range_m/2, range_m/2].

    Parameters
    ----------
    range_m : float
        Side of the image [m].
    pixels : int

    Returns
    -------
    (pixels,) array
    """
    return (np.arange(pixels) + 0.5) * (range_m / pixels) - range_m / 2


def ideal_image(sample: Sample, range_m: float, pixels: int) -> Image:
    """Return the sample itself at the pixel centres (bilinear): what a perfect scan would show.

    Parameters
    ----------
    sample : Sample
    range_m : float
        Side of the image [m].
    pixels : int

    Returns
    -------
    Image
    """
    c = pixel_centres(range_m, pixels)
    h = sample.height_at(c[None, :], c[:, None])
    return Image(h, c, c.copy(), "ideal", np.ones(h.shape, bool), "ideal")


def _check_placement(placement: str) -> None:
    if placement not in PLACEMENTS:
        raise ConfigError(f"placement must be one of {', '.join(PLACEMENTS)}; got {placement!r}")


def _raster_passes(acq: Acquisition):
    """Yield (name, mask) of the trace (X rising) and retrace (X falling) samples of each line."""
    r = acq.trajectory.raster
    frac = np.mod(r.t * r.rate_hz, 1.0)
    yield "trace", frac < 0.5
    yield "retrace", frac >= 0.5


def _by_reference(acq: Acquisition, mask: np.ndarray, x_c: np.ndarray) -> np.ndarray:
    """Return (lines, nx) heights interpolated along each line at reference X = x_c."""
    r = acq.trajectory.raster
    out = np.empty((r.lines, x_c.size))
    xr, h = acq.reference_m[:, 0], acq.height_m
    for k in range(r.lines):
        sel = np.flatnonzero(mask & (r.line == k))
        order = np.argsort(xr[sel], kind="stable")
        out[k] = np.interp(x_c, xr[sel][order], h[sel][order])
    return out


def sensor_positions(acq: Acquisition) -> np.ndarray:
    """Return the (N, 2) positions the sensor says, its lag compensated: the reading at t + lag.

    Each axis' reading is interpolated at t + ``acq.sensor_lag_s`` (the stage file's sensor
    model, :func:`nanoscan.image.acquire.sensor_lag_s`); the last samples hold the last reading.
    """
    m = np.asarray(acq.measured_m, dtype=float)
    fs_hz = acq.trajectory.fs_hz
    n = np.arange(m.shape[0], dtype=float)
    out = np.empty_like(m)
    for a in range(2):
        out[:, a] = np.interp(n + float(acq.sensor_lag_s[a]) * fs_hz, n, m[:, a])
    return out


def _regrid(points_m: np.ndarray, values: np.ndarray, x_c: np.ndarray, y_c: np.ndarray):
    """Return (heights, valid) of scattered points linearly interpolated on the grid (x_c, y_c).

    A pixel with no point within ``VALID_RADIUS_PX`` pixel sides is invalid and NaN.
    """
    X, Y = np.meshgrid(x_c, y_c)
    lin = griddata(points_m, values, (X, Y), method="linear")
    radius = VALID_RADIUS_PX * max(abs(x_c[1] - x_c[0]), abs(y_c[1] - y_c[0]))
    dist, _ = cKDTree(points_m).query(np.column_stack([X.ravel(), Y.ravel()]), k=1,
                                      distance_upper_bound=radius * (1 + 1e-9))
    valid = np.isfinite(lin) & np.isfinite(dist.reshape(X.shape))
    lin[~valid] = np.nan
    return lin, valid


def raster_images(acq: Acquisition, placement: str = "reference", pixels_x: int | None = None) -> dict:
    """Return {"trace": Image, "retrace": Image} of a raster acquisition.

    Parameters
    ----------
    acq : Acquisition
        Of a raster trajectory.
    placement : {"reference", "sensor"}
        Where the samples are put (see the module docstring).
    pixels_x : int, optional
        Pixels per line (default: one per line, a square image).

    Returns
    -------
    dict of Image
        Row j of both images is line j; retrace columns run in rising X like the trace's.
    """
    _check_placement(placement)
    traj = acq.trajectory
    if traj.raster is None:
        raise ConfigError(f"raster_images needs a raster acquisition; got a {traj.kind} scan")
    check_linear_window(traj.raster, "an image")
    R, lines = traj.range_m, traj.raster.lines
    x_c, y_c = pixel_centres(R, pixels_x or lines), pixel_centres(R, lines)
    out = {}
    for name, mask in _raster_passes(acq):
        if placement == "reference":
            h, valid = _by_reference(acq, mask, x_c), np.ones((lines, x_c.size), bool)
        else:
            pts = sensor_positions(acq)
            sel = mask & (np.abs(pts[:, 0]) <= R / 2 + 2 * (R / x_c.size))
            h, valid = _regrid(pts[sel], acq.height_m[sel], x_c, y_c)
        out[name] = Image(h, x_c, y_c, name, valid, placement)
    return out


def scattered_image(acq: Acquisition, placement: str = "reference") -> Image:
    """Return the image of any acquisition re-gridded from its samples as scattered points.

    Parameters
    ----------
    acq : Acquisition
        Spiral, Lissajous or raster.
    placement : {"reference", "sensor"}
        Points at the reference or at the sensor positions.

    Returns
    -------
    Image
        ``pixels`` x ``pixels`` over the trajectory's range.
    """
    _check_placement(placement)
    traj = acq.trajectory
    c = pixel_centres(traj.range_m, traj.pixels)
    pts = acq.reference_m if placement == "reference" else sensor_positions(acq)
    h, valid = _regrid(pts, acq.height_m, c, c)
    return Image(h, c, c.copy(), "image", valid, placement)


def form_images(acq: Acquisition, placement: str = "reference") -> dict:
    """Return the images of ``acq``: {"trace", "retrace"} for a raster, {"image"} otherwise.

    Parameters
    ----------
    acq : Acquisition
    placement : {"reference", "sensor"}

    Returns
    -------
    dict of Image
    """
    if acq.trajectory.raster is not None:
        return raster_images(acq, placement)
    return {"image": scattered_image(acq, placement)}
