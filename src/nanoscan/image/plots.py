"""Figures of images: one image with scale bar and colour bar, panels of images, error vs frame rate.

matplotlib is imported inside the functions only (Agg backend); every figure is written
atomically (``nanoscan._io.save_figure``). Images are drawn with Y up (row 0 at the bottom,
the raster's first line); Gwyddion draws the same GSF file with row 0 at the top.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nanoscan.formats import save_figure


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def nice_length_m(span_m: float) -> float:
    """Return a 1, 2 or 5 x 10^k length [m] near a fifth of ``span_m`` for a scale bar."""
    target = span_m / 5
    k = math.floor(math.log10(target))
    for m in (5, 2, 1):
        if m * 10 ** k <= target:
            return m * 10 ** k
    return 10 ** k


def _length_label(length_m: float) -> str:
    return f"{length_m * 1e6:g} \u00b5m" if length_m >= 1e-6 else f"{length_m * 1e9:g} nm"


def _draw(ax, image, vmin_nm=None, vmax_nm=None, title: str = ""):
    """Draw ``image`` on ``ax`` (in um, Y up) with a white scale bar; return the AxesImage."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    dx, dy = image.pixel_m
    ext = [(image.x_m[0] - dx / 2) * 1e6, (image.x_m[-1] + dx / 2) * 1e6,
           (image.y_m[0] - dy / 2) * 1e6, (image.y_m[-1] + dy / 2) * 1e6]
    im = ax.imshow(image.height_m * 1e9, origin="lower", extent=ext, cmap="afmhot", vmin=vmin_nm, vmax=vmax_nm,
                   interpolation="nearest", aspect="equal")
    bar = nice_length_m(image.size_m[0])
    sb = AnchoredSizeBar(ax.transData, bar * 1e6, _length_label(bar), "lower left", pad=0.3, borderpad=0.5,
                         color="white", frameon=True, size_vertical=(ext[3] - ext[2]) / 100)
    sb.patch.set_facecolor("black")     # readable on bright and dark parts of the image alike
    sb.patch.set_alpha(0.6)
    sb.patch.set_edgecolor("none")
    ax.add_artist(sb)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=9)
    return im


def plot_image(image, path, *, title: str = "") -> Path:
    """Return ``path`` after drawing ``image`` there with a scale bar and a colour bar (height in nm).

    Parameters
    ----------
    image : nanoscan.image.Image
    path : str or Path
        PNG (or any format matplotlib knows, by suffix).
    title : str

    Returns
    -------
    Path
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4.0))
    im = _draw(ax, image, title=title)
    fig.colorbar(im, ax=ax, label="height [nm]", fraction=0.046, pad=0.04)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_panels(panels: list, path, *, columns: int = 2, suptitle: str = "") -> Path:
    """Return ``path`` after drawing images side by side on one colour scale.

    Parameters
    ----------
    panels : list of (Image, caption) pairs
        Drawn row by row, ``columns`` per row.
    path : str or Path
    columns : int
    suptitle : str

    Returns
    -------
    Path
    """
    plt = _pyplot()
    rows = int(math.ceil(len(panels) / columns))
    lo = min(float(np.min(im.height_m)) for im, _ in panels) * 1e9
    hi = max(float(np.max(im.height_m)) for im, _ in panels) * 1e9
    fig, axes = plt.subplots(rows, columns, figsize=(3.4 * columns + 0.8, 3.3 * rows), squeeze=False)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    for ax, (image, caption) in zip(axes.ravel(), panels):
        last = _draw(ax, image, lo, hi, caption)
    fig.colorbar(last, ax=axes.ravel().tolist(), label="height [nm]", fraction=0.03, pad=0.02)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    return save_figure(fig, path)


def plot_error_vs_frame_rate(table: list, path, *, key: str = "rms_height_error_nm") -> Path:
    """Return ``path`` after plotting ``key`` against frame rate, one line per scan kind.

    Parameters
    ----------
    table : list of dict
        Rows with "scan", "frame_rate_hz" and ``key``.
    path : str or Path
    key : str

    Returns
    -------
    Path
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 3.6))
    for kind in dict.fromkeys(r["scan"] for r in table):
        rows = sorted((r for r in table if r["scan"] == kind), key=lambda r: r["frame_rate_hz"])
        ax.plot([r["frame_rate_hz"] for r in rows], [r[key] for r in rows], "o-", label=kind)
    from matplotlib.ticker import NullFormatter

    rates = sorted({r["frame_rate_hz"] for r in table})
    ax.set_xscale("log")
    ax.set_xticks(rates)
    ax.set_xticklabels([f"{v:.3g}" for v in rates])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("frame rate [frames/s]")
    ax.set_ylabel(key.replace("_nm", " [nm]").replace("_", " "))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
