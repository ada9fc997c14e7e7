"""Figures of the robustness analysis (matplotlib imported lazily, here only)."""
from __future__ import annotations

import math

from nanoscan.formats import save_figure
from nanoscan.robust.vary import PARAMETERS


def plot_stability_map(report, path):
    """Draw the stability map of a :class:`~nanoscan.robust.analysis.RobustReport` to ``path``.

    One panel per parameter pair: the stable region (filled) bounded by the ray-bisection points,
    the nominal point, and the one-parameter edges as dashed lines. A last panel shows the mu
    upper bound against frequency.

    Returns
    -------
    pathlib.Path
        The written file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(report.pairs)
    n = len(keys) + (1 if report.mu is not None else 0)
    cols = min(4, max(1, n))
    rows = max(1, math.ceil(n / cols))
    fig, axs = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.2 * rows), squeeze=False)
    flat = [a for r in axs for a in r]
    for ax, key in zip(flat, keys):
        p, q = key.split(",")
        pts = report.pairs[key] + report.pairs[key][:1]
        xs, ys = [pt[p] for pt in pts], [pt[q] for pt in pts]
        ax.fill(xs, ys, color="tab:green", alpha=0.25, label="stable")
        ax.plot(xs, ys, "-o", color="tab:green", ms=3)
        ax.plot([PARAMETERS[p]["nominal"]], [PARAMETERS[q]["nominal"]], "k+", ms=10, label="nominal")
        for name, line in ((p, ax.axvline), (q, ax.axhline)):
            iv = report.boundary[name]
            for v in (iv.low, iv.high):
                line(v, ls="--", lw=0.8, color="tab:red")
        if PARAMETERS[p]["log"]:
            ax.set_xscale("log")
        if PARAMETERS[q]["log"]:
            ax.set_yscale("log")
        ax.set_xlabel(p)
        ax.set_ylabel(q)
    if report.mu is not None:
        ax = flat[len(keys)]
        ax.semilogx(report.mu.freq_hz, report.mu.upper)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("mu upper bound (D-G)")
        ax.set_title(f"peak {report.mu.peak:.2f} at {report.mu.peak_hz:.0f} Hz", fontsize=9)
    for ax in flat[n:]:
        ax.set_visible(False)
    fig.suptitle(f"stability map on {report.stage_name}")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_front(rows, path):
    """Draw the tolerance x bandwidth front (``benchmarks/bench_robust_front.py`` rows) to ``path``.

    ``rows``: dicts with ``tolerance`` (f1 +-fraction), ``method`` and ``bandwidth_hz`` (nan where
    the design failed), ``passed`` and optionally ``mu``; one line per method, open markers where
    the box was not met, a star where mu < 1 (stability guaranteed over the box by the bound).

    Returns
    -------
    pathlib.Path
        The written file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for method in dict.fromkeys(r["method"] for r in rows):
        rs = sorted((r for r in rows if r["method"] == method), key=lambda r: r["tolerance"])
        x = [100 * r["tolerance"] for r in rs]
        y = [r["bandwidth_hz"] for r in rs]
        line, = ax.plot(x, y, "-", label=method)
        for xi, yi, r in zip(x, y, rs):
            mark = "*" if r.get("mu", float("inf")) < 1 else "o"
            ax.plot(xi, yi, mark, ms=11 if mark == "*" else 6, color=line.get_color(),
                    mfc=line.get_color() if r["passed"] else "none")
    ax.set_xlabel("f1 tolerance [+- %] (gains +-10 %)")
    ax.set_ylabel("|S| bandwidth [Hz]")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title("tolerance x bandwidth (filled: the box met; star: mu < 1)")
    return save_figure(fig, path)
