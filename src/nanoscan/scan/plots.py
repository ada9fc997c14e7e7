"""Figures of a raster scan: the XY raster (paper Fig. 8 / 16) and time traces (Fig. 7 / 15).

matplotlib is imported lazily, inside the functions only, with the non-interactive Agg backend.
Every figure is written atomically (temporary file, then rename). Axes show absolute position
(the raster is centred on X = Y = 0); an open-loop figure states on itself how far its lines
sit from their references and why (:func:`offset_note`).
"""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from nanoscan.formats.files import save_figure

#: The simulator effects that leave an open-loop line off its reference (the piezo's hysteresis
#: and creep; see docs/simulator.md): the note names those that were on in the run.
OFFSET_CAUSES = ("hysteresis", "creep")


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


def line_offsets_m(result, lines_shown: int = 6) -> tuple[float, float]:
    """Return the mean Y offset of the shown lines from their references, (sensor, true) [m].

    Parameters
    ----------
    result : nanoscan.scan.ScanResult
        The scan.
    lines_shown : int
        How many lines in the middle of the scan (as the figures draw them).

    Returns
    -------
    tuple of float
        Mean of Y minus the Y reference over the central window (X reference within the
        central 90 % of its span) of those lines, as the sensor saw it and as the stage
        truly moved [m]; negative when the lines sit below their references.
    """
    r = result.raster
    w = r.x_central & np.isin(r.line, _middle_lines(r.lines, lines_shown))
    dy_ref = r.reference[w, 1]
    return (float(np.mean(result.measured[w, 1] - dy_ref)), float(np.mean(result.position[w, 1] - dy_ref)))


def offset_note(result, lines_shown: int = 6) -> str:
    """Return the sentence that states the shown lines' mean Y offset and, in open loop, its cause.

    Parameters
    ----------
    result : nanoscan.scan.ScanResult
        The scan.
    lines_shown : int
        How many lines in the middle of the scan the figure draws.

    Returns
    -------
    str
        E.g. "open loop: the lines sit 827 nm below their references (sensor 827 nm, true
        motion 827 nm; mean over the central 90 % of X): hysteresis and creep of the piezo,
        which open loop does not correct." In closed loop the (small) offset only: "closed loop:
        the lines sit on their references, mean offset +0.1 nm (true motion +0.0 nm; ...)".
    """
    meas, true = line_offsets_m(result, lines_shown)
    r = result.raster
    where = "below" if meas < 0 else "above"
    window = f"mean over the central {100 * r.central_fraction:g} % of X"
    if result.loop == "closed":
        # + 0.0 turns a rounded -0.0 into 0.0
        return (f"closed loop: the lines sit on their references, mean offset {round(meas * 1e9, 1) + 0.0:+.1f} nm "
                f"(true motion {round(true * 1e9, 1) + 0.0:+.1f} nm; {window}).")
    head = (f"open loop: the lines sit {abs(meas) * 1e9:.0f} nm {where} their references "
            f"(sensor {meas * 1e9:+.0f} nm, true motion {true * 1e9:+.0f} nm; {window})")
    causes = [c for c in OFFSET_CAUSES if result.effects.get(c, True)]
    if not causes:
        return head + "; hysteresis and creep are off in this run."
    return head + f": {' and '.join(causes)} of the piezo, which open loop does not correct."


def _note(fig, text: str, open_loop: bool) -> None:
    """Write ``text`` in a box along the bottom of ``fig`` (highlighted in open loop)."""
    box = dict(boxstyle="round,pad=0.4", fc="#fff4d6" if open_loop else "#f2f2f2",
               ec="#c08a00" if open_loop else "#999999")
    width_chars = int(fig.get_figwidth() * 13)   # ~6.4 px a character at 9 pt and 110 dpi, with a margin
    fig.text(0.5, 0.015, textwrap.fill(text, width_chars), ha="center", va="bottom", fontsize=9, bbox=box)


def _offset_arrow(ax, x_um: float, y_ref_nm: float, offset_nm: float) -> None:
    """Draw a double arrow from the references' mean (``y_ref_nm``) down or up by ``offset_nm`` at ``x_um``."""
    y_nm = y_ref_nm + offset_nm
    ax.annotate("", xy=(x_um, y_nm), xytext=(x_um, y_ref_nm),
                arrowprops=dict(arrowstyle="<->", color="#c08a00", lw=1.4))
    ax.text(x_um, (y_ref_nm + y_nm) / 2, f" {offset_nm:+.0f} nm", color="#8a6200", fontsize=9,
            ha="left", va="center", bbox=dict(fc="white", ec="none", alpha=0.85, pad=1))


def raster_figure(result, *, lines_shown: int = 6):
    """Return the matplotlib Figure of the XY raster of ``result`` (see :func:`plot_raster`).

    Parameters
    ----------
    result : nanoscan.scan.ScanResult
        The scan.
    lines_shown : int
        How many lines in the middle of the scan to draw.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved; close it (or pass it to ``save_figure``) when done.
    """
    plt = _pyplot()
    r = result.raster
    sel_lines = _middle_lines(r.lines, lines_shown)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8), sharey=True)
    x_half_um = r.central_fraction * r.range_m / 2e-6
    for ax, data, title in ((axes[0], result.measured, "as the sensor sees it"),
                            (axes[1], result.position, "true motion (simulation only)")):
        for j, k in enumerate(sel_lines):
            idx = np.flatnonzero(r.x_central & (r.line == k))
            # the line's reference once (Y is constant in the window; trace and retrace drawn twice
            # would fill each other's dash gaps), the output's trace and retrace as separate strokes
            # (no line across the turnaround), one colour per line
            ax.plot([-x_half_um, x_half_um], [r.reference[idx[0], 1] * 1e9] * 2, "k--", lw=0.8)
            breaks = np.flatnonzero(np.diff(idx) > 1) + 1
            for seg in np.split(idx, breaks):
                ax.plot(data[seg, 0] * 1e6, data[seg, 1] * 1e9, lw=0.9, color=f"C{j % 10}")
        ax.set_xlabel("X [µm]")
        ax.set_title(title, fontsize=10)
        ax.set_xlim(-x_half_um, x_half_um)
        ax.grid(True, alpha=0.3)
    if result.loop != "closed":
        y_ref_nm = float(np.mean(r.y_lines[sel_lines])) * 1e9
        for ax, off in zip(axes, line_offsets_m(result, lines_shown)):
            _offset_arrow(ax, -0.7 * x_half_um, y_ref_nm, off * 1e9)
    axes[0].set_ylabel("Y [nm]")
    loop = "closed loop" if result.loop == "closed" else "open loop"
    fig.suptitle(f"{loop} raster at {r.rate_hz:g} Hz: {len(sel_lines)} of {r.lines} lines, "
                 f"{r.pitch_m * 1e9:.1f} nm apart; reference dashed", fontsize=11)
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    _note(fig, offset_note(result, lines_shown), result.loop != "closed")
    return fig


def plot_raster(result, path, *, lines_shown: int = 6) -> Path:
    """Return ``path`` after drawing the XY raster of ``result`` (a ScanResult) there.

    As the paper's Fig. 8 / 16: X over the central 90 % of its span (the metrics window),
    Y in nm, both absolute (the raster is centred on 0); reference dashed, output solid, for
    ``lines_shown`` lines in the middle of the scan (39 nm apart on the paper's raster).
    Left: as the sensor saw it; right: the true motion. A note along the bottom states the
    lines' mean offset from their references (:func:`offset_note`) and, in open loop, its cause.

    Parameters
    ----------
    result : nanoscan.scan.ScanResult
        The scan.
    path : str or os.PathLike
        Output image (``.png``, ``.svg``, ``.pdf``).
    lines_shown : int
        How many lines in the middle of the scan to draw.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    return _save(raster_figure(result, lines_shown=lines_shown), path)


def traces_figure(result, *, periods: int = 3):
    """Return the matplotlib Figure of X and Y against time (see :func:`plot_traces`).

    Parameters
    ----------
    result : nanoscan.scan.ScanResult
        The scan.
    periods : int
        How many lines from the middle of the scan.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved; close it (or pass it to ``save_figure``) when done.
    """
    plt = _pyplot()
    r = result.raster
    sel_lines = _middle_lines(r.lines, periods)
    w = np.isin(r.line, sel_lines)
    t = result.t[w] * 1e3
    fig, (ax_x, ax_y) = plt.subplots(2, 1, figsize=(9, 6.0), sharex=True)
    for ax, col, scale in ((ax_x, 0, 1e6), (ax_y, 1, 1e9)):
        ax.plot(t, r.reference[w, col] * scale, "k--", lw=0.9, label="reference")
        ax.plot(t, result.measured[w, col] * scale, lw=0.9, label="sensor")
        ax.plot(t, result.position[w, col] * scale, ":", lw=0.9, label="true")
        ax.grid(True, alpha=0.3)
    ax_x.set_ylabel("X [µm]")
    ax_x.legend(loc="upper right", fontsize=8)
    ax_y.set_ylabel("Y [nm]")
    ax_y.set_xlabel("time [ms]")
    loop = "closed loop" if result.loop == "closed" else "open loop"
    fig.suptitle(f"{loop} tracking at {r.rate_hz:g} Hz ({len(sel_lines)} lines from mid-scan)", fontsize=11)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    _note(fig, offset_note(result, periods), result.loop != "closed")
    return fig


def plot_traces(result, path, *, periods: int = 3) -> Path:
    """Return ``path`` after drawing X and Y against time for ``periods`` lines of ``result``.

    As the paper's Fig. 7 / 15: reference dashed, sensor reading solid, true position
    dotted; lines taken from the middle of the scan; absolute position, with the lines'
    offset stated along the bottom as on the raster.

    Parameters
    ----------
    result : nanoscan.scan.ScanResult
        The scan.
    path : str or os.PathLike
        Output image (``.png``, ``.svg``, ``.pdf``).
    periods : int
        How many lines from the middle of the scan.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    return _save(traces_figure(result, periods=periods), path)
