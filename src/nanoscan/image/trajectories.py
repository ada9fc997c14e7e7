"""Scan trajectories for imaging: raster, spiral (constant angular or linear velocity), Lissajous.

Every trajectory images a square of side ``range_m`` centred on the stage's rest position
with ``pixels`` x ``pixels`` pixels in ``frame_time_s``:

- raster: ``pixels`` lines at ``pixels / frame_time_s`` Hz (``nanoscan.scan.raster``);
- spiral: an Archimedean spiral from the centre out to radius ``range_m / 2``, ``pixels / 2``
  turns (turns ``range_m / pixels`` apart, as the raster's lines); constant angular velocity
  ("cav"), or constant linear velocity ("clv") outside an inner disc of radius
  ``CLV_INNER_FRACTION * range_m / 2`` where the angular rate is capped (Mahmood &
  Moheimani 2009, constant-linear-velocity spiral AFM);
- Lissajous: x = A sin(2 pi n_x t / T), y = A sin(2 pi n_y t / T + pi/2), A = range / 2,
  n_x = n_y + 1, n_y = ceil(pi pixels / 4): near the centre the curves cross an axis
  2 n_y times over 2 A, i.e. about ``range_m / pixels`` apart (Bazaei, Yong & Moheimani 2012).

The spiral covers a disc, so its complete square (``window_m``) is the one inscribed in it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nanoscan.errors import ConfigError
from nanoscan.scan import Raster, raster
from nanoscan.track.shape import check_linear_window

KINDS = ("raster", "spiral-cav", "spiral-clv", "lissajous")
#: Radius of the spiral-clv's inner constant-angular-velocity disc, as a fraction of the outer radius
#: (our choice: it caps the angular rate at the centre at 10 x the rim's, v / r_inner vs v / r_outer).
CLV_INNER_FRACTION = 0.1
#: Raster and Lissajous figures of merit use the central 90 % of the span (the paper's window).
CENTRAL_FRACTION = 0.9
#: The spiral's window: the square inscribed in its disc, less 5 % at the rim (our choice, as the
#: raster's 10 % margin keeps the metrics off the turnarounds).
SPIRAL_WINDOW = 0.95 / math.sqrt(2.0)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A sampled scan reference for an image.

    Attributes
    ----------
    kind : str
        One of ``KINDS``.
    reference_m : (N, 2) array
        X, Y reference [m] at ``fs_hz``, about the rest position.
    fs_hz : float
    frame_time_s : float
        Duration of the frame [s] (N / fs_hz).
    range_m : float
        Side of the imaged square [m].
    pixels : int
        Image size (pixels x pixels).
    window_m : float
        Side of the centred square the scan covers completely [m]; figures of merit use it.
    raster : Raster or None
        The raster's bookkeeping (lines, trace/retrace) for ``kind == "raster"``.
    """

    kind: str
    reference_m: np.ndarray
    fs_hz: float
    frame_time_s: float
    range_m: float
    pixels: int
    window_m: float
    raster: Raster | None = None

    @property
    def samples_per_pixel(self) -> float:
        """Return pixel size / mean distance between samples along the path (>= 1 to fill every pixel)."""
        step = np.hypot(*np.diff(self.reference_m, axis=0).T)
        spacing = float(np.sum(step)) / max(step.size, 1)
        return math.inf if spacing == 0 else (self.range_m / self.pixels) / spacing


def _check(frame_time_s, pixels, range_m, fs_hz) -> tuple[float, int, float, float]:
    if isinstance(frame_time_s, bool) or not isinstance(frame_time_s, (int, float)) or \
            not (math.isfinite(frame_time_s) and frame_time_s > 0):
        raise ConfigError(f"frame_time_s must be a time > 0 s; got {frame_time_s!r}")
    if isinstance(pixels, bool) or not isinstance(pixels, (int, np.integer)) or not 8 <= pixels <= 4096:
        raise ConfigError(f"pixels must be an integer in [8, 4096]; got {pixels!r}")
    if not (isinstance(range_m, (int, float)) and math.isfinite(range_m) and range_m > 0):
        raise ConfigError(f"range_m must be a length > 0 m; got {range_m!r}")
    n = int(round(frame_time_s * fs_hz))
    if n > 50_000_000:
        raise ConfigError(f"frame_time_s * fs must be at most 5e7 samples; got {n} ({frame_time_s:g} s)")
    return float(frame_time_s), int(pixels), float(range_m), float(fs_hz)


def raster_trajectory(frame_time_s: float, pixels: int, range_m: float, fs_hz: float, *, shape: str = "triangle",
                      bandwidth_hz: float | None = None) -> Trajectory:
    """Return the raster of ``pixels`` lines at ``pixels / frame_time_s`` Hz (triangle X, staircase Y).

    Parameters
    ----------
    frame_time_s : float
        Frame time [s] (> 0).
    pixels : int
        Lines and pixels per line, in [8, 4096].
    range_m : float
        Side of the scan [m].
    fs_hz : float
        Sample rate [Hz].
    shape : {"triangle", "smoothed", "rounded", "sine"}
        X waveform (``nanoscan.scan.raster``); one whose linear part is shorter than the
        central window is refused (its pixels would not be evenly spaced).
    bandwidth_hz : float, optional
        Band of a ``"rounded"`` raster (default fs/20).

    Returns
    -------
    Trajectory

    Raises
    ------
    ConfigError
        A bad number, or a raster not linear over its central window (one line, both lengths).
    """
    T, n, R, fs_hz = _check(frame_time_s, pixels, range_m, fs_hz)
    r = raster(range_m=R, lines=n, rate_hz=n / T, fs_hz=fs_hz, shape=shape, central_fraction=CENTRAL_FRACTION,
               bandwidth_hz=bandwidth_hz)
    check_linear_window(r, "an image")
    return Trajectory("raster", r.reference, fs_hz, r.duration_s, R, n, CENTRAL_FRACTION * R, r)


def _clv_angle(t: np.ndarray, T: float, turns: float, pitch: float, r_inner: float) -> np.ndarray:
    """Return theta(t) of a spiral r = pitch theta / 2 pi at speed v outside r_inner, omega capped inside."""
    th_end = 2 * np.pi * turns
    th1 = 2 * np.pi * r_inner / pitch
    # T = t1 + pitch (th_end^2 - th1^2) / (4 pi v), with t1 = th1 / omega_max, omega_max = v / r_inner
    v = (th1 * r_inner + pitch * (th_end ** 2 - th1 ** 2) / (4 * np.pi)) / T
    t1 = th1 * r_inner / v
    inner = t * v / r_inner
    outer = np.sqrt(np.maximum(th1 ** 2 + 4 * np.pi * v * (t - t1) / pitch, 0.0))
    return np.where(t < t1, inner, outer)


def spiral_trajectory(frame_time_s: float, pixels: int, range_m: float, fs_hz: float,
                      velocity: str = "angular") -> Trajectory:
    """Return an Archimedean spiral from the centre to radius ``range_m / 2`` in ``frame_time_s``.

    Parameters
    ----------
    frame_time_s, pixels, range_m, fs_hz
        As :func:`raster_trajectory`; ``pixels / 2`` turns, ``range_m / pixels`` apart.
    velocity : {"angular", "linear"}
        Constant angular velocity (``spiral-cav``) or constant linear velocity (``spiral-clv``).

    Returns
    -------
    Trajectory
    """
    T, n, R, fs_hz = _check(frame_time_s, pixels, range_m, fs_hz)
    if velocity not in ("angular", "linear"):
        raise ConfigError(f"spiral velocity must be 'angular' or 'linear'; got {velocity!r}")
    t = np.arange(int(round(T * fs_hz))) / fs_hz
    turns, pitch = n / 2.0, R / n
    if velocity == "angular":
        theta = 2 * np.pi * turns * t / T
    else:
        theta = _clv_angle(t, T, turns, pitch, CLV_INNER_FRACTION * R / 2)
    r = pitch * theta / (2 * np.pi)
    ref = np.column_stack([r * np.cos(theta), r * np.sin(theta)])
    kind = "spiral-cav" if velocity == "angular" else "spiral-clv"
    return Trajectory(kind, ref, fs_hz, t.size / fs_hz, R, n, SPIRAL_WINDOW * R)


def lissajous_trajectory(frame_time_s: float, pixels: int, range_m: float, fs_hz: float) -> Trajectory:
    """Return one period of the Lissajous figure with n_x = n_y + 1 cycles, n_y = ceil(pi pixels / 4).

    Parameters
    ----------
    frame_time_s, pixels, range_m, fs_hz
        As :func:`raster_trajectory`.

    Returns
    -------
    Trajectory
    """
    T, n, R, fs_hz = _check(frame_time_s, pixels, range_m, fs_hz)
    ny = int(math.ceil(math.pi * n / 4))
    nx = ny + 1
    t = np.arange(int(round(T * fs_hz))) / fs_hz
    a = R / 2
    ref = np.column_stack([a * np.sin(2 * np.pi * nx * t / T), a * np.sin(2 * np.pi * ny * t / T + np.pi / 2)])
    return Trajectory("lissajous", ref, fs_hz, t.size / fs_hz, R, n, CENTRAL_FRACTION * R)


def make_trajectory(kind: str, frame_time_s: float, pixels: int, range_m: float, fs_hz: float, *,
                    shape: str | None = None) -> Trajectory:
    """Return the trajectory of ``kind`` (one of ``KINDS``), refusing one that cannot fill its pixels.

    Parameters
    ----------
    kind : str
        "raster", "spiral-cav", "spiral-clv" or "lissajous".
    frame_time_s, pixels, range_m, fs_hz
        As :func:`raster_trajectory`.
    shape : str, optional
        The raster's X waveform (raster only; default "triangle"; see :func:`raster_trajectory`).

    Returns
    -------
    Trajectory

    Raises
    ------
    ConfigError
        Unknown kind, a bad number, a raster not linear over its central window, or fewer
        than one sample per pixel along the path.
    """
    if kind == "raster":
        traj = raster_trajectory(frame_time_s, pixels, range_m, fs_hz, shape=shape or "triangle")
    elif kind in ("spiral-cav", "spiral-clv"):
        traj = spiral_trajectory(frame_time_s, pixels, range_m, fs_hz, "angular" if kind == "spiral-cav" else "linear")
    elif kind == "lissajous":
        traj = lissajous_trajectory(frame_time_s, pixels, range_m, fs_hz)
    else:
        raise ConfigError(f"scan kind must be one of {', '.join(KINDS)}; got {kind!r}")
    if shape is not None and kind != "raster":
        raise ConfigError(f"shape is the raster's X waveform; a {kind} scan has none; got shape {shape!r}")
    spp = traj.samples_per_pixel
    if spp < 1.0:
        raise ConfigError(f"pixels: a {kind} scan of {traj.frame_time_s:g} s at {fs_hz:g} Hz has {spp:.2f} samples "
                          f"per pixel along its path for {pixels} pixels; it needs >= 1 (fewer pixels or a longer "
                          f"frame time)")
    return traj
