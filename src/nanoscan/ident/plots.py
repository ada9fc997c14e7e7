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


_SUPERSCRIPT = str.maketrans("0123456789-", "\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079\u207b")


def _decade_label(x, _pos=None) -> str:
    """Return '10' with the exponent in superscript digits at a decade, '' elsewhere.

    The label of matplotlib's log axes without mathtext, whose first use (parsing its
    grammar, loading its fonts) cost more than the rest of the tick labels.
    """
    if not x > 0:
        return ""
    e = int(round(np.log10(x)))
    return "10" + str(e).translate(_SUPERSCRIPT) if np.isclose(x, 10.0 ** e) else ""


def _log_grid(ax, lo: float, hi: float, alpha: float, axis: str = "x") -> None:
    """Grid a log axis spanning [lo, hi]: major and minor lines, decade labels.

    Over two decades or more, the minor grid (2-9 in each decade) is one line collection and
    the minor ticks are off: matplotlib builds minor ticks one by one, five artists each, on
    every panel at every draw, most of the fit figure's cost. Same lines, same style as the
    major grid; only the small minor tick marks on the axis are gone. Decades are labelled
    by :func:`_decade_label`. A narrower span keeps matplotlib's minor ticks and labels (its
    labels are then on minor ticks).
    """
    from matplotlib import rcParams  # imported lazily: figures only
    from matplotlib.collections import LineCollection  # imported lazily: figures only
    from matplotlib.ticker import NullLocator  # imported lazily: figures only

    if not (lo > 0 and hi >= 100 * lo):
        ax.grid(True, which="both", alpha=alpha)
        return
    ax.grid(True, which="major", alpha=alpha)
    which = ax.xaxis if axis == "x" else ax.yaxis
    which.set_minor_locator(NullLocator())
    which.set_major_formatter(_decade_label)

    decades = np.arange(np.floor(np.log10(lo)), np.ceil(np.log10(hi)) + 1)
    v = (10.0 ** decades[:, None] * np.arange(2, 10)[None, :]).ravel()
    v = v[(v >= lo / 10) & (v <= hi * 10)]      # beyond the data's decades: clipped by the axes
    if axis == "x":
        segs, transform = [((x, 0.0), (x, 1.0)) for x in v], ax.get_xaxis_transform()
    else:
        segs, transform = [((0.0, y), (1.0, y)) for y in v], ax.get_yaxis_transform()
    ax.add_collection(LineCollection(segs, transform=transform, colors=rcParams["grid.color"],
                                     linewidths=rcParams["grid.linewidth"], linestyles=rcParams["grid.linestyle"],
                                     alpha=alpha, zorder=1.5), autolim=False)


def model_frf(sys, freq_hz) -> np.ndarray:
    """Return the (K, p, m) response of a continuous model at ``freq_hz`` [Hz].

    A model with state-space arrays (``StateArrays``, a python-control ``StateSpace``) is
    evaluated as D + C (sI - A)^-1 B with numpy; any other python-control LTI by calling it.

    Parameters
    ----------
    sys : StateArrays or control.LTI
        A continuous model (time in s).
    freq_hz : array_like, shape (K,)
        Frequencies [Hz].

    Returns
    -------
    ndarray, shape (K, p, m)
        The complex response.
    """
    s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
    if all(hasattr(sys, k) for k in ("A", "B", "C", "D")):
        A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
        n = A.shape[0]
        if n == 0:  # a static gain
            return np.broadcast_to(D.astype(complex), (s.size,) + D.shape).copy()
        X = np.linalg.solve(s[:, None, None] * np.eye(n) - A, np.broadcast_to(B, (s.size,) + B.shape))
        return D + C @ X
    resp = sys(s)
    resp = np.asarray(resp, dtype=complex)
    if resp.ndim == 1:  # SISO evaluated on an array
        return resp[:, None, None]
    return np.transpose(resp, (2, 0, 1))


def _fit_frf(result, which: str, freq_hz) -> np.ndarray:
    """Return the (K, 2, 2) response of the subspace or final fit, from its modal form if known."""
    md = result.subspace_modal if which == "subspace" else result.modal
    if md is not None:
        return md.frf(2j * np.pi * np.asarray(freq_hz, dtype=float) / md.w0)
    return model_frf(result.subspace_model if which == "subspace" else result.model, freq_hz)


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
    curves.append(("subspace", _fit_frf(result, "subspace", f), dict(ls=":", color="tab:orange", lw=1.3)))
    if result.refined:
        curves.append(("refined", _fit_frf(result, "final", f), dict(ls="-", color="tab:blue", lw=1.0)))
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
        # y given: the title is not placed by measuring the axis below it at every draw
        axes[0, col].set_title(f"G_{ab} = v_{ab[0]} / u_{ab[1]}  (fit {result.fit_percent[ab]:.1f} %)", y=1.0)
        axes[1, col].set_xlabel("frequency [Hz]")
        for r in range(2):
            _log_grid(axes[r, col], f[0], f[-1], alpha=0.3, axis="x")
            if result.fmin_hz > f[0] or result.fmax_hz < f[-1]:
                axes[r, col].axvspan(result.fmin_hz, result.fmax_hz, color="0.92", zorder=-1)
        axes[1, col].set_ylim(-185, 185)
        axes[1, col].set_yticks([-180, -90, 0, 90, 180])
    axes[0, 0].set_ylabel("magnitude [dB]")
    axes[1, 0].set_ylabel("phase [deg]")
    axes[0, 0].legend(loc="lower left", fontsize=8)
    band = "" if (result.fmin_hz <= f[0] and result.fmax_hz >= f[-1]) else " (shaded: fitted band)"
    fig.suptitle(f"Identified model, order {result.order}{band}")
    # fixed margins, not tight_layout: its layout passes (and the draw that savefig then adds
    # for a figure with a layout engine) were most of this figure's cost (issue 11 item 6)
    fig.subplots_adjust(left=0.045, right=0.99, bottom=0.085, top=0.875, wspace=0.2, hspace=0.1)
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
    _log_grid(ax, float(np.min(sv / sv[0])), 1.0, alpha=0.3, axis="y")
    ax.legend()
    fig.subplots_adjust(left=0.11, right=0.975, bottom=0.12, top=0.91)  # fixed margins: see plot_frf_fit
    return save_figure(fig, path)
