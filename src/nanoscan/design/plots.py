"""Figures of a design (matplotlib imported lazily, Agg backend): Fig. 12, 13 and 14 of the paper.

Each function takes a ``DesignResult`` and an output path, draws, saves and returns the path.
The data come from ``closed_loop_frf`` / ``coupling_frf``, which return plain arrays.
"""
from __future__ import annotations

import control as ct
import numpy as np

from nanoscan.formats.files import save_figure
from nanoscan.design.frequency import frf, loop_frf
from nanoscan.formats import AXES


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _truest(res):
    """Return (2x2 plant, name): the true stage if known, else the identified model."""
    if res.stage is not None:
        return res.stage.linear(), "true stage"
    return res.model, "identified model"


def coupling_frf(res, f_hz):
    """Return the open-loop 2x2 FRF G[:, a, b] = v_a/u_b at ``f_hz`` (exact for a stage) and its source name."""
    if res.stage is not None:
        return res.stage.frf(f_hz), "true stage"
    return frf(res.model, f_hz), "identified model"


def closed_loop_frf(res, f_hz):
    """Return (T, Gf): closed-loop r -> v (digital loop, ZOH + delay) and the open-loop plant FRF, (n, 2, 2)."""
    G2, _ = _truest(res)
    c = res.controller
    K2 = c.xy if c.is_mimo else ct.append(c.x, c.y)
    Gf, Kf = loop_frf(G2, K2, f_hz, fs_hz=res.fs_hz, delay_samples=res.delay_samples)
    L = Gf @ Kf
    return np.linalg.solve(np.eye(2)[None] + L, L), Gf


def _save(fig, path):
    return save_figure(fig, path, dpi=120)


def plot_weights(res, path):
    """Draw |W_bp| over the cross-coupling FRF it is tuned to, per axis (Fig. 12); return ``path``."""
    plt = _plt()
    f = np.logspace(2, np.log10(0.45 * res.fs_hz), 1500)
    G, src = coupling_frf(res, f)
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for i, (ax, a) in enumerate(zip(AXES, axs)):
        other = 1 - i
        W = res.weights[ax]
        wbp = np.abs(frf(W.w_bp, f)[:, 0, 0])
        a.loglog(f, np.abs(G[:, i, other]), "--", label=f"|G_{ax}{AXES[other]}| ({src})")
        a.loglog(f, wbp, "-", label=f"|W_bp{ax}| ({W.name})")
        a.set_xlabel("frequency [Hz]")
        a.set_title(f"({'ab'[i]}) {ax} loop: coupling from {AXES[other]}")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    axs[0].set_ylabel("magnitude [V/V]")
    fig.tight_layout()
    return _save(fig, path)


def plot_controllers(res, path):
    """Draw the Bode plot of the discrete controllers K_x, K_y (Fig. 13), or of the 2x2 entries; return ``path``."""
    plt = _plt()
    f = np.logspace(0, np.log10(0.499 * res.fs_hz), 1500)
    c = res.controller
    fig, (am, ap) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    if c.is_mimo:
        H = frf(c.xy, f)
        items = [(f"K[{AXES[i]},{AXES[j]}]", H[:, i, j]) for i in range(2) for j in range(2)]
    else:
        items = [("K_x", frf(c.x, f)[:, 0, 0]), ("K_y", frf(c.y, f)[:, 0, 0])]
    for (name, h), ls in zip(items, ("--", "-", ":", "-.")):
        am.loglog(f, np.abs(h), ls, label=name)
        ap.semilogx(f, np.degrees(np.unwrap(np.angle(h))), ls, label=name)
    am.set_ylabel("magnitude [V/V]")
    ap.set_ylabel("phase [deg]")
    ap.set_xlabel("frequency [Hz]")
    am.set_title(f"controllers ({res.method}, discrete at {res.fs_hz / 1e3:g} kHz)")
    for a in (am, ap):
        a.grid(True, which="both", alpha=0.3)
    am.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_closed_loop(res, path):
    """Draw open (normalized to unit DC gain) vs closed-loop 2x2 FRF magnitudes (Fig. 14); return ``path``."""
    plt = _plt()

    f = np.logspace(1, np.log10(0.45 * res.fs_hz), 1500)
    T, Gf = closed_loop_frf(res, f)
    G, src = coupling_frf(res, f)
    G0 = coupling_frf(res, [0.0])[0][0]
    fig, axs = plt.subplots(2, 2, figsize=(9, 6.5), sharex=True)
    for i in range(2):
        for j in range(2):
            a = axs[i, j]
            a.semilogx(f, 20 * np.log10(np.abs(G[:, i, j] / G0[j, j])), "--", label="open loop")
            a.semilogx(f, 20 * np.log10(np.abs(T[:, i, j])), "-", label="closed loop")
            a.set_title(f"r_{AXES[j]} -> v_{AXES[i]}")
            a.grid(True, which="both", alpha=0.3)
            if i == 1:
                a.set_xlabel("frequency [Hz]")
            if j == 0:
                a.set_ylabel("magnitude [dB]")
    axs[0, 0].legend(fontsize=8)
    fig.suptitle(f"open vs closed loop ({src}, {res.method}); open loop normalized to unit DC gain")
    fig.tight_layout()
    return _save(fig, path)
