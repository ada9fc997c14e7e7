"""Scan metrics: how straight the scan lines are, and how well X tracks, over the central window.

The window is the set of samples where the X *reference* lies in the central fraction
(90 %) of its span, as in the paper's Table 1 ("calculated by considering 90 % of the
scanning range"). Every figure comes twice: as the sensors see it (``*_measured``, what
the paper could measure) and as the stage truly moved (``*_true``, what only a simulation
knows). ``docs/metrics.md`` argues the choices.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nanoscan.scan.trajectory import Raster


@dataclass(frozen=True)
class ScanMetrics:
    """Scan errors over the central window, in metres.

    Attributes
    ----------
    y_line_rms_measured, y_line_rms_true : float
        RMS deviation of Y from each line's own mean over the window (Table 1's figure).
    y_peak_measured, y_peak_true : float
        Largest absolute deviation of Y from its line's mean over the window.
    y_ref_rms_measured, y_ref_rms_true : float
        RMS deviation of Y from the staircase reference over the window (line offsets,
        i.e. creep/drift of the whole line, included).
    y_ref_peak_measured, y_ref_peak_true : float
        Largest absolute deviation of Y from the staircase reference over the window.
    x_rms_measured, x_rms_true : float
        RMS X tracking error (reference minus position) over the window.
    x_peak_measured, x_peak_true : float
        Largest absolute X tracking error over the window.
    lines_used : int
        Number of lines that entered the figures.
    samples_used : int
        Number of samples in the window.
    """

    y_line_rms_measured: float
    y_line_rms_true: float
    y_peak_measured: float
    y_peak_true: float
    y_ref_rms_measured: float
    y_ref_rms_true: float
    y_ref_peak_measured: float
    y_ref_peak_true: float
    x_rms_measured: float
    x_rms_true: float
    x_peak_measured: float
    x_peak_true: float
    lines_used: int
    samples_used: int

    def to_dict_nm(self) -> dict:
        """Return the metrics as a JSON-ready dict, lengths in nm (keys end in ``_nm``)."""
        out = {}
        for key, value in asdict(self).items():
            if isinstance(value, float):
                out[f"{key}_nm"] = value * 1e9
            else:
                out[key] = value
        return out


def _positions(sim_result, name: str, n: int) -> np.ndarray:
    arr = getattr(sim_result, name, None)
    if arr is None:
        raise ValueError(f"sim_result must have a {name!r} array of shape ({n}, 2)")
    arr = np.asarray(arr, dtype=float)
    if arr.shape != (n, 2):
        raise ValueError(f"sim_result.{name} must have shape ({n}, 2) to match the raster; got {arr.shape}")
    return arr


def _line_deviation(y: np.ndarray, line: np.ndarray, n_lines: int) -> np.ndarray:
    """Return y minus the mean of y over its own line (``line`` indexes 0..n_lines-1)."""
    counts = np.bincount(line, minlength=n_lines)
    sums = np.bincount(line, weights=y, minlength=n_lines)
    means = sums / np.maximum(counts, 1)
    return y - means[line]


def scan_metrics(sim_result, raster: Raster, *, skip_lines: int = 0) -> ScanMetrics:
    """Return the :class:`ScanMetrics` of a simulated (or recorded) raster scan.

    Parameters
    ----------
    sim_result : object
        Anything with ``position`` (true) and ``measured`` arrays of shape (N, 2) in metres,
        sampled like ``raster`` (a ``nanoscan.sim.SimResult`` or a ``ScanResult``).
    raster : Raster
        The raster that was scanned.
    skip_lines : int
        Leading lines to leave out (e.g. a start transient of a recording), in
        [0, lines - 1]. ``run_scan`` already starts the raster from rest at its corner, so
        it needs none.

    Returns
    -------
    ScanMetrics
    """
    n = raster.n_samples
    pos = _positions(sim_result, "position", n)
    meas = _positions(sim_result, "measured", n)
    if isinstance(skip_lines, bool) or not isinstance(skip_lines, (int, np.integer)) or not 0 <= skip_lines < raster.lines:
        raise ValueError(f"skip_lines must be an integer in [0, {raster.lines - 1}]; got {skip_lines!r}")
    window = raster.x_central & (raster.line >= skip_lines)
    if not np.any(window):
        raise ValueError("the raster has no samples in its central window; use more samples per line")
    for name, arr in (("position", pos), ("measured", meas)):
        if not np.all(np.isfinite(arr[window])):
            raise ValueError(f"sim_result.{name} has non-finite values inside the scan window")
    line = raster.line[window] - skip_lines
    n_lines = raster.lines - skip_lines
    ref = raster.reference[window]
    out = {}
    for tag, arr in (("measured", meas[window]), ("true", pos[window])):
        y_dev = _line_deviation(arr[:, 1], line, n_lines)
        y_ref_err = arr[:, 1] - ref[:, 1]
        x_err = ref[:, 0] - arr[:, 0]
        out[f"y_line_rms_{tag}"] = float(np.sqrt(np.mean(y_dev**2)))
        out[f"y_peak_{tag}"] = float(np.max(np.abs(y_dev)))
        out[f"y_ref_rms_{tag}"] = float(np.sqrt(np.mean(y_ref_err**2)))
        out[f"y_ref_peak_{tag}"] = float(np.max(np.abs(y_ref_err)))
        out[f"x_rms_{tag}"] = float(np.sqrt(np.mean(x_err**2)))
        out[f"x_peak_{tag}"] = float(np.max(np.abs(x_err)))
    return ScanMetrics(lines_used=int(np.unique(line).size), samples_used=int(window.sum()), **out)
