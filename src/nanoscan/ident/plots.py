"""Figures of the identification: data vs fits (the paper's Fig. 6 / 11) and the singular values.

matplotlib is imported inside the functions (Agg backend), so ``import nanoscan`` stays fast.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from nanoscan.formats import CHANNELS, save_figure
from nanoscan.formats.frf_csv import INDEX as _INDEX
from nanoscan.ident.subspace import order_threshold


# matplotlib is imported lazily, only where figures are drawn.
def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def model_frf(sys, freq_hz) -> np.ndarray:
    """Return the (K, p, m) response of a continuous python-control model at ``freq_hz`` [Hz].

    Parameters
    ----------
    sys : control.LTI
        A continuous model (time in s).
    freq_hz : array_like, shape (K,)
        Frequencies [Hz].

    Returns
    -------
    ndarray, shape (K, p, m)
        The complex response.
    """
    resp = sys(2j * np.pi * np.asarray(freq_hz, dtype=float))
    resp = np.asarray(resp, dtype=complex)
    if resp.ndim == 1:  # SISO evaluated on an array
        return resp[:, None, None]
    return np.transpose(resp, (2, 0, 1))


def plot_frf_fit(result, frf, path, *, design_models=None) -> Path:
    """Write the data-vs-fit figure to ``path`` (PNG/PDF/SVG by suffix); return the path.

    Magnitude [dB] and phase [deg, wrapped to (-180, 180]] of each channel G_xx, G_xy, G_yx, G_yy over the FRF's
    frequencies: measured (dots), subspace fit (dotted), refined fit (solid) and, on the
    direct channels, the 2nd-order design models (dash-dot) if given (``{"x": ss, "y": ss}``).

    Parameters
    ----------
    result : IdentResult
        The identification.
    frf : FRF
        The measured FRF it was fitted to.
    path : str or os.PathLike
        The figure file (written atomically).
    design_models : dict, optional
        {"x": ss, "y": ss} from :func:`nanoscan.ident.reduce_to_design`.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    OutputError
        ``path`` cannot be written (see :func:`nanoscan.formats.save_figure`).
    """
    plt = _plt()
    f = frf.freq_hz
    curves = [("measured", frf.G, dict(ls="none", marker=".", ms=1.5, color="0.35"))]
    curves.append(("subspace", model_frf(result.subspace_model, f), dict(ls=":", color="tab:orange", lw=1.3)))
    if result.refined:
        curves.append(("refined", model_frf(result.model, f), dict(ls="-", color="tab:blue", lw=1.0)))
    fig, axes = plt.subplots(2, 4, figsize=(15, 6.5), sharex=True)
    for col, ab in enumerate(CHANNELS):
        a, b = _INDEX[ab]
        for name, G, style in curves:
            g = G[:, a, b]
            with np.errstate(divide="ignore"):
                axes[0, col].semilogx(f, 20 * np.log10(np.abs(g)), label=name, **style)
            axes[1, col].semilogx(f, np.degrees(np.angle(g)), **style)
        if design_models is not None and a == b:
            ax = "xy"[a]
            g = model_frf(design_models[ax], f)[:, 0, 0]
            st = dict(ls="-.", color="tab:green", lw=1.2)
            axes[0, col].semilogx(f, 20 * np.log10(np.abs(g)), label="2nd order", **st)
            axes[1, col].semilogx(f, np.degrees(np.angle(g)), **st)
        axes[0, col].set_title(f"G_{ab} = v_{ab[0]} / u_{ab[1]}  (fit {result.fit_percent[ab]:.1f} %)")
        axes[1, col].set_xlabel("frequency [Hz]")
        for r in range(2):
            axes[r, col].grid(True, which="both", alpha=0.3)
            if result.fmin_hz > f[0] or result.fmax_hz < f[-1]:
                axes[r, col].axvspan(result.fmin_hz, result.fmax_hz, color="0.92", zorder=-1)
        axes[1, col].set_ylim(-185, 185)
        axes[1, col].set_yticks([-180, -90, 0, 90, 180])
    axes[0, 0].set_ylabel("magnitude [dB]")
    axes[1, 0].set_ylabel("phase [deg]")
    axes[0, 0].legend(loc="lower left", fontsize=8)
    band = "" if (result.fmin_hz <= f[0] and result.fmax_hz >= f[-1]) else " (shaded: fitted band)"
    fig.suptitle(f"Identified model, order {result.order}{band}")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_singular_values(result, path) -> Path:
    """Write the singular-value plot used for the order choice to ``path``; return the path.

    Parameters
    ----------
    result : IdentResult
        The identification (its singular values and order).
    path : str or os.PathLike
        The figure file (written atomically).

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    plt = _plt()
    sv = np.asarray(result.singular_values, dtype=float)
    n = np.arange(1, sv.size + 1)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.semilogy(n, sv / sv[0], "o-", ms=3, lw=0.8)

    ax.axvline(result.order + 0.5, color="tab:red", ls="--", lw=1, label=f"order {result.order}")
    ax.axhline(order_threshold(sv) / sv[0], color="0.5", ls=":", lw=1, label="3 x noise floor (auto rule)")
    ax.set_xlabel("index n")
    ax.set_ylabel("sigma_n / sigma_1")
    ax.set_title("Subspace singular values (the order is where they meet the noise floor)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path)
