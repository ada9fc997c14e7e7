"""The noise figure (paper Fig. 17): measured open-loop noise vs projected closed-loop position.

matplotlib is imported inside the function only; the figure is written atomically.
"""
from __future__ import annotations

from pathlib import Path

from nanoscan.formats.files import save_figure
from nanoscan.formats import AXES


def plot_noise(result, path, *, window_s: float = 0.2) -> Path:
    """Return ``path`` after drawing the noise figure of ``result`` (a NoiseResult) there.

    Top: the open-loop sensor reading at rest; bottom: the projected closed-loop position
    and, dotted, the simulated true position; each with its sigma. ``window_s`` seconds
    after the settling part are shown (the sigmas are over the whole record).

    Parameters
    ----------
    result : NoiseResult
        The analysis (with its records).
    path : str or Path
        The image file (written atomically; format from the suffix).
    window_s : float
        Length of the time window shown [s].

    Returns
    -------
    Path
        ``path``.
    """
    # matplotlib imported lazily: only where a figure is drawn, so `import nanoscan.noise` stays light
    import matplotlib

    matplotlib.use("Agg", force=False)
    # pyplot after the backend is chosen
    import matplotlib.pyplot as plt

    i = AXES.index(result.axis)
    k0 = result.settle_samples
    k1 = min(result.t.size, k0 + max(1, int(round(window_s * result.fs_hz))))
    t = (result.t[k0:k1] - result.t[k0]) * 1e3
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, sharey=True)
    a0.plot(t, result.measured_m[k0:k1, i] * 1e9, lw=0.6, color="C0")
    a0.set_title(f"measured, open loop at rest: sigma = {result.measured_sigma_m * 1e9:.2f} nm", fontsize=10)
    a1.plot(t, result.projected_m[k0:k1, i] * 1e9, lw=0.8, color="C1",
            label=f"projected (Sec. 7), sigma = {result.projected_sigma_m * 1e9:.2f} nm")
    a1.plot(t, result.true_m[k0:k1, i] * 1e9, ":", lw=0.8, color="C2",
            label=f"simulated true position, sigma = {result.true_sigma_m * 1e9:.2f} nm")
    a1.set_title("closed loop: actual position", fontsize=10)
    a1.legend(loc="upper right", fontsize=8)
    for ax in (a0, a1):
        ax.set_ylabel(f"{result.axis.upper()} [nm]")
        ax.grid(True, alpha=0.3)
        for s in (-3, 3):
            ax.axhline(s * (result.measured_sigma_m if ax is a0 else result.projected_sigma_m) * 1e9,
                       color="k", lw=0.6, ls="--")
    a1.set_xlabel("time [ms]")
    fig.suptitle(f"{result.axis.upper()} noise: resolution 6 sigma = {result.resolution_m * 1e9:.1f} nm, "
                 f"{result.supported_lines} lines over {result.range_m * 1e6:g} um (dashed: +-3 sigma)", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)
