"""Stability boundaries of a controller on a stage against parametric variation.

A parameter (``nanoscan.robust.vary.PARAMETERS``) is walked out from its nominal value in small
steps (``step``: 2 % in the logarithm of a scale, 0.1 sample of delay) until the discrete closed
loop (``nanoscan.sim.loop``) has an eigenvalue on or outside the unit circle, then the last
step is bisected to ``rel_tol``. The walk finds the *first* loss of stability from the nominal
(a stable island beyond it is not reported); the bisection makes the edge exact to the tolerance.
Pairs are searched the same way along rays from the nominal point in the plane of two parameters,
each axis normalised by its one-parameter boundary (a ray along an axis ends at t = 1).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nanoscan.errors import ArgumentError, DesignError
from nanoscan.sim.loop import controller_ss, spectral_radius
from nanoscan.robust.vary import PARAMETERS, vary_stage

RHO_STABLE = 1.0 - 1e-12      # closed-loop spectral radius below which the loop counts as stable


@dataclass(frozen=True)
class Interval:
    """The stable interval of one parameter around its nominal value.

    ``low_limited`` / ``high_limited``: the search bracket's end was reached still stable (the
    true edge lies beyond). ``evaluations``: eigenvalue problems solved.
    """

    name: str
    low: float
    high: float
    low_limited: bool = False
    high_limited: bool = False
    evaluations: int = 0

    def text(self) -> str:
        """Return e.g. ``stable for f1 x 0.71 .. 1.38``."""
        lo = ("<= " if self.low_limited else "") + f"{self.low:.3g}"
        hi = (">= " if self.high_limited else "") + f"{self.high:.3g}"
        if self.name == "extra_delay_samples":
            return f"stable for extra delay {lo} .. {hi} samples"
        label = {"f1_scale": "f1", "damping_scale": "damping", "gain_x_scale": "X gain",
                 "gain_y_scale": "Y gain"}[self.name]
        return f"stable for {label} x {lo} .. {hi}"


@dataclass
class _Probe:
    """Counts eigenvalue checks of one (stage, controller)."""

    stage: object
    ctrl: tuple
    count: int = 0
    base: dict = field(default_factory=dict)

    def stable(self, values: dict) -> bool:
        self.count += 1
        return spectral_radius(vary_stage(self.stage, **{**self.base, **values}), self.ctrl) < RHO_STABLE


def _bracket(stage, name: str) -> tuple:
    lo, hi = PARAMETERS[name]["bracket"]
    if lo is None:   # delay: down to no sensor delay at all
        lo = -min(stage.axes[a].sensor.delay_s for a in ("x", "y")) * stage.fs_hz
    return lo, hi


def _edge(stable_at, x0: float, x_end: float, step: float, log: bool, rel_tol: float):
    """Walk from x0 (stable) towards x_end; return (edge, limited)."""
    to = (lambda x: math.log(x)) if log else (lambda x: x)
    fro = (lambda u: math.exp(u)) if log else (lambda u: u)
    u0, u_end = to(x0), to(x_end)
    if u_end == u0:
        return x0, True
    sgn = 1.0 if u_end > u0 else -1.0
    good = u0
    while True:
        bad = good + sgn * step
        if sgn * (bad - u_end) >= 0:
            bad = u_end
        if not stable_at(fro(bad)):
            break
        if bad == u_end:
            return x_end, True
        good = bad
    tol = rel_tol if log else rel_tol * max(1.0, abs(fro(good)))
    while abs(bad - good) > tol:
        mid = 0.5 * (good + bad)
        if stable_at(fro(mid)):
            good = mid
        else:
            bad = mid
    return fro(0.5 * (good + bad)), False


def boundary(stage, controller, name: str, *, rel_tol: float = 1e-4, step: float | None = None, ctrl=None) -> Interval:
    """Return the stable :class:`Interval` of parameter ``name`` of ``controller`` on ``stage``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.formats.Controller
    name : str
        One of ``PARAMETERS``.
    rel_tol : float
        Bisection tolerance: relative for scales, in samples (times max(1, |edge|)) for the delay.
    step : float, optional
        Walk step (log units for scales, default 0.02; samples for the delay, default 0.1).
    ctrl : tuple, optional
        ``controller_ss(controller)``, if already built.

    Returns
    -------
    Interval

    Raises
    ------
    DesignError
        If the nominal loop is unstable (no boundary to find).
    """
    if name not in PARAMETERS:
        raise ArgumentError(f"parameter {name!r}: unknown; allowed: {', '.join(PARAMETERS)}")
    probe = _Probe(stage, ctrl if ctrl is not None else controller_ss(controller))
    nominal = PARAMETERS[name]["nominal"]
    if not probe.stable({}):
        raise DesignError(f"the nominal loop on {stage.name} is unstable: no stability boundary")
    log = PARAMETERS[name]["log"]
    step = step if step is not None else (0.02 if log else 0.1)
    lo_end, hi_end = _bracket(stage, name)
    at = lambda x: probe.stable({name: x})  # noqa: E731
    low, low_lim = _edge(at, nominal, lo_end, step, log, rel_tol)
    high, high_lim = _edge(at, nominal, hi_end, step, log, rel_tol)
    return Interval(name, low, high, low_lim, high_lim, probe.count)


def _ray_point(name: str, t: float, c: float, iv: Interval) -> float:
    """Value of ``name`` at ray parameter t along direction cosine c (normalised by ``iv``)."""
    nominal = PARAMETERS[name]["nominal"]
    edge = iv.high if c >= 0 else iv.low
    if PARAMETERS[name]["log"]:
        return nominal * math.exp(t * abs(c) * math.log(edge / nominal))
    return nominal + t * abs(c) * (edge - nominal)


def _ray_limit(stage, name: str, c: float, iv: Interval, t_max: float) -> float:
    """Largest t <= t_max keeping ``name`` inside its search bracket along direction cosine c."""
    nominal = PARAMETERS[name]["nominal"]
    edge = iv.high if c >= 0 else iv.low
    end = _bracket(stage, name)[1 if c >= 0 else 0]
    if abs(c) < 1e-12 or edge == nominal:
        return t_max
    if PARAMETERS[name]["log"]:
        t = math.log(end / nominal) / (abs(c) * math.log(edge / nominal))
    else:
        t = (end - nominal) / (abs(c) * (edge - nominal))
    return min(t_max, max(t, 0.0))


def pair_boundary(stage, controller, names: tuple, intervals: dict, *, rays: int = 12, t_max: float = 2.0,
                  step: float = 0.05, rel_tol: float = 1e-3, ctrl=None) -> list:
    """Return the stability boundary in the plane of two parameters, as points along ``rays`` rays.

    Parameters
    ----------
    stage, controller
        As :func:`boundary`.
    names : (str, str)
        The two parameters.
    intervals : dict
        Their one-parameter :class:`Interval` (the normalisation).
    rays : int
        Number of ray directions, evenly spaced in angle.
    t_max, step, rel_tol : float
        Ray search range (1 = the one-parameter edge), walk step and bisection tolerance in t.

    Returns
    -------
    list of dict
        ``{"angle_deg", "t", "limited", names[0]: value, names[1]: value}`` per ray.
    """
    p, q = names
    probe = _Probe(stage, ctrl if ctrl is not None else controller_ss(controller))
    out = []
    for k in range(rays):
        th = 2 * math.pi * k / rays
        cp, cq = math.cos(th), math.sin(th)
        at = lambda t: probe.stable({p: _ray_point(p, t, cp, intervals[p]), q: _ray_point(q, t, cq, intervals[q])})  # noqa: E731
        t_end = min(_ray_limit(stage, p, cp, intervals[p], t_max), _ray_limit(stage, q, cq, intervals[q], t_max))
        t, lim = _edge(at, 0.0, t_end, step, False, rel_tol)
        out.append({"angle_deg": math.degrees(th), "t": t, "limited": lim,
                    p: _ray_point(p, t, cp, intervals[p]), q: _ray_point(q, t, cq, intervals[q])})
    return out


def grid_boundary(stage, controller, name: str, values, *, ctrl=None) -> tuple:
    """Return (low, high): the stable interval around nominal from a grid of eigenvalue checks.

    The dense-grid reference of ``benchmarks/bench_robust.py``: the stable grid points adjacent
    to the nominal on either side, extended to the midpoint of the first unstable neighbour.
    """
    ctrl = ctrl if ctrl is not None else controller_ss(controller)
    v = np.sort(np.asarray(values, dtype=float))
    ok = np.array([spectral_radius(vary_stage(stage, **{name: float(x)}), ctrl) < RHO_STABLE for x in v])
    i0 = int(np.argmin(np.abs(v - PARAMETERS[name]["nominal"])))
    lo = i0
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    hi = i0
    while hi < v.size - 1 and ok[hi + 1]:
        hi += 1
    low = v[lo] if lo == 0 else 0.5 * (v[lo] + v[lo - 1])
    high = v[hi] if hi == v.size - 1 else 0.5 * (v[hi] + v[hi + 1])
    return float(low), float(high)
