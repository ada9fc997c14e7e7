"""Figures of a raster scan: the XY raster (paper Fig. 8 / 16) and time traces (Fig. 7 / 15).

matplotlib is imported lazily, inside the functions only, with the non-interactive Agg backend.
Every figure is written atomically (temporary file, then rename).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from nanoscan._io import save_figure


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> Path:
    return save_figure(fig, path)


def _middle_lines(n_lines: int, count: int) -> np.ndarray:
    count = min(count, n_lines)
    first = max(0, n_lines // 2 - count // 2)
    return np.arange(first, first + count)


def plot_raster(result, path, *, lines_shown: int = 6) -> Path:
    """Return ``path`` after drawing the XY raster of ``result`` (a ScanResult) there.

    As the paper's Fig. 8 / 16: X over the central 90 % of its span (the metrics window),
    Y in nm; reference dashed, output solid, for ``lines_shown`` lines in the middle of the
    scan (39 nm apart on the paper's raster). Left: as the sensor saw it; right: the true
    motion.
    """
    plt = _pyplot()
    r = result.raster
    sel_lines = _middle_lines(r.lines, lines_shown)
    y0 = r.y_lines[sel_lines].mean()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for ax, data, title in ((axes[0], result.measured, "as the sensor sees it"),
                            (axes[1], result.position, "true motion (simulation only)")):
        for j, k in enumerate(sel_lines):
            w = r.x_central & (r.line == k)
            idx = np.flatnonzero(w)
            # trace and retrace as separate strokes (no line across the turnaround), one colour per line
            breaks = np.flatnonzero(np.diff(idx) > 1) + 1
            for seg in np.split(idx, breaks):
                ax.plot(r.reference[seg, 0] * 1e6, (r.reference[seg, 1] - y0) * 1e9, "k--", lw=0.8)
                ax.plot(data[seg, 0] * 1e6, (data[seg, 1] - y0) * 1e9, lw=0.9, color=f"C{j % 10}")
        ax.set_xlabel("X [um]")
        ax.set_title(title, fontsize=10)
        ax.set_xlim(-r.central_fraction * r.range_m / 2e-6, r.central_fraction * r.range_m / 2e-6)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("Y [nm]" if abs(y0) < 0.5e-9 else f"Y - {y0 * 1e9:.0f} nm [nm]")
    loop = "closed loop" if result.loop == "closed" else "open loop"
    fig.suptitle(f"{loop} raster at {r.rate_hz:g} Hz: {len(sel_lines)} of {r.lines} lines, "
                 f"{r.pitch_m * 1e9:.1f} nm apart; reference dashed", fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def plot_traces(result, path, *, periods: int = 3) -> Path:
    """Return ``path`` after drawing X and Y against time for ``periods`` lines of ``result``.

    As the paper's Fig. 7 / 15: reference dashed, sensor reading solid, true position
    dotted; lines taken from the middle of the scan.
    """
    plt = _pyplot()
    r = result.raster
    sel_lines = _middle_lines(r.lines, periods)
    w = np.isin(r.line, sel_lines)
    t = result.t[w] * 1e3
    y0 = r.y_lines[sel_lines].mean()
    fig, (ax_x, ax_y) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    ax_x.plot(t, r.reference[w, 0] * 1e6, "k--", lw=0.9, label="reference")
    ax_x.plot(t, result.measured[w, 0] * 1e6, lw=0.9, label="sensor")
    ax_x.plot(t, result.position[w, 0] * 1e6, ":", lw=0.9, label="true")
    ax_x.set_ylabel("X [um]")
    ax_x.legend(loc="upper right", fontsize=8)
    ax_y.plot(t, (r.reference[w, 1] - y0) * 1e9, "k--", lw=0.9)
    ax_y.plot(t, (result.measured[w, 1] - y0) * 1e9, lw=0.9)
    ax_y.plot(t, (result.position[w, 1] - y0) * 1e9, ":", lw=0.9)
    ax_y.set_ylabel("Y [nm]" if abs(y0) < 0.5e-9 else f"Y - {y0 * 1e9:.0f} nm [nm]")
    ax_y.set_xlabel("time [ms]")
    for ax in (ax_x, ax_y):
        ax.grid(True, alpha=0.3)
    loop = "closed loop" if result.loop == "closed" else "open loop"
    fig.suptitle(f"{loop} tracking at {r.rate_hz:g} Hz ({len(sel_lines)} lines from mid-scan)", fontsize=11)
    fig.tight_layout()
    return _save(fig, path)
