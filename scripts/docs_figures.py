"""Regenerate the tables and sentences of figures in docs/ from runs of the tool (``make docs-figures``).

A generated region of a markdown file sits between two HTML comments::

    <!-- figures:robust-boundaries -->
    ... generated text ...
    <!-- /figures -->

Every region has a generator here (``FIGURES``) that runs the tool through its library (the same
calls the CLI makes, the controller going through its JSON file as on the command line) and
returns the region's text. Each number of that text is recorded with its raw value and the format
it is printed in, so ``check`` can tell whether the figure in the doc still stands for what the
tool computes: a printed ``2.09`` stands for [2.085, 2.095], and the check fails when the tool's
value leaves that interval (the stated rounding, no wider). Timings are printed but not checked.

    PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/docs_figures.py          # rewrite
    PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/docs_figures.py --check  # compare only
    ... scripts/docs_figures.py --only robust-mu --list

``tests/test_docs_figures.py`` runs ``check`` on every region (slow-marked where the run is slow).
"""
from __future__ import annotations

import argparse
import functools
import math
import re
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
REGION = re.compile(r"(<!-- figures:(?P<name>[a-z0-9-]+) -->\n)(?P<body>.*?)(<!-- /figures -->)", re.S)
_MARK = "\x00{}\x00"
_TOKEN = re.compile("\x00(\\d+)\x00")
_NUMBER = r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|inf)"
#: the seeds a seed-dependent figure's spread is stated over
SPREAD_SEEDS = (0, 1, 2, 3, 4)


# --------------------------------------------------------------------------------------------------
# Recorded numbers and the comparison with the stated rounding
# --------------------------------------------------------------------------------------------------

@dataclass
class Text:
    """Builds a region's text; ``t(value, fmt)`` inserts a number and records its raw value."""

    values: list = field(default_factory=list)

    def __call__(self, value: float, fmt: str, *, check: bool = True) -> str:
        """Return a placeholder for ``format(value, fmt)``; ``check=False`` for timings."""
        self.values.append((float(value), fmt, check))
        return _MARK.format(len(self.values) - 1)

    def render(self, template: str) -> str:
        """Return ``template`` with every placeholder replaced by its printed number."""
        return _TOKEN.sub(lambda m: format(self.values[int(m.group(1))][0], self.values[int(m.group(1))][1]),
                          template)


@dataclass(frozen=True)
class Figure:
    """A generated region: its text template and the numbers in it."""

    template: str
    text: Text

    def render(self) -> str:
        return self.text.render(self.template)


def half_unit(printed: str, fmt: str = "") -> float:
    """Return half a unit in the last digit the format keeps (``'2.09'`` -> 0.005, ``'3037'`` -> 0.5).

    For a ``g`` format that is the last significant digit it keeps even where it strips trailing
    zeros (``format(2.1, '.3g')`` is ``'2.1'`` and stands for [2.095, 2.105]).
    """
    shown = float(printed)
    if fmt.endswith("g") and shown != 0 and math.isfinite(shown):
        digits = int(fmt.strip(".g") or 6)
        return 0.5 * 10.0 ** (math.floor(math.log10(abs(shown))) - digits + 1)
    mant, _, exp = printed.lower().partition("e")
    decimals = len(mant.split(".")[1]) if "." in mant else 0
    return 0.5 * 10.0 ** (-decimals) * 10.0 ** (int(exp) if exp else 0)


def compare(figure: Figure, doc_body: str) -> list:
    """Return the disagreements (one line each) between a doc region's text and a fresh ``figure``.

    The text between numbers must be the same; each checked number of the doc must stand, at its
    printed rounding, for the fresh raw value: |raw - printed| <= half a unit in its last digit.
    """
    parts = _TOKEN.split(figure.template)
    literals, idx = parts[0::2], [int(i) for i in parts[1::2]]
    pattern = "".join(re.escape(lit) + (_NUMBER if k < len(idx) else "") for k, lit in enumerate(literals))
    m = re.fullmatch(pattern, doc_body, re.S)
    if m is None:
        return [f"the text differs from what the tool prints now:\n--- doc\n{doc_body}--- tool\n{figure.render()}"]
    bad = []
    for k, i in enumerate(idx):
        raw, fmt, check = figure.text.values[i]
        printed = m.group(k + 1)
        try:
            shown = float(printed)
        except ValueError:
            bad.append(f"{printed!r} is not a number (the tool prints {format(raw, fmt)})")
            continue
        tol = half_unit(printed, fmt)
        if check and not abs(raw - shown) <= tol * (1 + 1e-9) + 1e-12 * abs(raw):
            bad.append(f"doc {printed} vs tool {raw:.6g} (printed {format(raw, fmt)}): beyond the rounding +-{tol:g}")
    return bad


def regions(path: Path) -> dict:
    """Return {name: body} of the generated regions of the markdown file ``path``."""
    return {m.group("name"): m.group("body") for m in REGION.finditer(path.read_text())}


def rewrite(path: Path, name: str, body: str) -> bool:
    """Replace region ``name`` of ``path`` by ``body``; return whether the file changed."""
    old = path.read_text()
    new, n = REGION.subn(lambda m: m.group(1) + body + m.group(4) if m.group("name") == name else m.group(0), old)
    if n == 0 or name not in regions(path):
        raise KeyError(f"{path.name}: no region <!-- figures:{name} -->")
    if new != old:
        path.write_text(new)
    return new != old


# --------------------------------------------------------------------------------------------------
# The runs (cached: one design, one robustness record per process)
# --------------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def stage():
    from nanoscan.stage import load
    return load("yong2009")


@functools.lru_cache(maxsize=None)
def paper_controller():
    """The paper design as ``nanoscan design yong2009 --weights paper --out c.json`` leaves it (JSON round trip).

    The round trip matters: the mu bound of the in-memory controller and of its file differ in the
    third digit (1.610 vs 1.603 on 06f2bcf), and the docs quote what the CLI prints.
    """
    from nanoscan.formats import controller_json as controller_file
    from nanoscan.design import design_stage
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "controller.json"
        controller_file.save(design_stage(stage(), weights="paper").controller, path)
        return controller_file.load(path)


@functools.lru_cache(maxsize=None)
def robust_report():
    """``nanoscan robust controller.json --stage yong2009`` (every parameter, pairs, mu over +-10 %)."""
    from nanoscan.robust import robustness
    return robustness(stage(), paper_controller())


@functools.lru_cache(maxsize=None)
def report_section(seed: int) -> dict:
    """``robust.report_section`` as ``reproduce`` runs it on the paper design (200 points)."""
    from nanoscan.robust import report_section as section
    return section(stage(), paper_controller(), seed=seed)


@functools.lru_cache(maxsize=None)
def mu(f1_range: float, gain_range: float):
    from nanoscan.robust import mu_bound
    return mu_bound(stage(), paper_controller(), f1_range=f1_range, gain_range=gain_range)


# --------------------------------------------------------------------------------------------------
# Generators: one per region, each returns a Figure
# --------------------------------------------------------------------------------------------------

def _interval(t: Text, iv, fmt: str) -> str:
    lo = f"<= {t(iv.low, 'g')}" if iv.low_limited else t(iv.low, fmt)     # a bracket end: exact
    hi = f">= {t(iv.high, 'g')}" if iv.high_limited else t(iv.high, fmt)
    return f"{lo} .. {hi}"


def _disk_line(t: Text, side: str, d: dict) -> str:
    m = d["multiloop"]
    lat = ", ".join(f"{ax} {t(v.gain_db, '.2f')} dB / {t(v.phase_deg, '.1f')} deg" for ax, v in d["loop_at_a_time"].items())
    return (f"  disk margin at plant {side}: {t(m.gain_db, '.2f')} dB, {t(m.phase_deg, '.1f')} deg "
            f"(at {t(m.freq_hz, '.0f')} Hz; loop-at-a-time {lat})")


def _boundary_line(t: Text, iv) -> str:
    if iv.name == "extra_delay_samples":
        return f"  stable for extra delay {_interval(t, iv, '.3g')} samples"
    label = {"f1_scale": "f1", "damping_scale": "damping", "gain_x_scale": "X gain", "gain_y_scale": "Y gain"}[iv.name]
    return f"  stable for {label} x {_interval(t, iv, '.3g')}"


def robust_cli() -> Figure:
    """docs/robustness.md: what ``nanoscan robust controller.json --stage yong2009`` prints."""
    rep, t = robust_report(), Text()
    lines = [f"robustness on {rep.stage_name}"]
    lines += [_disk_line(t, side, d) for side, d in rep.disk.items()]
    for ax, c in rep.classical.items():
        lines.append(f"  classical {ax} (other loop closed): GM {t(c['gain_margin_db'], '.2f')} dB, "
                     f"PM {t(c['phase_margin_deg'], '.1f')} deg")
    lines += [_boundary_line(t, iv) for iv in rep.boundary.values()]
    for k, pts in rep.pairs.items():
        w = min(pts, key=lambda p: p["t"])
        lines.append(f"  pair {k}: boundary at {t(w['t'], '.2f')} of the one-parameter edges "
                     f"(worst direction {t(w['angle_deg'], '.0f')} deg)")
    r = rep.mu.ranges
    lines.append(f"  mu upper bound (D-G) for f1 +-{r['f1_scale'] * 100:g} %, gains +-{r['gain_scale'] * 100:g} %: "
                 f"{t(rep.mu.peak, '.3f')} at {t(rep.mu.peak_hz, '.0f')} Hz "
                 f"({'robustly stable' if rep.mu.peak < 1 else 'not guaranteed'} over that box)")
    if t.render("\n".join(lines)) != rep.text():
        raise AssertionError("robust_cli no longer prints what RobustReport.text() prints; update the generator")
    # shown: every line but the pairs, of which only the one with the lowest worst_t
    pair_lines = [i for i, line in enumerate(lines) if line.startswith("  pair ")]
    worst = pair_lines[min(range(len(rep.pairs)), key=lambda k: min(p["t"] for p in list(rep.pairs.values())[k]))]
    shown = lines[:pair_lines[0]] + [lines[worst], "  ..."] + lines[pair_lines[-1] + 1:]
    total = sum(rep.timing_s.values())
    template = ("```\n$ nanoscan robust controller.json --stage yong2009 --map robust_map.png\n" + "\n".join(shown)
                + f"\n```\n\n(The paper design, `design yong2009 --weights paper`; {t(total, '.0f', check=False)} s "
                  "on one core when this was generated.)")
    return Figure(template + "\n", t)


def robust_boundaries() -> Figure:
    """docs/robustness.md: bisection against the dense grid of ``benchmarks/bench_robust.py``."""
    import time

    from nanoscan.robust.boundary import boundary, grid_boundary
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_robust import GRIDS
    t, rows, ratios = Text(), [], []
    timing = {}
    for name, grid in GRIDS.items():
        t0 = time.perf_counter()
        iv = boundary(stage(), paper_controller(), name, rel_tol=1e-4)
        t1 = time.perf_counter()
        lo, hi = grid_boundary(stage(), paper_controller(), name, grid)
        timing[name] = (iv.evaluations, grid.size, t1 - t0, time.perf_counter() - t1)
        ratios.append(grid.size / iv.evaluations)
        fmt = ".3f" if name == "extra_delay_samples" else ".4f"
        glo = f"({grid[0]:g})" if lo <= grid[0] else t(lo, fmt)
        rows.append(f"| {name} | {_interval(t, iv, fmt)} | {glo} .. {t(hi, fmt)} |")
    ev, n, tb, tg = timing["f1_scale"]
    template = ("Checks: `benchmarks/bench_robust.py` against a dense grid of eigenvalue checks — same edges within\n"
                f"the grid spacing, {t(min(ratios), '.0f')}-{t(max(ratios), '.0f')}x fewer eigenvalue problems "
                f"(f1: {t(ev, '.0f')} vs {t(n, '.0f')}, {t(tb, '.2f', check=False)} s vs {t(tg, '.1f', check=False)} s):\n\n"
                "| parameter | bisection | dense grid |\n|---|---|---|\n" + "\n".join(rows) + "\n")
    return Figure(template, t)


def robust_mu() -> Figure:
    """docs/robustness.md: the mu bound over three boxes against the bisected edges."""
    rep, t = robust_report(), Text()
    f1, gains, both = mu(0.1, 0.0), mu(0.0, 0.1), rep.mu
    b = rep.boundary
    exact_f1 = min(1 - b["f1_scale"].low, b["f1_scale"].high - 1)
    gain_edge = min(b["gain_x_scale"].high, b["gain_y_scale"].high)
    pair = min(p["t"] for p in rep.pairs["f1_scale,gain_x_scale"])
    rows = [
        f"| f1 +-10 % alone | {t(f1.peak, '.2f')} at {t(f1.peak_hz, '.0f')} Hz | f1 within +-{t(10 * f1.guaranteed_box_scale, '.1f')} % "
        f"| {t(b['f1_scale'].low, '.3f')} .. {t(b['f1_scale'].high, '.3f')} (+-{t(exact_f1 * 100, '.1f')} % about 1) |",
        f"| gains +-10 % alone | {t(gains.peak, '.3f')} | gains within +-{t(10 * gains.guaranteed_box_scale, '.0f')} % "
        f"| {t(gain_edge, '.2f')}x on either gain |",
        f"| f1 and gains +-10 % | {t(both.peak, '.2f')} at {t(both.peak_hz, '.0f')} Hz "
        f"| all within +-{t(10 * both.guaranteed_box_scale, '.1f')} % | pair f1/gain x: {t(pair, '.2f')} of the edges |",
    ]
    conservative = exact_f1 * 100 / (10 / f1.peak) - 1
    template = ("| structure | mu peak | guaranteed by 1/mu | exact (bisection) |\n|---|---|---|---|\n" + "\n".join(rows)
                + f"\n\nThe bound is below the exact edge (it is an upper bound of mu) and {t(conservative * 100, '.1f')} % "
                  "conservative for f1.\n")
    return Figure(template, t)


def _spread(t: Text, values, fmt: str) -> str:
    return f"{t(min(values), fmt)}-{t(max(values), fmt)}"


def robust_report_text() -> Figure:
    """docs/robustness.md: ``report_section`` (reproduce's robust record), seed 0 and its spread over seeds."""
    t = Text()
    secs = [report_section(s) for s in SPREAD_SEEDS]
    r0 = secs[0]
    mc = [s["montecarlo"] for s in secs]
    d, b = r0["disk_margin"]["input"], r0["boundary"]
    lose = [m["fraction_diverged"] * 100 for m in mc]
    med = [m["y_line_rms_nm"]["median"] for m in mc]
    p95 = [m["y_line_rms_nm"]["p95"] for m in mc]
    seeds = f"seeds {SPREAD_SEEDS[0]}-{SPREAD_SEEDS[-1]}"
    template = (
        f"On the paper design ({t(r0['time_s'], '.0f', check=False)} s at seed 0): {t(d['gain_db'], '.2f')} dB / "
        f"{t(d['phase_deg'], '.1f')} deg; f1 x {t(b['f1_scale']['low'], '.3f')} .. {t(b['f1_scale']['high'], '.3f')}, "
        f"gains up to {t(min(b['gain_x_scale']['high'], b['gain_y_scale']['high']), '.2f')}x; with the draws of seed 0, "
        f"{t(lose[0], '.1f')} % of the stages lose the loop ({seeds}: {_spread(t, lose, '.1f')} %; seed 1 is the "
        f"example sweep's, whose first 200 points give {t(lose[1], '.1f')} %), because the f1 edge at "
        f"{t(b['f1_scale']['high'], '.3f')} lies inside the +-10 % spread; the others scan with Y line RMS median "
        f"{t(med[0], '.2f')} nm, p95 {t(p95[0], '.2f')} nm ({seeds}: median {_spread(t, med, '.2f')} nm, p95 "
        f"{_spread(t, p95, '.2f')} nm).\n")
    return Figure(template, t)


@functools.lru_cache(maxsize=None)
def scan_metrics(closed: bool, rate_hz: float) -> dict:
    """``nanoscan scan yong2009 --rate R [--controller paper.json]``: seed 0, 256 lines over 10 um."""
    from nanoscan.scan.raster_scan import run_scan
    m = run_scan(stage(), paper_controller() if closed else None, rate_hz=rate_hz, seed=0).metrics
    return m.to_dict_nm() if hasattr(m, "to_dict_nm") else {k + "_nm": v * 1e9 for k, v in dict(m).items()}


def _metric(m: dict, name: str) -> float:
    """The metric ``name`` in nm (``ScanMetrics.to_dict_nm`` key ``<name>_nm``)."""
    return m[name + "_nm"]


def metrics_table1() -> Figure:
    """docs/metrics.md: Table 1's statistics of six scans (open and closed loop at 40/60/100 Hz)."""
    from nanoscan import paper
    t, rates = Text(), (40.0, 60.0, 100.0)
    rows = [("open loop, `y_line_rms_measured`", False, "y_line_rms_measured", ".2f"),
            ("open loop, `y_ref_rms_measured`", False, "y_ref_rms_measured", ".1f"),
            ("paper, open loop", None, paper.TABLE1_OPEN_LOOP_NM, None),
            ("closed loop (H-inf on Eq. 2/3), `y_line_rms_measured`", True, "y_line_rms_measured", ".2f"),
            ("closed loop, `y_line_rms_true`", True, "y_line_rms_true", ".2f"),
            ("closed loop, `y_ref_rms_true`", True, "y_ref_rms_true", ".1f"),
            ("paper, closed loop", None, paper.TABLE1_CLOSED_LOOP_NM, None)]
    lines = ["| | 40 Hz | 60 Hz | 100 Hz |", "|---|---|---|---|"]
    for label, closed, what, fmt in rows:
        if closed is None:
            cells = [f"{what[int(r)]:.1f} nm" for r in rates]          # the paper's printed values
        else:
            cells = [f"{t(_metric(scan_metrics(closed, r), what), fmt)} nm" for r in rates]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return Figure("\n".join(lines) + "\n", t)


def design_acceptance() -> Figure:
    """docs/design.md: the paper design's figures (``design yong2009 --weights paper``, its controller's meta)."""
    meta, t = paper_controller().meta, Text()
    x, y, cp = meta["x"], meta["y"], meta["coupling"]

    def both(cell):
        return f"| {cell(x)} | {cell(y)} |"

    f1 = cp["xy"]["freq_hz"]
    rows = [
        "| W_u (rule) " + both(lambda a: t(a["w_u"], ".2e")),
        "| gamma / achieved norm " + both(lambda a: f"{t(a['gamma'], '.3f')} / {t(a['achieved_norm'], '.3f')}"),
        "| \\|S\\| crosses -3 dB " + both(lambda a: f"{t(a['s_bandwidth_hz'], '.0f')} Hz"),
        "| \\|T\\| falls to -3 dB " + both(lambda a: f"{t(a['t_bandwidth_hz'], '.0f')} Hz"),
        "| gain / phase / delay margin (design model, digital) " + both(
            lambda a: f"{t(a['gain_margin_db'], '.1f')} dB / {t(a['phase_margin_deg'], '.0f')} deg / "
                      f"{t(a['delay_margin_s'] * 1e6, '.0f')} us"),
        "| controller's own largest pole apart from the integrator " + both(
            lambda a: f"\\|z\\| = {t(a['controller_max_pole_abs'], '.4f')} "
                      f"({'stable' if a['controller_stable'] else 'UNSTABLE'})"),
        f"| off-diagonal at the first resonance ({t(f1, '.0f')} Hz), open (DC-normalized) -> closed "
        f"| {t(cp['xy']['open_db'], '.1f')} -> {t(cp['xy']['closed_db'], '.1f')} dB ({t(cp['xy']['reduction_db'], '.1f')} dB less) "
        f"| {t(cp['yx']['open_db'], '.1f')} -> {t(cp['yx']['closed_db'], '.1f')} dB ({t(cp['yx']['reduction_db'], '.1f')} dB less) |",
    ]
    return Figure("| | X | Y |\n|---|---|---|\n" + "\n".join(rows) + "\n", t)


def sweep_example() -> Figure:
    """docs/sweeps.md: ``nanoscan sweep examples/sweeps/montecarlo_yong2009.toml --out /tmp/mc --limit 40 --workers 2 --serial-below 0``.

    Run through the library calls the CLI makes (a LocalCluster of 2 workers), into a scratch
    folder printed as ``/tmp/mc``; the progress bar's rate and the elapsed time are not checked.
    """
    from nanoscan.sweep.runner import run_sweep
    from nanoscan.sweep.spec import load_spec
    from nanoscan.sweep.summary import write_summary
    spec, t = load_spec(ROOT / "examples" / "sweeps" / "montecarlo_yong2009.toml"), Text()
    with tempfile.TemporaryDirectory() as tmp:
        res = run_sweep(spec, Path(tmp) / "mc", workers=2, limit=40, serial_below=0, progress=False)
        summ = write_summary(spec, res.table, res.out, plots=False)
    n, y = res.table.num_rows, summ["y_line_rms_nm"]
    template = (
        "```\n$ nanoscan sweep examples/sweeps/montecarlo_yong2009.toml --out /tmp/mc --limit 40 --workers 2 "
        "--serial-below 0\n"
        f"[##############################] {t(n, '.0f')}/{t(n, '.0f')} points  "
        f"{t(n / res.elapsed_s, '.1f', check=False)} points/s  ETA 0:00\n"
        f"sweep {spec.doc['name']}: {t(n, '.0f')} points in /tmp/mc ({t(res.computed, '.0f')} computed now, "
        f"{t(res.skipped, '.0f')} already there; {t(res.elapsed_s, '.1f', check=False)} s, {t(res.workers, '.0f')} workers)\n"
        f"  Y line RMS median {t(y['median'], '.2f')} nm (p95 {t(y['p95'], '.2f')}); "
        f"diverged {t(summ['fraction_diverged'] * 100, '.1f')} %, failed {t(summ['failed'], '.0f')}\n"
        "  wrote /tmp/mc/results.parquet, /tmp/mc/summary.html\n```\n")
    return Figure(template, t)


@dataclass(frozen=True)
class Entry:
    """Where a region lives, what makes it, and whether its run is slow (> ~5 s)."""

    doc: str
    make: object
    slow: bool


FIGURES = {
    "robust-cli": Entry("robustness.md", robust_cli, True),
    "robust-boundaries": Entry("robustness.md", robust_boundaries, True),
    "robust-mu": Entry("robustness.md", robust_mu, True),
    "robust-report": Entry("robustness.md", robust_report_text, True),
    "metrics-table1": Entry("metrics.md", metrics_table1, True),
    "design-acceptance": Entry("design.md", design_acceptance, False),
    "sweep-example": Entry("sweeps.md", sweep_example, True),
}


def check(name: str) -> list:
    """Return the disagreements of region ``name`` with a fresh run (empty: the doc stands)."""
    entry = FIGURES[name]
    body = regions(DOCS / entry.doc).get(name)
    if body is None:
        return [f"docs/{entry.doc} has no region <!-- figures:{name} -->"]
    return compare(entry.make(), body)


def update(name: str) -> str:
    """Rewrite region ``name`` unless it still stands (then its unchecked timings stay as they are)."""
    entry = FIGURES[name]
    path = DOCS / entry.doc
    fig = entry.make()
    body = regions(path).get(name)
    if body is not None and not compare(fig, body):
        return "unchanged (every figure within its rounding)"
    rewrite(path, name, fig.render())
    return "rewritten"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare the docs with fresh runs; write nothing")
    ap.add_argument("--only", nargs="+", metavar="NAME", choices=sorted(FIGURES), help="these regions only")
    ap.add_argument("--list", action="store_true", help="list the regions and exit")
    args = ap.parse_args(argv)
    names = args.only or list(FIGURES)
    if args.list:
        for n in names:
            print(f"{n:24s} docs/{FIGURES[n].doc}{'  (slow)' if FIGURES[n].slow else ''}")
        return 0
    failed = 0
    for n in names:
        if args.check:
            bad = check(n)
            failed += bool(bad)
            print(f"{n}: " + ("ok" if not bad else "DIFFERS\n  " + "\n  ".join(bad)))
        else:
            print(f"{n}: docs/{FIGURES[n].doc} {update(n)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
