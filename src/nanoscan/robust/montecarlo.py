"""Monte Carlo scans: stages drawn from a distribution, each scanned with the same controller.

A distribution per stage parameter (``nanoscan.robust.vary.PARAMETERS``): ``nominal``, ``spread``
(>= 0) and ``law``: ``normal`` (spread = standard deviation), ``uniform`` (nominal +- spread),
``lognormal`` (nominal x e^{N(0, spread)}). Point i is drawn from its own generator seeded by
(seed, i), so the first N points of a run of M > N points are the points of a run of N. Each
stage is scanned through the C simulator (``nanoscan.scan.run_scan``); a point *diverged* when
the simulator stops (non-finite) or the scan saturates an actuator or tracks X worse than 20 um
RMS (issue 14's "X error above 20 um, actuator saturated"); its discrete loop's spectral radius
says whether the linear loop is stable.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from nanoscan.errors import ConfigError, NanoscanError
from nanoscan.sim.guard import RHO_STABLE
from nanoscan.sim.loop import controller_ss, spectral_radius
from nanoscan.robust.vary import PARAMETERS, vary_stage
from nanoscan.scan import run_scan

LAWS = ("normal", "uniform", "lognormal")
DIVERGED_X_RMS_NM = 20000.0       # issue 14: "X error above 20 um" marks a lost loop
#: Metrics of one scanned point (nm; NaN when the point failed).
METRICS = ("y_line_rms_nm", "x_rms_nm", "y_line_rms_measured_nm", "x_rms_measured_nm",
           "saturated_samples", "spectral_radius", "loop_stable", "diverged")


@dataclass(frozen=True)
class Distribution:
    """The law of one stage parameter."""

    name: str
    nominal: float
    spread: float
    law: str = "normal"

    def draw(self, rng) -> float:
        """Return one value drawn with ``rng`` (a numpy Generator)."""
        if self.law == "normal":
            return float(self.nominal + self.spread * rng.standard_normal())
        if self.law == "uniform":
            return float(self.nominal + self.spread * rng.uniform(-1.0, 1.0))
        return float(self.nominal * math.exp(self.spread * rng.standard_normal()))


def parse_distribution(name: str, table: dict, *, where: str = "parameters") -> Distribution:
    """Return the :class:`Distribution` of ``table`` = ``{nominal, spread, law}``.

    Raises
    ------
    ConfigError
        One line naming the key: unknown parameter or key, negative spread, unknown law.
    """
    if name not in PARAMETERS:
        raise ConfigError(f"{where}.{name}: unknown stage parameter; allowed: {', '.join(PARAMETERS)}")
    if not isinstance(table, dict):
        raise ConfigError(f"{where}.{name}: must be a table {{nominal, spread, law}}; got {table!r}")
    extra = set(table) - {"nominal", "spread", "law"}
    if extra:
        raise ConfigError(f"{where}.{name}.{sorted(extra)[0]}: unknown key; allowed: law, nominal, spread")
    nominal = table.get("nominal", PARAMETERS[name]["nominal"])
    spread = table.get("spread", 0.0)
    for key, v in (("nominal", nominal), ("spread", spread)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{where}.{name}.{key}: must be a finite number; got {v!r}")
    if spread < 0:
        raise ConfigError(f"{where}.{name}.spread: must be >= 0; got {spread!r}")
    law = table.get("law", "normal")
    if law not in LAWS:
        raise ConfigError(f"{where}.{name}.law: must be one of {', '.join(LAWS)}; got {law!r}")
    return Distribution(name, float(nominal), float(spread), law)


def draw_point(dists, seed: int, index: int) -> dict:
    """Return the parameter values of point ``index`` (its own generator seeded by (seed, index))."""
    rng = np.random.default_rng([int(seed), int(index)])
    return {d.name: d.draw(rng) for d in dists}


def scan_point(stage, controller, values: dict, *, rate_hz: float = 100.0, lines: int = 64,
               range_m: float = 10e-6, seed: int = 0, ctrl=None) -> dict:
    """Return the metrics (``METRICS``) of one varied stage scanned with ``controller``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The nominal stage; ``values`` vary it (``vary_stage``).
    controller : nanoscan.formats.Controller
    values : dict
        Stage parameter values.
    rate_hz, lines, range_m, seed
        The raster scan (line rate [Hz], lines, range [m], simulator seed).
    ctrl : tuple, optional
        ``controller_ss(controller)`` if already built.

    Returns
    -------
    dict
        Metric values; a diverged scan has NaN RMS values and ``diverged`` True;
        ``spectral_radius`` and ``loop_stable`` are the stability guard's verdict
        (``nanoscan.sim.guard``) on the varied stage, recorded for every point.

    Raises
    ------
    ConfigError
        On bad parameter values (the stage cannot be built).
    """
    st = vary_stage(stage, **values)
    rho = spectral_radius(st, ctrl if ctrl is not None else controller_ss(controller))
    out = dict.fromkeys(METRICS, math.nan)
    out["spectral_radius"] = rho
    out["loop_stable"] = bool(rho < RHO_STABLE)
    try:                             # the guard's verdict is recorded above; the scan shows what it does
        res = run_scan(st, controller, rate_hz=rate_hz, lines=lines, range_m=range_m, seed=seed, allow_unstable=True)
    except NanoscanError:            # SimulationError: the loop ran away to non-finite values
        out["diverged"] = True
        return out
    m = res.metrics.to_dict_nm()
    out.update(y_line_rms_nm=m["y_line_rms_true_nm"], x_rms_nm=m["x_rms_true_nm"],
               y_line_rms_measured_nm=m["y_line_rms_measured_nm"], x_rms_measured_nm=m["x_rms_measured_nm"],
               saturated_samples=float(np.sum(res.saturated_samples)))
    out["diverged"] = bool(out["saturated_samples"] > 0 or not out["x_rms_nm"] < DIVERGED_X_RMS_NM)
    return out


@dataclass(frozen=True)
class MonteCarloResult:
    """Points (parameter values), their metrics, and the summary of the distribution."""

    values: list
    metrics: list
    summary: dict
    time_s: float


def summarize(metrics: list) -> dict:
    """Return the distribution summary of a list of metric dicts.

    Returns
    -------
    dict
        ``points``, ``fraction_unstable`` (linear loop: spectral radius >= 1), ``fraction_diverged``
        (scans), and per RMS metric over the points that did not diverge: mean, std, median, p5,
        p95, max [nm].
    """
    n = len(metrics)
    rho = np.array([m["spectral_radius"] for m in metrics], dtype=float)
    div = np.array([bool(m["diverged"]) for m in metrics])
    out = {"points": n, "fraction_unstable": float(np.mean(~(rho < 1.0))) if n else math.nan,
           "fraction_diverged": float(np.mean(div)) if n else math.nan}
    for key in ("y_line_rms_nm", "x_rms_nm"):
        v = np.array([m[key] for m, d in zip(metrics, div) if not d], dtype=float)
        v = v[np.isfinite(v)]
        out[key] = ({"mean": float(v.mean()), "std": float(v.std()), "median": float(np.median(v)),
                     "p5": float(np.percentile(v, 5)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}
                    if v.size else None)
    return out


def monte_carlo(stage, controller, dists, n: int, *, seed: int = 0, rate_hz: float = 100.0, lines: int = 64,
                range_m: float = 10e-6, scan_seed: int = 0) -> MonteCarloResult:
    """Return the :class:`MonteCarloResult` of ``n`` stages drawn from ``dists``, scanned serially.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The nominal stage.
    controller : nanoscan.formats.Controller
    dists : sequence of Distribution
    n : int
        Number of stages (>= 1).
    seed : int
        Seed of the draws; ``scan_seed`` that of the simulator's noise (the same for every point).
    rate_hz, lines, range_m
        The raster of every scan.

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    ConfigError
        If ``n`` < 1.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"n must be an integer >= 1; got {n!r}")
    t0 = time.perf_counter()
    ctrl = controller_ss(controller)
    values = [draw_point(dists, seed, i) for i in range(n)]
    metrics = [scan_point(stage, controller, v, rate_hz=rate_hz, lines=lines, range_m=range_m, seed=scan_seed,
                          ctrl=ctrl) for v in values]
    return MonteCarloResult(values, metrics, summarize(metrics), time.perf_counter() - t0)
