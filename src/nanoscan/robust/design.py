"""Robust design over a box of stage variations: uncertainty weights on the design model.

``robust_design(stage, {"f1_scale": (0.7, 1.3), "gain_x_scale": (0.9, 1.1), ...})`` returns a
controller of ``nanoscan.design.design_stage`` (the same weights) verified over the whole box: the
closed loop stable at every vertex with the multiloop disk margin target met there, and each
parameter's bisected stability interval (``nanoscan.robust.boundary``) containing its range.

Method: first, with ``weights="auto"``, *the box's points in the bandwidth search*: the box's
corners, its f1 range sampled at ``SEARCH_F1_POINTS`` values (``search_stages``), are verification
models of ``design_stage`` (``verify_stages``), so the highest crossover kept is one that meets
the nominal margin targets (6 dB, 45 deg, |S| peak 6 dB) on the model and the stage and the box's
own requirement, a 3 dB disk gain margin, on each point, axis by axis. It is tried first because the two knobs below fail the auto weights: on yong2009 with
f1 +-15 %, gains +-10 %, a damped design model makes the auto search push its crossover up until
the loop is unstable on the exact stage, and W_u then had to take the bandwidth from 387 to 96 Hz;
the search over the box's points keeps 318 Hz with a 3.89 dB worst-vertex disk margin (``benchmarks/
bench_tolerance.py``). Then (the paper weights, or when that fails) *uncertainty weights* in two
knobs, searched in this order, each by bisection on its logarithm, so the least conservative
design that passes is kept:

1. the damping of the design model's modes is raised (``vary_stage(stage, damping_scale=d)``, up
   to a damping ratio of 0.25): a mode whose frequency is only known within +-30 % is, to a
   design that must hold for all of them, a broad resonance; the design then stops relying on the
   exact peak (a notch-like inversion that a shifted mode defeats) at almost no cost in bandwidth;
2. if that is not enough, the control weight W_u is raised at the largest damping: less loop gain
   around the modes (gain-stabilised), paid in bandwidth.

Why not multi-model H-infinity over the vertices or D-K iteration for the real parametric mu: both
need a synthesis on stacked or uncertain plants that ``nanoscan.design`` does not offer; the two
knobs keep the design the lab knows, and the result is verified on the exact varied stages.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from nanoscan.design import design_stage
from nanoscan.errors import ConfigError, DesignError
from nanoscan.formats import AXES
from nanoscan.robust.boundary import boundary
from nanoscan.robust.margins import disk_margins, frequency_grid
from nanoscan.sim.loop import controller_ss, spectral_radius
from nanoscan.robust.vary import PARAMETERS, check_values, vary_stage

ALIASES = {"f1": ("f1_scale",), "damping": ("damping_scale",), "gain": ("gain_x_scale", "gain_y_scale"),
           "gain_x": ("gain_x_scale",), "gain_y": ("gain_y_scale",), "delay": ("extra_delay_samples",)}


def parse_box(text: str) -> dict:
    """Return the box of ``"f1=0.7:1.3,gain=0.9:1.1"`` as ``{parameter: (low, high)}``.

    Names: ``f1``, ``damping``, ``gain`` (both input gains), ``gain_x``, ``gain_y``, ``delay``
    (extra samples) or the full names of ``PARAMETERS``.

    Raises
    ------
    ConfigError
        One line naming the bad item: unknown name, not ``low:high``, low > high, nominal outside.
    """
    box = {}
    for item in (t.strip() for t in str(text).split(",") if t.strip()):
        name, _, rng = item.partition("=")
        names = ALIASES.get(name.strip(), (name.strip(),) if name.strip() in PARAMETERS else None)
        if names is None:
            raise ConfigError(f"--robust {item!r}: unknown parameter; allowed: {', '.join(list(ALIASES) + list(PARAMETERS))}")
        try:
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ConfigError(f"--robust {item!r}: must be NAME=LOW:HIGH (numbers)") from None
        for n in names:
            nominal = PARAMETERS[n]["nominal"]
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= nominal <= hi):
                raise ConfigError(f"--robust {item!r}: the range must be finite and contain the nominal {nominal:g}")
            check_values({n: lo})
            check_values({n: hi})
            b_lo, b_hi = PARAMETERS[n]["bracket"]
            if (b_lo is not None and lo < b_lo) or hi > b_hi:
                raise ConfigError(f"--robust {item!r}: {n} must lie within [{b_lo if b_lo is not None else '-inf'}, "
                                  f"{b_hi:g}]; got {lo:g}:{hi:g}")
            if n in box:
                raise ConfigError(f"--robust {item!r}: {n} is given twice; give each parameter once")
            box[n] = (lo, hi)
    if not box:
        raise ConfigError("--robust: give at least one NAME=LOW:HIGH")
    return box


@dataclass(frozen=True)
class RobustDesign:
    """The design found, its verification over the box, and the price in bandwidth."""

    controller: object
    wu: float
    design_damping_scale: float
    bandwidth_hz: float
    nominal_bandwidth_hz: float
    box: dict
    vertices: list                      # per vertex: values, spectral radius, disk margin [dB]
    intervals: dict                     # parameter -> Interval (bisection) of the final design
    tradeoff: list = field(default_factory=list)   # every design tried: wu, bandwidth, passed, why
    time_s: float = 0.0
    nominal: object = None              # the nominal controller (the same source and weights, no box)
    design: object = None               # the DesignResult of the vertex search (None for the damping/W_u knobs)

    @property
    def bandwidth_ratio(self) -> float:
        """|S| bandwidth of the robust design over the nominal design's."""
        return self.bandwidth_hz / self.nominal_bandwidth_hz


def _bandwidth_hz(ctrl) -> float:
    """The smaller |S| bandwidth of the two axes, from the design record."""
    vals = [ctrl.meta.get(ax, {}).get("s_bandwidth_hz") for ax in AXES]
    vals = [v for v in vals if isinstance(v, (int, float))]
    return float(min(vals)) if vals else math.nan


def verify_box(stage, controller, box: dict, *, min_disk_margin_db: float = 3.0) -> tuple:
    """Return (passed, why, vertices, intervals) of ``controller`` over ``box``.

    Every vertex of the box: the discrete loop stable and its multiloop disk margin at the plant
    input >= ``min_disk_margin_db`` (on an 800-point grid; ``why`` names the first unstable vertex, else
    the worst margin); every other point of ``search_stages``
    (the f1 range inside the box at the corners of the rest): the discrete loop stable; every
    parameter alone: the bisected stable interval contains its range.
    """
    K = controller_ss(controller)
    names = list(box)
    vertices = []
    why = ""
    f = frequency_grid(stage.fs_hz, 800)
    for corner in itertools.product(*(box[n] for n in names)):
        values = dict(zip(names, corner))
        st = vary_stage(stage, **values)
        rho = spectral_radius(st, K)
        gm = disk_margins(st, controller, freq_hz=f)["input"]["multiloop"].gain_db if rho < 1 else -math.inf
        vertices.append({"values": values, "spectral_radius": rho, "disk_margin_db": gm})
    unstable = [v for v in vertices if v["spectral_radius"] >= 1]
    worst = min(vertices, key=lambda v: v["disk_margin_db"], default=None)
    if unstable:
        why = f"vertex {unstable[0]['values']}: unstable"
    elif worst is not None and worst["disk_margin_db"] < min_disk_margin_db:    # the worst vertex, not the first
        why = f"vertex {worst['values']}: disk margin {worst['disk_margin_db']:.2f} dB < {min_disk_margin_db:g}"
    for name, st in search_stages(stage, box).items():
        if not why and spectral_radius(st, K) >= 1:
            why = f"{name}: unstable (inside the box)"
    intervals = {}
    for n in names:
        try:
            iv = boundary(stage, controller, n, ctrl=K, rel_tol=1e-3)
        except DesignError as exc:
            return False, str(exc), vertices, intervals
        intervals[n] = iv
        if not why and not (iv.low <= box[n][0] and iv.high >= box[n][1]):
            why = f"{iv.text()} does not contain {box[n][0]:g} .. {box[n][1]:g}"
    return not why, why, vertices, intervals


#: ``meta.robust.method`` of each knob
METHOD_VERTICES = "the box's points in the auto bandwidth search"
METHOD_WEIGHTS = "uncertainty weights: design-model damping, then W_u"


def _with_record(ctrl, box, wu, dz, bw0, margin_db, method=METHOD_WEIGHTS):
    """The controller with ``meta["robust"]``: the box, the knobs chosen and the bandwidth price."""
    bw = _bandwidth_hz(ctrl)
    rec = {"box": {k: list(v) for k, v in box.items()}, "wu": wu, "design_damping_scale": dz,
           "min_disk_margin_db": margin_db, "s_bandwidth_hz": bw, "nominal_s_bandwidth_hz": bw0,
           "bandwidth_ratio": bw / bw0, "method": method}
    return dataclasses.replace(ctrl, meta={**ctrl.meta, "robust": rec})


#: Points of the f1 range the vertex search checks (ends included): the loop is not monotone in f1 (a
#: mode passes the controller's features), so corners alone can pass a box with an unstable f1
#: inside (examples/lab's rebuilt stage: every corner of the default box held, f1 x1.03 did not).
#: Seven: steps of 5 % of f1 across the default +-15 % box, each point one more verification model
#: of every candidate of the search (yong2009's design: 14.6 s of CPU with the corners, 20.5 s with 7).
SEARCH_F1_POINTS = 7


def search_stages(stage, box: dict, *, f1_points: int = SEARCH_F1_POINTS) -> dict:
    """Return ``{name: Stage}`` of the points the vertex search designs for: the box's corners, with the
    f1 range (when in the box) sampled at ``f1_points`` evenly spaced values instead of its two ends."""
    grid = {n: (tuple(float(v) for v in np.linspace(lo, hi, f1_points)) if n == "f1_scale" and hi > lo else (lo, hi))
            for n, (lo, hi) in box.items()}
    names = list(grid)
    out = {}
    for point in itertools.product(*(grid[n] for n in names)):
        values = dict(zip(names, point))
        out["box point " + ", ".join(f"{n} {v:.4g}" for n, v in values.items())] = vary_stage(stage, **values)
    return out


def _try_vertices(stage, source, weights, box, margin_db, design_kw, log, point_margin_db=3.0):
    """Knob 0: ``design_stage`` of ``source`` with the box's points (``search_stages``) verified in the auto search."""
    t0 = time.perf_counter()
    src = stage if source is None else source
    try:
        res = design_stage(src, stage=None if source is None else stage, weights=weights,
                           verify_stages=search_stages(stage, box), verify_stage_disk_margin_db=point_margin_db,
                           **design_kw)
        ctrl = res.controller
    except (DesignError, ValueError) as exc:
        log.append({"wu": math.nan, "damping_scale": 1.0, "bandwidth_hz": math.nan, "passed": False,
                    "knob": "vertices", "why": f"design failed: {str(exc)[:120]}"})
        return None
    ok, why, vertices, intervals = verify_box(stage, ctrl, box, min_disk_margin_db=margin_db)
    f1 = intervals.get("f1_scale")
    wu = float(min(ctrl.meta[ax].get("wu") or math.nan for ax in AXES))
    log.append({"wu": wu, "damping_scale": 1.0, "bandwidth_hz": _bandwidth_hz(ctrl), "passed": ok, "why": why,
                "knob": "vertices", "f1_low": f1.low if f1 else None, "f1_high": f1.high if f1 else None,
                "time_s": time.perf_counter() - t0})
    return (ctrl, vertices, intervals, wu, res) if ok else None


def _try(stage, weights, wu, dz, box, margin_db, design_kw, log):
    """Design with W_u ``wu`` on the model damped by ``dz``; verify over ``box``; log it."""
    t0 = time.perf_counter()
    try:
        ctrl = design_stage(vary_stage(stage, damping_scale=dz), weights=weights, wu=wu, **design_kw).controller
    except (DesignError, ValueError) as exc:
        log.append({"wu": wu, "damping_scale": dz, "bandwidth_hz": math.nan, "passed": False,
                    "why": f"design failed: {str(exc)[:120]}"})
        return None
    ok, why, vertices, intervals = verify_box(stage, ctrl, box, min_disk_margin_db=margin_db)
    f1 = intervals.get("f1_scale")
    log.append({"wu": wu, "damping_scale": dz, "bandwidth_hz": _bandwidth_hz(ctrl), "passed": ok, "why": why,
                "f1_low": f1.low if f1 else None, "f1_high": f1.high if f1 else None,
                "time_s": time.perf_counter() - t0})
    return (ctrl, vertices, intervals) if ok else None


def _bisect(lo: float, hi: float, hi_result, attempt, iterations: int):
    """Smallest passing x in [lo, hi] (log bisection); ``attempt(x)`` returns a result or None."""
    best = (hi, hi_result)
    a, b = math.log(lo), math.log(hi)
    for _ in range(iterations):
        mid = 0.5 * (a + b)
        r = attempt(math.exp(mid))
        if r is not None:
            b, best = mid, (math.exp(mid), r)
        else:
            a = mid
    return best


def robust_design(stage, box: dict, *, weights: str = "paper", min_disk_margin_db: float = 3.0,
                  iterations: int = 5, wu_max: float = 1.0, max_design_damping: float = 0.25,
                  source=None, vertex_search: bool = True, **design_kw) -> RobustDesign:
    """Return the least conservative :class:`RobustDesign` verified over ``box`` (module docstring).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The exact (nominal) stage; the box varies it.
    box : dict
        ``{parameter: (low, high)}`` (:func:`parse_box`).
    weights : str
        ``design_stage`` weights ("paper" or "auto").
    min_disk_margin_db : float
        Multiloop disk gain margin required at every vertex [dB] (default 3 dB).
    iterations : int
        Bisection steps per knob.
    wu_max : float
        Largest W_u tried.
    max_design_damping : float
        Largest damping ratio of a design-model mode (the design needs lightly damped modes, < 0.3).
    source : path or model, optional
        What the nominal design and the vertex search design on (e.g. an identified model's JSON,
        with ``stage`` its verification stage); default: ``stage`` itself. The damping knob always
        designs on ``stage`` damped.
    vertex_search : bool
        Try the vertex search first with ``weights="auto"`` (module docstring); False: the two
        uncertainty-weight knobs only (the method before it, kept for comparison).
    **design_kw
        Other ``design_stage`` settings (method, controller_order, ...).

    Returns
    -------
    RobustDesign

    Raises
    ------
    DesignError
        If no design up to ``wu_max`` at the largest damping passes the box.
    """
    t0 = time.perf_counter()
    log: list = []
    nominal = design_stage(stage if source is None else source, stage=None if source is None else stage,
                           weights=weights, **design_kw).controller
    wu0, bw0 = float(nominal.meta.get("x", {}).get("wu") or 1e-3), _bandwidth_hz(nominal)
    # the points' own floor (the box's disk margin) first; its per-axis margins leave the 2x2 loop no
    # slack for the coupling, so then the nominal targets on every point (family seed 1: 3.08 -> passes)
    for floor in ((min_disk_margin_db, None) if vertex_search and weights == "auto" else ()):
        r = _try_vertices(stage, source, weights, box, min_disk_margin_db, design_kw, log, floor)
        if r is not None:
            return RobustDesign(_with_record(r[0], box, r[3], 1.0, bw0, min_disk_margin_db, METHOD_VERTICES), r[3],
                                1.0, _bandwidth_hz(r[0]), bw0, box, r[1], r[2], list(log), time.perf_counter() - t0,
                                nominal, r[4])
    trial = lambda wu, dz: _try(stage, weights, wu, dz, box, min_disk_margin_db, design_kw, log)  # noqa: E731
    done = lambda wu, dz, r: RobustDesign(_with_record(r[0], box, wu, dz, bw0, min_disk_margin_db), wu, dz,  # noqa: E731
                                          _bandwidth_hz(r[0]), bw0, box, r[1], r[2],
                                          sorted(log, key=lambda e: (e["damping_scale"], e["wu"])),
                                          time.perf_counter() - t0, nominal)
    r = trial(wu0, 1.0)
    if r is not None:
        return done(wu0, 1.0, r)
    dz_max = max(1.0, max_design_damping / max(m.damping for m in stage.modes))
    r = trial(wu0, dz_max)
    if r is not None:
        dz, r = _bisect(1.0, dz_max, r, lambda d: trial(wu0, d), iterations)
        return done(wu0, dz, r)
    wu, found = wu0, None
    while found is None and wu < wu_max:
        lo, wu = wu, min(wu_max, wu * 10.0)
        found = trial(wu, dz_max)
    if found is None:
        raise DesignError(f"no W_u up to {wu_max:g} (design-model damping x {dz_max:.3g}) makes the loop stable "
                          f"with {min_disk_margin_db:g} dB over {box}: {log[-1]['why']}")
    wu, found = _bisect(lo, wu, found, lambda w: trial(w, dz_max), iterations)
    return done(wu, dz_max, found)


def tradeoff_table(result: RobustDesign) -> str:
    """Return the designs tried as a text table: design damping, W_u, |S| bandwidth, f1 interval, result."""
    lines = [f"{'damping x':>9s} {'W_u':>10s} {'|S| bw [Hz]':>11s} {'f1 stable interval':>20s}  result"]
    for e in result.tradeoff:
        f1 = (f"{e['f1_low']:.3f} .. {e['f1_high']:.3f}" if e.get("f1_low") is not None else "-")
        knob = " (box points in the auto search)" if e.get("knob") == "vertices" else ""
        lines.append(f"{e['damping_scale']:9.3g} {e['wu']:10.3g} {e['bandwidth_hz']:11.1f} {f1:>20s}  "
                     f"{'passes' if e['passed'] else e['why']}{knob}")
    return "\n".join(lines)


__all__ = ["METHOD_VERTICES", "METHOD_WEIGHTS", "RobustDesign", "parse_box", "robust_design", "tradeoff_table",
           "search_stages", "verify_box"]
