"""Scan metrics: how straight the scan lines are, and how well X tracks, over the central window.

The window is the set of samples where the X *reference* lies in the central fraction
(90 %) of its span, as in the paper's Table 1 ("calculated by considering 90 % of the
scanning range"). Every figure comes twice: as the sensors see it (``*_measured_m``, what
the paper could measure) and as the stage truly moved (``*_true_m``, what only a simulation
knows). Every length carries its unit in its name: ``_m`` metres on the object,
``_nm`` nanometres in :meth:`ScanMetrics.to_dict_nm` (the JSON keys of metrics.json).
``docs/metrics.md`` argues the choices.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nanoscan.errors import ConfigError
from nanoscan.scan.trajectory import Raster

#: The length figures, without their tag and unit: ``<name>_<measured|true>_m`` on ScanMetrics.
FIGURES = ("y_line_rms", "y_peak", "y_ref_rms", "y_ref_peak", "x_rms", "x_peak")


@dataclass(frozen=True)
class ScanMetrics:
    """Scan errors over the central window; lengths in metres (names end in ``_m``).

    Attributes
    ----------
    y_line_rms_measured_m, y_line_rms_true_m : float
        RMS deviation of Y from each line's own mean over the window [m] (Table 1's figure).
    y_peak_measured_m, y_peak_true_m : float
        Largest absolute deviation of Y from its line's mean over the window [m].
    y_ref_rms_measured_m, y_ref_rms_true_m : float
        RMS deviation of Y from the staircase reference over the window [m] (line offsets,
        i.e. creep/drift of the whole line, included).
    y_ref_peak_measured_m, y_ref_peak_true_m : float
        Largest absolute deviation of Y from the staircase reference over the window [m].
    x_rms_measured_m, x_rms_true_m : float
        RMS X tracking error (reference minus position) over the window [m].
    x_peak_measured_m, x_peak_true_m : float
        Largest absolute X tracking error over the window [m].
    lines_used : int
        Number of lines that entered the figures.
    samples_used : int
        Number of samples in the window.

    Notes
    -----
    ``*_measured_m`` is what the sensor chain reports (its low-pass and delay included);
    ``*_true_m`` is the stage's own motion, which only a simulation knows. With feedforward
    the two can differ by far more than the noise: the sensor chain lags the motion.

    :meth:`to_dict_nm` gives the same figures in nm under the keys ``<name>_<tag>_nm``
    (``y_line_rms_measured_nm``, ...), the keys of every metrics.json. The names without a
    unit (``y_line_rms_measured``, ...), used before the unit joined the name and never in
    ``docs/api.md``, still read the same values in metres for now; use the ``_m`` names.
    """

    y_line_rms_measured_m: float
    y_line_rms_true_m: float
    y_peak_measured_m: float
    y_peak_true_m: float
    y_ref_rms_measured_m: float
    y_ref_rms_true_m: float
    y_ref_peak_measured_m: float
    y_ref_peak_true_m: float
    x_rms_measured_m: float
    x_rms_true_m: float
    x_peak_measured_m: float
    x_peak_true_m: float
    lines_used: int
    samples_used: int

    def to_dict_nm(self) -> dict:
        """Return the metrics as a JSON-ready dict, lengths in nm (``y_line_rms_measured_nm``, ...).

        Returns
        -------
        dict
            ``<figure>_<measured|true>_nm`` [nm] for every length, plus ``lines_used`` and
            ``samples_used``: the keys of metrics.json (unchanged since the first release).
        """
        out = {}
        for key, value in asdict(self).items():
            if key.endswith("_m"):
                out[f"{key[:-2]}_nm"] = value * 1e9
            else:
                out[key] = value
        return out


def _old_name(new: str) -> property:
    return property(lambda self: getattr(self, new), doc=f"The value of ``{new}`` [m] (its name before the unit joined it).")


# The names without a unit, kept readable while callers move to the ``_m`` names (see the class Notes).
for _fig in FIGURES:
    for _tag in ("measured", "true"):
        setattr(ScanMetrics, f"{_fig}_{_tag}", _old_name(f"{_fig}_{_tag}_m"))
del _fig, _tag


def _positions(sim_result, name: str, n: int) -> np.ndarray:
    arr = getattr(sim_result, name, None)
    if arr is None:
        raise ConfigError(f"sim_result must have a {name!r} array of shape ({n}, 2)")
    arr = np.asarray(arr, dtype=float)
    if arr.shape != (n, 2):
        raise ConfigError(f"sim_result.{name} must have shape ({n}, 2) to match the raster; got {arr.shape}")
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
        The figures in metres (``*_m``); ``.to_dict_nm()`` in nm.

    Raises
    ------
    ConfigError
        ``sim_result`` lacks a ``position`` or ``measured`` array of the raster's shape, has
        non-finite values in the window, ``skip_lines`` is out of range, or the raster has no
        sample in its central window (one line naming the value).
    """
    n = raster.n_samples
    pos = _positions(sim_result, "position", n)
    meas = _positions(sim_result, "measured", n)
    if isinstance(skip_lines, bool) or not isinstance(skip_lines, (int, np.integer)) or not 0 <= skip_lines < raster.lines:
        raise ConfigError(f"skip_lines must be an integer in [0, {raster.lines - 1}]; got {skip_lines!r}")
    window = raster.x_central & (raster.line >= skip_lines)
    if not np.any(window):
        raise ConfigError("the raster has no samples in its central window; use more samples per line")
    for name, arr in (("position", pos), ("measured", meas)):
        if not np.all(np.isfinite(arr[window])):
            raise ConfigError(f"sim_result.{name} has non-finite values inside the scan window")
    line = raster.line[window] - skip_lines
    n_lines = raster.lines - skip_lines
    ref = raster.reference[window]
    out = {}
    for tag, arr in (("measured", meas[window]), ("true", pos[window])):
        y_dev = _line_deviation(arr[:, 1], line, n_lines)
        y_ref_err = arr[:, 1] - ref[:, 1]
        x_err = ref[:, 0] - arr[:, 0]
        out[f"y_line_rms_{tag}_m"] = float(np.sqrt(np.mean(y_dev**2)))
        out[f"y_peak_{tag}_m"] = float(np.max(np.abs(y_dev)))
        out[f"y_ref_rms_{tag}_m"] = float(np.sqrt(np.mean(y_ref_err**2)))
        out[f"y_ref_peak_{tag}_m"] = float(np.max(np.abs(y_ref_err)))
        out[f"x_rms_{tag}_m"] = float(np.sqrt(np.mean(x_err**2)))
        out[f"x_peak_{tag}_m"] = float(np.max(np.abs(x_err)))
    return ScanMetrics(lines_used=int(np.unique(line).size), samples_used=int(window.sum()), **out)
