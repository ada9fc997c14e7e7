"""Figures of tracking: the ILC convergence and the XY raster of every method at one rate.

matplotlib is imported lazily, inside the functions only (Agg backend); figures are written atomically.
For the report: ``runs = beyond_runs(...)``; ``plot_ilc_convergence(runs["ilc"], path)``;
``plot_methods_xy({m: runs[m][270] for m in runs}, path)``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from nanoscan.formats.files import save_figure

LABELS = {"open": "open loop", "none": "H-inf", "inversion": "H-inf + inversion", "ilc": "H-inf + ILC"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def plot_ilc_convergence(ilc_runs: dict, path) -> Path:
    """Return ``path`` after drawing the measured error per ILC iteration, one curve per rate.

    Parameters
    ----------
    ilc_runs : dict
        {rate_hz: TrackResult} of ``feedforward="ilc"`` runs (``beyond_runs(...)["ilc"]``).
    path : str or Path
        Figure file (PNG/PDF/SVG by suffix).

    Returns
    -------
    Path
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), constrained_layout=True)
    for rate, tr in ilc_runs.items():
        hist = tr.learned.history["error_history_nm"] if tr.learned is not None else []
        it = np.arange(len(hist))
        axes[0].semilogy(it, [h["x_repeatable"] for h in hist], "o-", label=f"{float(rate):g} Hz")
        axes[1].semilogy(it, [h["y_repeatable"] for h in hist], "o-", label=f"{float(rate):g} Hz")
    for ax, name in zip(axes, ("X", "Y")):
        ax.set_xlabel("ILC iteration (0: model inverse alone)")
        ax.set_ylabel(f"repeatable {name} error, sensor [nm]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("ILC convergence: line-periodic error the sensor sees, per iteration")
    return save_figure(fig, path)


def plot_methods_xy(scans: dict, path, *, lines_shown: int = 4) -> Path:
    """Return ``path`` after drawing X-Y of a few mid-scan lines (true motion) for each method.

    Parameters
    ----------
    scans : dict
        {method: TrackResult or ScanResult} at one rate (methods "open", "none", "inversion", "ilc").
    path : str or Path
        Figure file.
    lines_shown : int
        Lines drawn from the middle of the scan.

    Returns
    -------
    Path
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(scans), figsize=(3.2 * len(scans), 3.4), sharey=True, constrained_layout=True,
                             squeeze=False)
    for ax, (method, obj) in zip(axes[0], scans.items()):
        res = getattr(obj, "scan", obj)
        r = res.raster
        mid = r.lines // 2
        for k in range(mid, mid + lines_shown):
            sel = (r.line == k) & r.x_central
            ax.plot(r.reference[sel, 0] * 1e6, r.reference[sel, 1] * 1e9, "k--", lw=0.6)
            ax.plot(res.position[sel, 0] * 1e6, res.position[sel, 1] * 1e9, lw=0.9)
        m = res.metrics
        ax.set_title(f"{LABELS.get(method, method)}\nX {m.x_rms_true * 1e9:.1f} nm, Y {m.y_line_rms_true * 1e9:.2f} nm",
                     fontsize=9)
        ax.set_xlabel("X [um]")
    axes[0][0].set_ylabel("Y [nm] (true)")
    rate = getattr(next(iter(scans.values())), "scan", next(iter(scans.values()))).raster.rate_hz
    fig.suptitle(f"XY raster at {rate:g} Hz, central 90 %, reference dashed")
    return save_figure(fig, path)
