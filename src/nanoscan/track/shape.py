"""How much of a raster line is straight: the X span over which the reference moves at constant speed.

Tracking figures are figures of the raster they were taken on. The paper's raster
(``smoothed``) is linear over exactly its central window, a ``triangle`` over its whole span;
the ``rounded`` raster curves inside the window once its turnaround blend is wider than the
part of the period outside it (at 270 Hz with a 1319 Hz band about 40 % of each line), and a
``sine`` raster has no linear part. Images need evenly spaced pixels, so
``nanoscan.image`` refuses a raster whose linear part is shorter than the window
(:func:`check_linear_window`); tracking figures carry the shape and both lengths instead
(:func:`shape_note`).
"""
from __future__ import annotations

import math

from nanoscan.errors import ConfigError
from nanoscan.scan.trajectory import rounded_half_width

#: Relative slack of the comparison of the linear span with the window (``smoothed`` is equal to it).
SLACK = 1e-9


def linear_span_m(raster) -> float:
    """Return the X span [m] over which the raster's reference is linear (constant speed).

    ``triangle``: the whole span R; ``smoothed``: the central window (its blend lies outside
    it); ``rounded``: 2 (R/2 - 2 R tw) R / (2 peak), tw the blend half-width
    (:func:`nanoscan.scan.trajectory.rounded_half_width`) and peak = R/2 - 2 R tw + 4 R tw / pi
    the unscaled extreme (``nanoscan.scan.trajectory.triangle_x``); ``sine``: 0.

    Parameters
    ----------
    raster : nanoscan.scan.Raster

    Returns
    -------
    float
    """
    R, shape = float(raster.range_m), raster.shape
    if shape == "triangle":
        return R
    if shape == "smoothed":
        return float(raster.central_fraction) * R
    if shape == "rounded":
        tw = rounded_half_width(raster.rate_hz, raster.bandwidth_hz, raster.central_fraction)
        peak = R / 2 - 2 * R * tw + 4 * R * tw / math.pi
        return max(0.0, 2 * (R / 2 - 2 * R * tw) * (R / 2 / peak))
    return 0.0


def window_span_m(raster) -> float:
    """Return the central window's X span [m]: ``central_fraction`` of the range."""
    return float(raster.central_fraction) * float(raster.range_m)


def is_linear_over_window(raster) -> bool:
    """Return True when the raster's X is linear over the whole central window."""
    return linear_span_m(raster) >= window_span_m(raster) * (1 - SLACK)


def shape_note(raster) -> str:
    """Return one line naming the raster's shape, its linear span and the window's (um), for tracking figures."""
    lin, win = linear_span_m(raster) * 1e6, window_span_m(raster) * 1e6
    verdict = "linear over the window" if is_linear_over_window(raster) else "curved inside the window"
    return (f"{raster.shape} raster at {raster.rate_hz:g} Hz: linear over {lin:.2f} um of X, "
            f"central window {win:.2f} um ({verdict})")


def check_linear_window(raster, what: str = "an image") -> None:
    """Raise a one-line ConfigError when the raster's linear part is shorter than its central window.

    Parameters
    ----------
    raster : nanoscan.scan.Raster
    what : str
        What needs evenly spaced pixels, for the message.

    Raises
    ------
    ConfigError
        Naming the shape, the rate, both lengths and what to use instead.
    """
    if is_linear_over_window(raster):
        return
    lin, win = linear_span_m(raster) * 1e6, window_span_m(raster) * 1e6
    raise ConfigError(f"raster shape {raster.shape!r} at {raster.rate_hz:g} Hz is linear over {lin:.2f} um of X, "
                      f"shorter than its {win:.2f} um central window: {what} would have unevenly spaced samples "
                      f"across its pixels; use shape 'triangle' or 'smoothed'")
