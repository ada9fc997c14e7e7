"""Scans with feedforward: none, model inversion, or iterative learning control.

``track_scan(stage, controller, model, feedforward="ilc", ...)`` prepares the loop model and
the band, builds the inverse over the whole scan, learns (for ``"ilc"``) from the sensor
signals of repeated scans, and returns the final scan with its record. ``beyond_table``
runs every method at several rates for the report.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from nanoscan import progress
from nanoscan.errors import ConfigError, DivergenceError
from nanoscan.scan.raster_scan import ScanResult, scan_raster, scan_reference, simulate_raster
from nanoscan.scan.trajectory import Raster
from nanoscan.stage.model import AXES
from nanoscan.track import datadriven, ilc
from nanoscan.track.inversion import U_MARGIN, Band, Feedforward, check_drive, choose_band, inversion_feedforward
from nanoscan.track.loop import Loop, controller_sha256, make_loop

FEEDFORWARDS = ("none", "inversion", "ilc")
DEFAULT_ITERATIONS = 10
TOL_NM = 0.5               # stop when the repeatable in-band error is below 0.5 nm on both axes
STALL = 0.9                # ... or when an iteration removes less than 10 % of it
DIVERGE = 1.3              # diverged: the repeatable error is 30 % above the best seen (and above the tolerance)
DATA_DRIVEN_FRACTION = 0.25   # the data-driven learner looks at harmonics up to fs/4 by default
DRIVE_SHARE = 0.5          # the learned part beyond the model's band may use half of the drive the inverse leaves


@dataclass(frozen=True)
class Setup:
    """Everything a feedforward scan needs before it runs (built by :func:`prepare`).

    Attributes
    ----------
    stage, controller
        The stage scanned and its feedback controller.
    loop : Loop
        The loop model (identified plant, controller, hold, delay).
    band, ilc_band : Band
        Band of the inverse and of the learning.
    raster : Raster
        The raster scanned; ``reference_m`` (k0 + N, 2) is lead-in + raster [m], ``k0`` the
        lead-in length.
    inverse : Feedforward
        The model inverse over the whole scan (and the sensor aim).
    injection : str
        "plant" or "reference".
    lead_in_s : float
        Lead-in duration [s].
    effects : dict or None
        Simulator effects.
    """

    stage: object
    controller: object
    loop: Loop
    band: Band
    raster: Raster
    reference_m: np.ndarray
    k0: int
    inverse: Feedforward
    ilc_band: Band
    injection: str
    lead_in_s: float
    effects: dict | None

    def scan_key(self) -> dict:
        """Return the scan identity a learned signal is checked against."""
        r = self.raster
        return {"rate_hz": r.rate_hz, "range_m": r.range_m, "lines": r.lines, "fs_hz": r.fs_hz, "shape": r.shape,
                "lead_in_samples": self.k0, "injection": self.injection,
                "controller_sha256": controller_sha256(self.controller)}


def prepare(stage, controller, model, *, rate_hz=100.0, lines=256, range_m=10e-6, shape="triangle",
            lead_in_s=0.05, effects=None, frf=None, injection="plant", band=None) -> Setup:
    """Return the :class:`Setup` of a feedforward scan: loop model, band, raster and model inverse.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage that is scanned.
    controller : nanoscan.formats.Controller
        The feedback controller (feedforward needs a closed loop).
    model : control.StateSpace
        The identified continuous 2x2 model (u -> v, volts) the inverse is built from.
    rate_hz, lines, range_m, shape, lead_in_s
        The raster (see :func:`nanoscan.scan.raster_scan.run_scan`); ``"rounded"`` follows the band.
    effects : dict or None
        Simulator effects.
    frf : nanoscan.formats.FRF, optional
        The identification's FRF data: its fit error and coherence limit the band.
    injection : {"plant", "reference"}
        Where the feedforward enters.
    band : Band, optional
        Use this band instead of choosing one.

    Returns
    -------
    Setup

    Raises
    ------
    ConfigError
        Without a controller, or when the feedforward needs more than the actuators give.
    """
    if controller is None:
        raise ConfigError("--feedforward needs a --controller (closed loop); got none (open loop)")
    loop = make_loop(model, controller, stage, effects=effects)
    band = band if band is not None else choose_band(loop, frf=frf, injection=injection)
    r = scan_raster(stage, controller, rate_hz=rate_hz, lines=lines, range_m=range_m, shape=shape,
                    lead_in_s=lead_in_s, bandwidth_hz=band.pass_hz if shape == "rounded" else None)
    ref, k0 = scan_reference(r, lead_in_s)
    inv = inversion_feedforward(loop, stage, ref, band, injection=injection)
    check_drive(stage, inv.drive_v, r.rate_hz)
    return Setup(stage=stage, controller=controller, loop=loop, band=band, raster=r, reference_m=ref, k0=k0,
                 inverse=inv, ilc_band=ilc.choose_ilc_band(loop, injection=injection), injection=injection, lead_in_s=lead_in_s, effects=effects)


def base_signal(setup: Setup) -> np.ndarray:
    """Return the model inverse as the injected signal (u_ff [V] or loop reference [m])."""
    return setup.inverse.u_ff_v if setup.injection == "plant" else setup.inverse.reference_m


def signal_with(setup: Setup, coef: np.ndarray, k: np.ndarray, plan=None) -> np.ndarray:
    """Return the model inverse plus the learned correction ``coef`` (harmonics ``k``) as the injected signal."""
    r = setup.raster
    plan = plan if plan is not None else ilc.learn_plan(k, r.rate_hz, r.fs_hz, r.line, r.lines, setup.k0)
    scale = [setup.stage.sensor_gain(a) for a in AXES] if setup.injection == "reference" else (1.0, 1.0)
    return plan.synthesize(coef, base_signal(setup), scale)


def scan_with(setup: Setup, signal: np.ndarray | None, *, seed: int = 0) -> ScanResult:
    """Return the scan of ``setup`` with the injected ``signal`` (None: feedback only, no feedforward).

    Parameters
    ----------
    setup : Setup
        The prepared scan.
    signal : (k0 + N, 2) array or None
        u_ff [V] (plant injection) or the loop reference [m] (reference injection).
    seed : int
        Simulator seed.

    Returns
    -------
    ScanResult
    """
    kw = dict(seed=seed, effects=setup.effects, lead_in_s=setup.lead_in_s)
    if signal is None:
        return simulate_raster(setup.stage, setup.controller, setup.raster, **kw)
    if setup.injection == "plant":
        return simulate_raster(setup.stage, setup.controller, setup.raster, sim_reference=setup.inverse.reference_m,
                               u_ff=signal, **kw)
    return simulate_raster(setup.stage, setup.controller, setup.raster, sim_reference=signal, **kw)


def aim_errors_nm(setup: Setup, res: ScanResult) -> dict:
    """Return the measured errors against the aim over the window: {"x": X RMS, "y": Y line RMS} [nm]."""
    m = res.metrics
    win = setup.raster.x_central
    ex = setup.inverse.aim_m[setup.k0:, 0][win] - res.measured[win, 0]
    return {"x": float(np.sqrt(np.mean(ex**2)) * 1e9), "y": float(m.y_line_rms_measured * 1e9)}


@dataclass(frozen=True)
class ILCResult:
    """The record of a learning run.

    Attributes
    ----------
    coef : (K, 2) complex ndarray
        The kept correction (the best iteration's), harmonics of the line rate.
    k : (K,) int ndarray
        Harmonic numbers.
    iterations : int
        Scans run while learning (the first with the model inverse alone).
    best_iteration : int
        The iteration whose correction is kept (0: the model inverse alone).
    stop_reason : str
        One line: converged, stalled, the cap, or diverged (and what was kept).
    diverged : bool
        True if learning stopped because the error grew: the whole measured error, or the
        repeatable in-band error the learner sees. The kept correction is then that of the
        iteration with the smallest whole measured error.
    history : list of dict
        Per iteration: measured ``x`` (against the aim) and ``y`` (line) RMS [nm], and the
        repeatable in-band error ``x_repeatable``, ``y_repeatable`` [nm] the learner sees.
    convergence : ilc.Convergence
        The monotone-convergence check on the model and its spread.
    compute_s : list of float
        CPU time of each learning update [s] (the scans themselves excluded; CPU time, so that
        other processes on the machine do not count).
    compute_wall_s : list of float
        Wall-clock time of each learning update [s].
    band_hz : float
        The band learned in: the highest harmonic learned, in the model's band or where the
        data-driven estimate was confident [Hz].
    data_driven : bool
        Whether the per-harmonic plant estimate was used.
    confident_hz : list of float
        The harmonics where the estimate became confident [Hz].
    """

    coef: np.ndarray
    k: np.ndarray
    iterations: int
    best_iteration: int
    stop_reason: str
    diverged: bool
    history: list = field(default_factory=list)
    convergence: object = None
    compute_s: list = field(default_factory=list)
    compute_wall_s: list = field(default_factory=list)
    band_hz: float = float("nan")
    data_driven: bool = False
    confident_hz: list = field(default_factory=list)


def _repeatable_nm(E: np.ndarray, sg: np.ndarray, weight=None) -> np.ndarray:
    """Return the (2,) RMS [nm] of the periodic error with harmonics E (K, 2) [V] (optionally weighted by Q)."""
    w = 1.0 if weight is None else np.asarray(weight)[:, None] ** 2
    return np.sqrt(2.0 * np.sum(w * np.abs(E) ** 2, axis=0)) * sg * 1e9


def _diverged(total: float, best_total: float, j: int, tol_nm: float) -> str | None:
    """Return the divergence reason when the whole measured error has grown (None: it has not).

    The whole measured error (``aim_errors_nm``: X against the aim, Y line RMS, the larger) is
    judged, not only the in-band part the learner reaches: on a loop that is unstable on the
    stage the error grows outside the learning band while the in-band part may still shrink.
    """
    if total > DIVERGE * best_total and total - best_total > tol_nm:
        return (f"diverged at iteration {j}: measured error {total:.2f} nm > {DIVERGE:g} x the smallest "
                f"{best_total:.2f} nm")
    return None


def _stop(rep: float, prev: float | None, best: float, j: int, iterations: int, tol_nm: float) -> str | None:
    """Return the stop reason after iteration j (None: go on)."""
    if rep > DIVERGE * best and rep - best > tol_nm:
        return f"diverged at iteration {j}: repeatable error {rep:.2f} nm > {DIVERGE:g} x best {best:.2f} nm"
    if rep <= tol_nm:
        return f"converged at iteration {j}: repeatable in-band error {rep:.2f} nm <= {tol_nm:g} nm"
    if prev is not None and rep > STALL * prev:
        return (f"settled at iteration {j}: the last update removed less than {1 - STALL:.0%} "
                f"({prev:.2f} -> {rep:.2f} nm; the rest is noise or outside the band)")
    if j >= iterations:
        return f"stopped at the iteration cap {iterations}: repeatable error {rep:.2f} nm"
    return None


class _DataDriven:
    """The per-harmonic plant estimate of a learning run and its record (``nanoscan.track.datadriven``)."""

    def __init__(self, setup: Setup, h, plan, on: bool):
        self.on, self.plan, self.h = on, plan, h
        f, band = h.freq_hz, setup.band
        delta = np.interp(np.log(np.maximum(f, 1e-9)), np.log(band.freq_hz), band.delta, right=np.inf) \
            if band.freq_hz is not None and f.size else np.full(f.size, np.inf)
        self.est = datadriven.prior(h.response, delta)
        self.prev = None                                     # (coef, E) of the previous scan
        self.confident = np.zeros(f.size, bool)
        self.outside = h.q <= 0                              # beyond the model's learning band
        resp = setup.loop.responses(f) if f.size else None  # the drive per unit of correction
        self.drive = (np.broadcast_to(np.eye(2), (f.size, 2, 2)) if setup.injection == "plant" or resp is None
                      else resp["K"] @ resp["S"])
        self.headroom = _headroom(setup.stage, setup.inverse.drive_v) * DRIVE_SHARE
        self.capped = 0

    def cap(self, coef):
        """Return ``coef`` with its part beyond the model's band scaled to fit the actuator's headroom.

        The learner never asks the actuator for more than it has: the peak bound
        sum_k 2 |D_k C_k| of the extension harmonics (D: drive per unit of correction) is
        kept within ``DRIVE_SHARE`` of what the inverse leaves of the limits, per axis.
        """
        ext = np.where(self.outside[:, None], coef, 0)
        peak = 2.0 * np.sum(np.abs((self.drive @ ext[:, :, None])[:, :, 0]), axis=0)
        ratio = float(np.min(self.headroom / np.maximum(peak, 1e-300)))
        if ratio >= 1.0:
            return coef
        self.capped += 1
        return np.where(self.outside[:, None], coef * ratio, coef)

    def next(self, coef, E, error_v):
        """Return the next correction after the scan with ``coef`` measured ``E`` (model learner when off)."""
        if not self.on:
            return self.h.q[:, None] * (coef + (self.h.learn @ E[:, :, None])[:, :, 0])
        if self.prev is not None:
            even, odd = self.plan.parity_harmonics(error_v)
            datadriven.update(self.est, coef - self.prev[0], E - self.prev[1], datadriven.noise_variance(even, odd))
        self.prev = (coef.copy(), E.copy())
        st = datadriven.step(self.est, coef, E, q_model=self.h.q, learn_model=self.h.learn, beta=self.beta)
        self.confident = self.confident | st.confident
        return self.cap(st.coef)

    def weight(self) -> np.ndarray:
        """Return the weight of each harmonic in the learner's score: Q, and 1 where the estimate is confident."""
        return np.where(self.confident, 1.0, self.h.q)

    def band_hz(self, model_band: Band) -> float:
        """Return the band learned in: the highest harmonic learned (confident, or in the model's band) [Hz]."""
        f = self.h.freq_hz[(self.h.q > 0) | self.confident]
        return float(f.max()) if f.size else 0.0


def _headroom(stage, drive_v: np.ndarray) -> np.ndarray:
    """Return the (2,) drive [V] the inverse leaves to the actuator and DAC limits (95 %), per axis."""
    dac = stage.converters.range_v
    out = np.empty(2)
    for a, ax in enumerate(AXES):
        lo, hi = stage.axes[ax].amplifier.u_limits()
        lo, hi = max(lo, -dac) * U_MARGIN, min(hi, dac) * U_MARGIN
        out[a] = max(0.0, min(hi - float(drive_v[:, a].max()), float(drive_v[:, a].min()) - lo))
    return out


def _learn_harmonics(setup: Setup, beta: float, data_driven: bool, band_hz):
    """Return the harmonics of a learning run: to the model's learning band, or to ``band_hz`` when data-driven."""
    r = setup.raster
    nyq = r.fs_hz / 2.0
    if band_hz is None:
        band_hz = DATA_DRIVEN_FRACTION * r.fs_hz if data_driven else setup.ilc_band.stop_hz
    if not (isinstance(band_hz, (int, float, np.floating)) and r.rate_hz < float(band_hz) <= nyq):
        raise ConfigError(f"band_hz (the learned band) must be in ({r.rate_hz:g}, fs/2 = {nyq:g}] Hz; got {band_hz!r}")
    return ilc.harmonics(setup.loop, r.rate_hz, setup.ilc_band, injection=setup.injection, beta=beta,
                         extend_hz=float(band_hz))


def learn(setup: Setup, *, iterations: int = DEFAULT_ITERATIONS, tol_nm: float = TOL_NM, seed: int = 0,
          start: np.ndarray | None = None, beta: float = ilc.BETA, data_driven: bool = True,
          band_hz: float | None = None) -> ILCResult:
    """Return the :class:`ILCResult` of learning a correction over repeated scans of ``setup``.

    Each iteration scans the whole raster (seed ``seed + 1 + j``: fresh noise every time, as
    in a lab), measures the sensor error against the aim, and updates the line-rate harmonics
    of the correction (``nanoscan.track.ilc``). Only ``ScanResult.measured`` is read. With
    ``data_driven`` (default) the learner estimates the loop's response at every harmonic up
    to ``band_hz`` from its own scans and learns with it where the estimate is confident
    (``nanoscan.track.datadriven``); elsewhere the model's robust learner is kept.

    Parameters
    ----------
    setup : Setup
        The prepared scan (:func:`prepare`).
    iterations : int
        Cap on learning updates, in [0, 100].
    tol_nm : float
        Stop when the repeatable in-band error is at most this on both axes [nm].
    seed : int
        Base seed of the learning scans.
    start : (K, 2) complex array, optional
        Correction to start from (a learned file's); default zero (the model inverse alone).
    beta : float
        Learning gain in (0, 1].
    data_driven : bool
        Learn beyond the model's band with the per-harmonic estimate.
    band_hz : float, optional
        Highest harmonic learned [Hz], in (rate_hz, fs/2]; default fs/4 (data-driven) or the
        model's learning band.

    Returns
    -------
    ILCResult

    Raises
    ------
    ConfigError
        For an iteration count, tolerance or band out of range.
    """
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or not 0 <= iterations <= 100:
        raise ConfigError(f"iterations must be an integer in [0, 100]; got {iterations!r}")
    if not (isinstance(tol_nm, (int, float)) and tol_nm > 0):
        raise ConfigError(f"tol_nm must be a number > 0 nm; got {tol_nm!r}")
    r = setup.raster
    h = _learn_harmonics(setup, beta, data_driven, band_hz)
    conv = ilc.convergence(setup.loop, h, injection=setup.injection)
    plan = ilc.learn_plan(h.k, r.rate_hz, r.fs_hz, r.line, r.lines, setup.k0)
    if start is not None and np.shape(start) != (h.k.size, 2):
        raise ConfigError(f"start correction must have shape ({h.k.size}, 2) (the harmonics of this band); "
                          f"got {np.shape(start)}: learn it again")
    coef = np.zeros((h.k.size, 2), dtype=complex) if start is None else np.array(start, dtype=complex)
    dd = _DataDriven(setup, h, plan, data_driven)
    dd.beta = beta
    out = _iterate(setup, h, plan, dd, coef, iterations=iterations, tol_nm=tol_nm, seed=seed)
    return ILCResult(convergence=conv, band_hz=dd.band_hz(setup.ilc_band), data_driven=data_driven,
                     confident_hz=[float(f) for f in h.freq_hz[dd.confident]], **out)


def _iterate(setup: Setup, h, plan, dd: _DataDriven, coef, *, iterations, tol_nm, seed) -> dict:
    """Run the learning scans; return the ILCResult fields but the convergence check and the band."""
    sg = np.array([setup.stage.sensor_gain(a) for a in AXES])
    aim_m = setup.inverse.aim_m[setup.k0:]
    history, compute, wall, seen, j = [], [], [], [], 0     # seen: (E, coef) of every scan
    smallest = (np.inf, 0, coef.copy())                      # by the whole measured error
    sig = signal_with(setup, coef, h.k, plan)
    with progress.task("ILC learning", total=iterations, unit="iterations") as t:
        while True:
            try:
                res = scan_with(setup, sig, seed=seed + 1 + j)
            except DivergenceError as exc:
                if j == 0:
                    raise                                        # the loop itself runs away: nothing to learn
                reason = f"diverged at iteration {j}: {' '.join(str(exc).split())}"
                break
            t0, c0 = time.perf_counter(), time.process_time()    # one update: harmonics, stop test, new signal
            err_v = (aim_m - res.measured) / sg[None, :]
            E = plan.error_harmonics(err_v)
            rep = _repeatable_nm(E, sg)
            history.append(dict(aim_errors_nm(setup, res), x_repeatable=float(rep[0]), y_repeatable=float(rep[1])))
            seen.append((E, coef.copy()))
            # the part the learner can reach, every scan weighed alike (the data-driven weight grows)
            scores = [float(_repeatable_nm(e, sg, dd.weight()).max()) for e, _ in seen]
            best = int(np.argmin(scores))
            best = (scores[best], best, seen[best][1])
            score, prev = scores[-1], (scores[-2] if j else None)
            total = max(history[-1]["x"], history[-1]["y"])
            total = total if np.isfinite(total) else np.inf
            if total < smallest[0]:
                smallest = (total, j, coef.copy())
            reason = _diverged(total, smallest[0], j, tol_nm) or _stop(score, prev, best[0], j, iterations, tol_nm)
            if reason is not None:
                break
            coef = dd.next(coef, E, err_v)
            sig = signal_with(setup, coef, h.k, plan)
            compute.append(time.process_time() - c0)
            wall.append(time.perf_counter() - t0)
            j += 1
            t.advance()
    diverged = reason.startswith("diverged")
    if diverged:
        best = smallest                                      # the iteration with the smallest measured error
        reason += f"; kept iteration {best[1]}"
    return dict(coef=best[2], k=h.k, iterations=j + 1, best_iteration=best[1], stop_reason=reason,
                diverged=diverged, history=history, compute_s=compute, compute_wall_s=wall)
