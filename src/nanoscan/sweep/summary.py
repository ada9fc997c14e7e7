"""Summary of a sweep's table: plots (metric vs parameter, heat maps of 2-D grids) and a small HTML page.

matplotlib is imported lazily, inside the plotting functions (Agg backend): reading a table needs none of it.
"""
from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from nanoscan.formats import save_figure, write_text_atomic
from nanoscan.robust.montecarlo import summarize
from nanoscan.sweep.spec import Spec, grid_shape

PLOTTED = (("y_line_rms_nm", "Y line RMS [nm] (Table 1)"), ("x_rms_nm", "X tracking RMS [nm]"))


def _columns(table) -> dict:
    return {name: table[name].to_pylist() for name in table.column_names}


def _numeric(values) -> np.ndarray:
    return np.array([math.nan if v is None else float(v) for v in values])


def plot_metric_vs_parameters(spec: Spec, table, path) -> Path:
    """Draw each plotted metric against each numeric parameter (diverged/failed points in red)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = _columns(table)
    params = [p for p in spec.parameters if all(isinstance(v, (int, float)) or v is None for v in cols[p])]
    n = max(1, len(params))
    fig, axs = plt.subplots(len(PLOTTED), n, figsize=(3.6 * n, 3.0 * len(PLOTTED)), squeeze=False)
    bad = np.array([bool(d) or bool(e) for d, e in zip(cols["diverged"], cols["error"])])
    for r, (metric, label) in enumerate(PLOTTED):
        y = _numeric(cols[metric])
        for c, p in enumerate(params):
            x = _numeric(cols[p])
            ax = axs[r][c]
            ax.semilogy(x[~bad], y[~bad], ".", ms=4, label="ok")
            if bad.any():
                top = np.nanmax(y[~bad]) if (~bad).any() else 1.0
                ax.semilogy(x[bad], np.full(bad.sum(), top * 2), "rx", ms=4, label="diverged/failed")
            ax.set_xlabel(p)
            ax.set_ylabel(label)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_heatmap(spec: Spec, table, path, metric: str = "y_line_rms_nm") -> Path | None:
    """Draw ``metric`` over a 2-D grid as a heat map (log colour; failed cells blank); None if not 2-D."""
    shape = grid_shape(spec)
    if len(shape) != 2:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (p, pv), (q, qv) = [(k, v["values"]) for k, v in spec.parameters.items()]
    cols = _columns(table)
    Z = np.full(shape, np.nan)
    for i, pt in enumerate(cols["point"]):
        a, b = np.unravel_index(pt, shape)
        Z[a, b] = np.nan if cols["diverged"][i] or cols["error"][i] else cols[metric][i]
    fig, ax = plt.subplots(figsize=(6, 4.5))
    im = ax.imshow(np.log10(Z.T), origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(pv)), [str(v) for v in pv], rotation=45)
    ax.set_yticks(range(len(qv)), [str(v) for v in qv])
    ax.set_xlabel(p)
    ax.set_ylabel(q)
    fig.colorbar(im, ax=ax, label=f"log10 {metric} (blank: diverged/failed)")
    fig.tight_layout()
    return save_figure(fig, path)


def write_summary(spec: Spec, table, out, *, plots: bool = True) -> dict:
    """Write ``summary.html`` (and the plots) into ``out``; return the summary dict.

    Returns
    -------
    dict
        :func:`nanoscan.robust.montecarlo.summarize` of the rows without error, plus ``failed``
        (rows with an error) and the written files.
    """
    out = Path(out)
    cols = _columns(table)
    rows = [dict(zip(cols, vals)) for vals in zip(*cols.values())] if cols else []
    ok = [r for r in rows if not r["error"]]
    summ = summarize(ok)
    summ["failed"] = len(rows) - len(ok)
    files = []
    if plots and rows:
        files.append(plot_metric_vs_parameters(spec, table, out / "metric_vs_parameter.png"))
        hm = plot_heatmap(spec, table, out / "heatmap.png")
        if hm is not None:
            files.append(hm)
    summ["files"] = [str(f) for f in files]
    write_text_atomic(out / "summary.html", _html(spec, summ, rows, files))
    return summ


def _html(spec: Spec, summ: dict, rows: list, files: list) -> str:
    esc = html.escape
    stats = "".join(f"<tr><td>{esc(k)}</td><td>{esc(_fmt(v))}</td></tr>" for k, v in summ.items() if k != "files")
    errors = [r for r in rows if r["error"]][:20]
    err = "".join(f"<tr><td>{r['point']}</td><td>{esc(r['error'])}</td></tr>" for r in errors)
    imgs = "".join(f'<p><img src="{esc(Path(f).name)}" alt="{esc(Path(f).stem)}"></p>' for f in files)
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>sweep {esc(spec.doc['name'])}</title></head>"
            f"<body><h1>Sweep {esc(spec.doc['name'])}</h1><p>spec hash {spec.hash}, {len(rows)} points, mode "
            f"{esc(spec.doc['mode'])}</p><table>{stats}</table>{imgs}"
            f"<h2>Failed points (first 20)</h2><table>{err}</table></body></html>\n")


def _fmt(v) -> str:
    if isinstance(v, dict):
        return ", ".join(f"{k} {x:.4g}" for k, x in v.items())
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
