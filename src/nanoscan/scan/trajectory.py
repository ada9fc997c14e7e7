"""Raster trajectories: a triangle on X and a synchronized staircase on Y.

One scan line is one period of the X triangle (trace left to right, then retrace right to
left at the same Y), so a 256-line raster at 100 Hz lasts 2.56 s: 102,400 samples at
40 kHz. The Y staircase steps once per period, at the left turnaround, and each step is
spread (raised cosine) over the part of the period around that turnaround where X is
outside the central fraction of its span, so the step is finished before the next trace
enters the window that the metrics use. ``docs/scanning.md`` gives the formulas.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nanoscan.formats.memory import check_memory
from nanoscan.errors import ArgumentError

SHAPES = ("triangle", "smoothed", "rounded", "sine")
DEFAULT_BANDWIDTH_FRACTION = 0.05   # "rounded" without bandwidth_hz: fs/20 (2 kHz at 40 kHz, below yong2009's 2.7 kHz mode)


@dataclass(frozen=True, eq=False)
class Raster:
    """A sampled raster reference and the bookkeeping the metrics need.

    Attributes
    ----------
    reference : (N, 2) float array
        X, Y reference positions [m] about the stage's rest (bias) position, at ``fs_hz``.
    line : (N,) int array
        Scan line of each sample, 0 .. lines-1 (line k spans phase [k, k+1) of the triangle).
    x_central : (N,) bool array
        True where the X reference lies in the central ``central_fraction`` of its span.
    t : (N,) float array
        Sample times [s], ``n / fs_hz``.
    y_lines : (lines,) float array
        The Y reference of each line [m] (centred, ``pitch_m`` apart).
    """

    reference: np.ndarray
    line: np.ndarray
    x_central: np.ndarray
    t: np.ndarray
    y_lines: np.ndarray
    range_m: float
    lines: int
    rate_hz: float
    fs_hz: float
    shape: str
    step_fraction: float
    central_fraction: float
    bandwidth_hz: float | None = None

    @property
    def samples_per_line(self) -> float:
        """Samples per scan line, fs_hz / rate_hz (need not be a whole number)."""
        return self.fs_hz / self.rate_hz

    @property
    def pitch_m(self) -> float:
        """Distance between consecutive scan lines [m]: range / lines."""
        return self.range_m / self.lines

    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return int(self.t.size)

    @property
    def duration_s(self) -> float:
        """Duration of the raster [s]: lines / rate_hz."""
        return self.lines / self.rate_hz


def _check_positive(name: str, value, hi: float | None = None, hi_text: str = "") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ArgumentError(f"{name} must be a number; got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0 or (hi is not None and value > hi):
        upper = f"{hi:g}]" if hi is not None else "inf)"
        raise ArgumentError(f"{name} must be in (0, {upper}{hi_text}; got {value:g}")
    return value


def raised_cosine_step(s: np.ndarray) -> np.ndarray:
    """Return the raised-cosine step: 0 for s <= -1/2, 1 for s >= 1/2, (1 + sin(pi s)) / 2 between.

    Its slope is zero at both ends, so position and velocity are continuous.
    """
    s = np.clip(s, -0.5, 0.5)
    return 0.5 * (1.0 + np.sin(np.pi * s))


def rounded_half_width(rate_hz: float, bandwidth_hz: float, central_fraction: float = 0.9) -> float:
    """Return the half-width [periods] of the turnaround blend of ``shape="rounded"``.

    The blend reverses the velocity along a quarter sine of frequency rate / (4 tw); making
    that frequency a quarter of ``bandwidth_hz`` puts the blend's spectrum (falling as 1/f^3
    beyond it) inside the band a feedforward can invert: tw = rate / bandwidth. It is never
    narrower than the part of the period outside the central window ((1 - central_fraction) / 4,
    the ``"smoothed"`` blend) and at most 1/4 (the whole half period: a sinusoid).

    Parameters
    ----------
    rate_hz : float
        Line rate [Hz].
    bandwidth_hz : float
        Band the trajectory should stay within [Hz].
    central_fraction : float
        Scored fraction of the span.

    Returns
    -------
    float
        Half-width tw in periods, in [(1 - central_fraction) / 4, 0.25].
    """
    return float(max((1.0 - central_fraction) / 4.0, min(0.25, rate_hz / bandwidth_hz)))


def _blend(x: np.ndarray, d: np.ndarray, R: float, tw: float) -> np.ndarray:
    """Return the triangle ``x`` with its apexes replaced by the quarter-sine velocity blend of half-width tw."""
    v = 2.0 * R                               # |dx/dphase| of the linear part
    # tau: phase distance from the turnaround apex (>= 0)
    tau_left = 0.5 - d          # distance from the left apex (d = 0.5)
    tau_right = d               # distance from the right apex (d = 0)
    out = x.copy()
    if tw > 0:
        xc = R / 2 - v * tw     # linear part's value at tau = tw (from the right apex)
        near_r = tau_right < tw
        out[near_r] = xc + v * 2 * tw / np.pi * np.cos(np.pi * tau_right[near_r] / (2 * tw))
        near_l = tau_left < tw
        out[near_l] = -xc - v * 2 * tw / np.pi * np.cos(np.pi * tau_left[near_l] / (2 * tw))
    return out


def triangle_x(phase: np.ndarray, range_m: float, shape: str = "triangle",
               central_fraction: float = 0.9, half_width: float | None = None) -> np.ndarray:
    """Return the X reference [m] at triangle phase ``phase`` (periods; 0 = left turnaround).

    ``"triangle"``: -R/2 at integer phase, +R/2 at half-integer phase, linear between.
    ``"smoothed"``: the same inside the central fraction; within ``tw = (1 -
    central_fraction) / 4`` periods of each apex (exactly where X is outside the central
    window) the speed follows v sin(pi tau / (2 tw)), tau the phase distance from the apex,
    instead of jumping from -v to +v. Velocity and acceleration are continuous, and the
    extremes are pulled in by v tw (1 - 2/pi) = 1.8 % of the span for a 90 % window.
    ``"rounded"``: the same blend with the half-width ``half_width`` (periods; see
    :func:`rounded_half_width`), then scaled so that the extremes stay at +-R/2.
    ``"sine"``: -R/2 cos(2 pi phase) (the sinusoidal raster).

    Parameters
    ----------
    phase : ndarray
        Triangle phase [periods].
    range_m : float
        Span R [m].
    shape : {"triangle", "smoothed", "rounded", "sine"}
        The waveform.
    central_fraction : float
        Scored fraction of the span (sets the ``"smoothed"`` blend).
    half_width : float, optional
        Blend half-width of ``"rounded"`` [periods], in (0, 0.25]; required for it.

    Returns
    -------
    ndarray
        X reference [m], the shape of ``phase``.
    """
    R = float(range_m)
    frac = phase - np.floor(phase)
    if shape == "sine":
        return -0.5 * R * np.cos(2.0 * np.pi * frac)
    # distance (in periods) from the nearest left (frac=0) or right (frac=0.5) turnaround
    d = np.abs(frac - 0.5)          # 0.5 at left turnaround, 0 at right
    x = R / 2 - 2 * R * d           # triangle: -R/2 at d = 0.5, +R/2 at d = 0
    if shape == "triangle":
        return x
    if shape == "rounded":
        tw = float(half_width)
        peak = R / 2 - 2 * R * tw + 4 * R * tw / np.pi          # the blend's extreme
        return _blend(x, d, R, tw) * (R / 2 / peak)
    return _blend(x, d, R, (1.0 - central_fraction) / 4.0)


#: Memory of a scan per raster sample [bytes]: the raster's own arrays (t, phase, line, x, y:
#: ~6 doubles), the simulator's input and output block (5 x 2 doubles), and the scan's series
#: and metrics copies (~10 doubles): ~26 doubles, rounded up to 256 bytes.
SCAN_BYTES_PER_SAMPLE = 256


def _check_raster_args(range_m, lines, rate_hz, fs_hz, shape, step_fraction, central_fraction, bandwidth_hz):
    """Return the validated (range_m, lines, rate_hz, fs_hz, step_fraction, central_fraction, bandwidth_hz)."""
    range_m = _check_positive("range_m", range_m)
    fs_hz = _check_positive("fs_hz", fs_hz)
    rate_hz = _check_positive("rate_hz", rate_hz, fs_hz / 10.0, " (a tenth of the sample rate fs_hz)")
    if isinstance(lines, bool) or not isinstance(lines, (int, np.integer)) or not 1 <= lines <= 65536:
        raise ArgumentError(f"lines must be an integer in [1, 65536]; got {lines!r}")
    if shape not in SHAPES:
        raise ArgumentError(f"shape must be one of {', '.join(SHAPES)}; got {shape!r}")
    if isinstance(central_fraction, bool) or not (0.0 < float(central_fraction) < 1.0):
        raise ArgumentError(f"central_fraction must be in (0, 1); got {central_fraction!r}")
    central_fraction = float(central_fraction)
    if step_fraction is None:
        step_fraction = (1.0 - central_fraction) / 2.0
    if isinstance(step_fraction, bool) or not (0.0 <= float(step_fraction) <= 0.5):
        raise ArgumentError(f"step_fraction must be in [0, 0.5]; got {step_fraction!r}")
    if bandwidth_hz is not None:
        bandwidth_hz = _check_positive("bandwidth_hz", bandwidth_hz, fs_hz / 2.0, " (the Nyquist frequency fs_hz/2)")
    elif shape == "rounded":
        bandwidth_hz = DEFAULT_BANDWIDTH_FRACTION * fs_hz
    return range_m, int(lines), rate_hz, fs_hz, float(step_fraction), central_fraction, bandwidth_hz


def raster(range_m: float = 10e-6, lines: int = 256, rate_hz: float = 100.0, fs_hz: float | None = None,
           shape: str = "triangle", step_fraction: float | None = None,
           central_fraction: float = 0.9, *,
           bandwidth_hz: float | None = None) -> Raster:
    """Return the :class:`Raster` of a square scan: triangle (or rounded, sine) on X, staircase on Y.

    Parameters
    ----------
    range_m : float
        Side of the square scan area [m]; X spans [-range/2, +range/2] about the rest
        position, the lines sit ``range_m / lines`` apart, centred on the rest position.
    lines : int
        Number of scan lines (one per period of the X triangle), >= 1.
    rate_hz : float
        Line (triangle) rate [Hz], in (0, fs_hz/10].
    shape : {"triangle", "smoothed", "rounded", "sine"}
        X waveform; "smoothed" rounds the turnarounds outside the central fraction,
        "rounded" rounds them as wide as ``bandwidth_hz`` asks (:func:`rounded_half_width`),
        "sine" is a sinusoidal raster.
    step_fraction : float, optional
        Fraction of the period over which each Y step is spread (raised cosine centred on
        the left turnaround). Default ``1 - central_fraction`` / 2, i.e. the whole part of
        the period around that turnaround where X is outside the central window; 0 gives
        an instantaneous staircase step. In [0, 0.5].
    central_fraction : float
        Fraction of the X span that counts as the scan (the paper's 90 %), in (0, 1).
    fs_hz : float, optional
        Sample rate [Hz].
    bandwidth_hz : float, optional
        Band the "rounded" turnarounds stay within [Hz] (default fs_hz/20); ignored by the
        other shapes.

    Returns
    -------
    Raster
        N = round(lines * fs_hz / rate_hz) samples.

    Raises
    ------
    ValueError
        For an argument out of its range (the message names it).
    """
    fs_hz = 40e3 if fs_hz is None else fs_hz
    range_m, lines, rate_hz, fs_hz, step_fraction, central_fraction, bandwidth_hz = _check_raster_args(
        range_m, lines, rate_hz, fs_hz, shape, step_fraction, central_fraction, bandwidth_hz)
    n = int(round(lines * fs_hz / rate_hz))
    if n > 50_000_000:
        raise ArgumentError(f"lines * fs_hz / rate_hz must be at most 5e7 samples; got {n}")
    check_memory(SCAN_BYTES_PER_SAMPLE * n, f"a raster of {lines} lines at {rate_hz:g} Hz ({n} samples)")
    idx = np.arange(n, dtype=float)
    t = idx / fs_hz
    # multiply before dividing so that whole periods land exactly on integers
    phase = idx * rate_hz / fs_hz           # periods since the start of line 0
    line = np.minimum(np.floor(phase).astype(np.int64), lines - 1)
    tw = rounded_half_width(rate_hz, bandwidth_hz, central_fraction) if shape == "rounded" else None
    x = triangle_x(phase, range_m, shape, central_fraction, tw)
    y, y_lines = _staircase(phase, range_m, lines, step_fraction)
    half = central_fraction * range_m / 2.0
    # the tiny tolerance keeps samples that land exactly on the window edge; the triangle and
    # its "smoothed" form share the triangle's window, the other shapes use their own X
    x_win = triangle_x(phase, range_m, "triangle") if shape in ("triangle", "smoothed") else x
    x_central = np.abs(x_win) <= half * (1 + 1e-12)
    reference = np.column_stack([x, y])
    return Raster(reference=reference, line=line, x_central=x_central, t=t, y_lines=y_lines,
                  range_m=range_m, lines=lines, rate_hz=rate_hz, fs_hz=fs_hz, shape=shape,
                  step_fraction=step_fraction, central_fraction=central_fraction,
                  bandwidth_hz=bandwidth_hz if shape == "rounded" else None)


def _staircase(phase: np.ndarray, range_m: float, lines: int, step_fraction: float):
    """Return (y, y_lines): the Y staircase [m] at ``phase`` and the level of each line [m]."""
    pitch = range_m / lines
    y_lines = (np.arange(lines) - (lines - 1) / 2.0) * pitch
    # Staircase: step k (line k-1 -> k, k = 1..lines-1) centred on phase k.
    k = np.rint(phase)
    if step_fraction > 0:
        s = (phase - k) / step_fraction
        partial = raised_cosine_step(s)
    else:
        partial = (phase >= k).astype(float)
    # level before the step nearest to this sample is k-1 (clipped), after it is k
    before = np.clip(k - 1, 0, lines - 1)
    after = np.clip(k, 0, lines - 1)
    level = before + (after - before) * partial
    return y_lines[0] + level * pitch, y_lines
