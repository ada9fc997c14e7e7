"""Robust design over a box of stage variations: the control weight W_u traded for robustness.

``robust_design(stage, {"f1_scale": (0.7, 1.3), "gain_x_scale": (0.9, 1.1), ...})`` returns the
highest-bandwidth controller of ``nanoscan.design.design_stage`` (its weights, one W_u for both
axes) that is verified over the whole box: the closed loop stable at every vertex with the
multiloop disk margin target met there, and each parameter's bisected stability interval
(``nanoscan.robust.boundary``) containing its range. W_u is found by bisection on log W_u between
the nominal design (which fails the box) and a W_u large enough to pass it.

Why this method (``docs/robustness.md``): the penalty on the control effort is the knob of the
paper's mixed-sensitivity design that trades bandwidth for robustness monotonically (the loop gain
around the first modes falls with W_u: gain-stabilised rather than phase-stabilised); a search on it
keeps the design the lab knows and verifies the result on the exact, varied stages. A multi-model
H-infinity synthesis over the box's vertices or a D-K iteration for the real parametric mu would
need a synthesis on stacked or uncertain plants that ``nanoscan.design`` does not offer; they can
buy bandwidth back where the single knob cannot.
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field


from nanoscan.design import design_stage
from nanoscan.errors import ConfigError, DesignError
from nanoscan.formats import AXES
from nanoscan.robust.boundary import boundary
from nanoscan.robust.margins import disk_margins, frequency_grid
from nanoscan.robust.plant import controller_ss, spectral_radius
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
            box[n] = (lo, hi)
    if not box:
        raise ConfigError("--robust: give at least one NAME=LOW:HIGH")
    return box


@dataclass(frozen=True)
class RobustDesign:
    """The design found, its verification over the box, and the price in bandwidth."""

    controller: object
    wu: float
    bandwidth_hz: float
    nominal_bandwidth_hz: float
    box: dict
    vertices: list                      # per vertex: values, spectral radius, disk margin [dB]
    intervals: dict                     # parameter -> Interval (bisection) of the final design
    tradeoff: list = field(default_factory=list)   # every design tried: wu, bandwidth, passed, why
    time_s: float = 0.0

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
    input >= ``min_disk_margin_db`` (on an 800-point grid); every parameter alone: the bisected
    stable interval contains its range.
    """
    K = controller_ss(controller)
    names = list(box)
    vertices = []
    why = ""
    f = frequency_grid(stage.fs, 800)
    for corner in itertools.product(*(box[n] for n in names)):
        values = dict(zip(names, corner))
        st = vary_stage(stage, **values)
        rho = spectral_radius(st, K)
        gm = disk_margins(st, controller, freq_hz=f)["input"]["multiloop"].gain_db if rho < 1 else -math.inf
        vertices.append({"values": values, "spectral_radius": rho, "disk_margin_db": gm})
        if not why and (rho >= 1 or gm < min_disk_margin_db):
            why = f"vertex {values}: " + ("unstable" if rho >= 1 else f"disk margin {gm:.2f} dB < {min_disk_margin_db:g}")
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


def _try(stage, weights, wu, box, margin_db, design_kw, log):
    t0 = time.perf_counter()
    try:
        ctrl = design_stage(stage, weights=weights, wu=wu, **design_kw).controller
    except (DesignError, ValueError) as exc:
        log.append({"wu": wu, "bandwidth_hz": math.nan, "passed": False, "why": f"design failed: {exc}"})
        return None
    ok, why, vertices, intervals = verify_box(stage, ctrl, box, min_disk_margin_db=margin_db)
    f1 = intervals.get("f1_scale")
    log.append({"wu": wu, "bandwidth_hz": _bandwidth_hz(ctrl), "passed": ok, "why": why,
                "f1_low": f1.low if f1 else None, "f1_high": f1.high if f1 else None,
                "time_s": time.perf_counter() - t0})
    return ctrl, ok, vertices, intervals


def robust_design(stage, box: dict, *, weights: str = "paper", min_disk_margin_db: float = 3.0,
                  iterations: int = 6, wu_max: float = 1.0, **design_kw) -> RobustDesign:
    """Return the highest-bandwidth :class:`RobustDesign` verified over ``box`` (see the module docstring).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The exact (nominal) stage; the design uses it, the box varies it.
    box : dict
        ``{parameter: (low, high)}`` (:func:`parse_box`).
    weights : str
        ``design_stage`` weights ("paper" or "auto").
    min_disk_margin_db : float
        Multiloop disk gain margin required at every vertex [dB] (default 3 dB).
    iterations : int
        Bisection steps on log W_u after a passing W_u is found.
    wu_max : float
        Largest W_u tried.
    **design_kw
        Other ``design_stage`` settings (method, controller_order, ...).

    Returns
    -------
    RobustDesign

    Raises
    ------
    DesignError
        If no W_u up to ``wu_max`` passes the box.
    """
    t0 = time.perf_counter()
    log: list = []
    nominal = design_stage(stage, weights=weights, **design_kw).controller
    wu0 = float(nominal.meta.get("x", {}).get("wu") or 1e-3)
    bw0 = _bandwidth_hz(nominal)
    first = _try(stage, weights, wu0, box, min_disk_margin_db, design_kw, log)
    if first is not None and first[1]:
        return RobustDesign(first[0], wu0, bw0, bw0, box, first[2], first[3], log, time.perf_counter() - t0)
    lo, hi, best = math.log(wu0), None, None
    wu = wu0
    while best is None and wu < wu_max:
        wu = min(wu_max, wu * 10.0)
        r = _try(stage, weights, wu, box, min_disk_margin_db, design_kw, log)
        if r is not None and r[1]:
            hi, best = math.log(wu), (wu, r)
        else:
            lo = math.log(wu)
    if best is None:
        raise DesignError(f"no W_u up to {wu_max:g} makes the design stable with {min_disk_margin_db:g} dB "
                          f"over {box}: {log[-1]['why']}")
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        r = _try(stage, weights, math.exp(mid), box, min_disk_margin_db, design_kw, log)
        if r is not None and r[1]:
            hi, best = mid, (math.exp(mid), r)
        else:
            lo = mid
    wu, (ctrl, _, vertices, intervals) = best
    return RobustDesign(ctrl, wu, _bandwidth_hz(ctrl), bw0, box, vertices, intervals,
                        sorted(log, key=lambda e: e["wu"]), time.perf_counter() - t0)


def tradeoff_table(result: RobustDesign) -> str:
    """Return the designs tried as a text table: W_u, |S| bandwidth, f1 interval, passed or why not."""
    lines = [f"{'W_u':>10s} {'|S| bw [Hz]':>11s} {'f1 stable interval':>20s}  result"]
    for e in result.tradeoff:
        f1 = (f"{e['f1_low']:.3f} .. {e['f1_high']:.3f}" if e.get("f1_low") is not None else "-")
        lines.append(f"{e['wu']:10.3g} {e['bandwidth_hz']:11.1f} {f1:>20s}  {'passes' if e['passed'] else e['why']}")
    return "\n".join(lines)


__all__ = ["RobustDesign", "parse_box", "robust_design", "tradeoff_table", "verify_box"]
