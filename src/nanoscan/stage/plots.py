"""Figures of a stage (matplotlib imported lazily)."""
from __future__ import annotations

import numpy as np

from nanoscan.formats.files import save_figure


def plot_stage_frf(stage, path, *, fmin_hz=10.0, fmax_hz=10e3, points=1500, measured=None, fmin=None, fmax=None):
    """Write the 2x2 magnitude/phase plot of the stage's exact FRF (paper Fig. 6) to ``path``.

    Parameters
    ----------
    stage : Stage
        The stage.
    path : str or os.PathLike
        Output image (written atomically; format from the suffix).
    fmin_hz, fmax_hz : float, optional
        Frequency span [Hz] (default 10 Hz - 10 kHz); ``fmin`` / ``fmax`` are the older names.
    points : int, optional
        Log-spaced frequencies.
    measured : FRF, optional
        A measured response drawn over the model (dots).

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    import matplotlib  # lazily: only where figures are drawn
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazily, as matplotlib

    f = np.geomspace(fmin if fmin is not None else fmin_hz, fmax if fmax is not None else fmax_hz, points)
    G = stage.frf(f)
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    names = {(0, 0): "G_xx = v_x/u_x", (0, 1): "G_xy = v_x/u_y", (1, 0): "G_yx = v_y/u_x", (1, 1): "G_yy = v_y/u_y"}
    for b in range(2):
        ax_m, ax_p = axes[0, b], axes[1, b]
        for a, style in ((b, "-"), (1 - b, "-")):
            lab = names[(a, b)]
            ax_m.semilogx(f, 20 * np.log10(np.abs(G[:, a, b])), style, lw=1.2, label=lab + " (model)")
            ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(G[:, a, b]))), style, lw=1.2, label=lab)
            if measured is not None:
                g = measured.G[:, a, b]
                ax_m.semilogx(measured.freq_hz, 20 * np.log10(np.abs(g)), ".", ms=2, alpha=0.5, label=lab + " (measured)")
        ax_m.set_title(f"input u_{'xy'[b]}")
        ax_m.set_ylabel("magnitude [dB]")
        ax_p.set_ylabel("phase [deg]")
        ax_p.set_xlabel("frequency [Hz]")
        ax_m.grid(True, which="both", alpha=0.3)
        ax_p.grid(True, which="both", alpha=0.3)
        ax_m.legend(fontsize=7)
    fig.suptitle(f"Stage {stage.name}: open-loop frequency responses")
    fig.tight_layout()
    return save_figure(fig, path)
