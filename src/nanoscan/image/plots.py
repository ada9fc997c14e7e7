"""Figures of images: one image with scale bar and colour bar, panels of images, error vs frame rate.

matplotlib is imported lazily, inside the functions only (Agg backend; ``import nanoscan.image``
stays free of it); every figure is written
atomically (``nanoscan.formats.files.save_figure``). Images are drawn with Y up (row 0 at the bottom,
the raster's first line); Gwyddion draws the same GSF file with row 0 at the top.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nanoscan.formats import save_figure

#: Colour of invalid (NaN) pixels: a grey-blue that afmhot (black-red-yellow-white) never draws.
INVALID_COLOUR = "#8899aa"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def nice_length_m(span_m: float) -> float:
    """Return a 1, 2 or 5 x 10^k length [m] near a fifth of ``span_m`` for a scale bar.

    Parameters
    ----------
    span_m : float
        Width of the image [m].

    Returns
    -------
    float
        The largest such length not above span_m / 5.
    """
    target = span_m / 5
    k = math.floor(math.log10(target))
    for m in (5, 2, 1):
        if m * 10 ** k <= target:
            return m * 10 ** k
    return 10 ** k


def _length_label(length_m: float) -> str:
    return f"{length_m * 1e6:g} \u00b5m" if length_m >= 1e-6 else f"{length_m * 1e9:g} nm"


def _scale_bar(ax, ext, bar_m: float) -> None:
    """Draw a white bar ``bar_m`` long with its length, on a dark box, in the lower left of ``ax``."""
    from matplotlib.patches import Rectangle

    w, h = ext[1] - ext[0], ext[3] - ext[2]
    x0, y0, bar = ext[0] + 0.05 * w, ext[2] + 0.05 * h, bar_m * 1e6
    # the box keeps bar and label readable on bright and dark parts of the image alike
    ax.add_patch(Rectangle((x0 - 0.03 * w, y0 - 0.03 * h), bar + 0.06 * w, 0.15 * h, facecolor="black",
                           alpha=0.6, edgecolor="none"))
    ax.plot([x0, x0 + bar], [y0, y0], color="white", lw=3, solid_capstyle="butt")
    ax.text(x0 + bar / 2, y0 + 0.025 * h, _length_label(bar_m), color="white", ha="center", va="bottom",
            fontsize=8)
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])


def _draw(ax, image, vmin_nm=None, vmax_nm=None, title: str = ""):
    """Draw ``image`` on ``ax`` (in um, Y up) with a white scale bar; return the AxesImage."""
    dx, dy = image.pixel_m
    ext = [(image.x_m[0] - dx / 2) * 1e6, (image.x_m[-1] + dx / 2) * 1e6,
           (image.y_m[0] - dy / 2) * 1e6, (image.y_m[-1] + dy / 2) * 1e6]
    import matplotlib

    cmap = matplotlib.colormaps["afmhot"].with_extremes(bad=INVALID_COLOUR)   # NaN: no sample near, not a height
    im = ax.imshow(image.height_m * 1e9, origin="lower", extent=ext, cmap=cmap, vmin=vmin_nm, vmax=vmax_nm,
                   interpolation="nearest", aspect="equal")
    _scale_bar(ax, ext, nice_length_m(image.size_m[0]))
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
    lo = min(float(np.nanmin(im.height_m)) for im, _ in panels) * 1e9      # invalid pixels are NaN
    hi = max(float(np.nanmax(im.height_m)) for im, _ in panels) * 1e9
    fig, axes = plt.subplots(rows, columns, figsize=(3.6 * columns + 1.2, 3.5 * rows), squeeze=False)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    for ax, (image, caption) in zip(axes.ravel(), panels):
        last = _draw(ax, image, lo, hi, caption)
    height_in = 3.5 * rows             # room for the suptitle and two caption lines, in inches
    fig.subplots_adjust(left=0.04, right=0.84, top=1 - (0.8 if suptitle else 0.5) / height_in, bottom=0.03,
                        hspace=0.28, wspace=0.12)
    fig.colorbar(last, cax=fig.add_axes([0.88, 0.25, 0.025, 0.5]), label="height [nm]")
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
