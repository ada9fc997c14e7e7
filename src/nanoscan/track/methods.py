"""One call per method: ``track_scan`` (none, inversion, ilc), ``beyond_runs`` / ``beyond_table`` for the report
(``raster_shapes``: the shape of each raster and its linear span beside the central window).

``perturbed_stage`` makes the robustness stages of issue 12: first resonances and gains
scaled, by editing the stage's TOML text (``nanoscan.stage.loader.dumps``) and loading it back.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass

from nanoscan.errors import ConfigError
from nanoscan.scan.raster_scan import ScanResult, run_scan, simulate_raster
from nanoscan.stage.loader import dumps, parse_stage
from nanoscan.track.learned import LearnedSignal
from nanoscan.track.feedforward_scan import DEFAULT_ITERATIONS, FEEDFORWARDS, TOL_NM, ILCResult, Setup, base_signal, learn
from nanoscan.track.feedforward_scan import prepare, scan_with, signal_with
from nanoscan.track.shape import is_linear_over_window, linear_span_m, window_span_m

BEYOND_RATES_HZ = (40, 60, 100, 270, 540)      # issue 12: the paper's rates, 10 % and 20 % of the first mode
BEYOND_KEYS = ("x_rms_true_nm", "y_line_rms_true_nm", "x_rms_measured_nm", "y_line_rms_measured_nm")


@dataclass(frozen=True)
class TrackResult:
    """A scan with feedforward and how it came about.

    Attributes
    ----------
    scan : ScanResult
        The final scan (seed as asked).
    feedforward : str
        "none", "inversion" or "ilc".
    setup : Setup or None
        Loop model, band, raster and model inverse (None for "none").
    ilc : ILCResult or None
        The learning record ("ilc" only; None when a learned signal was replayed as is).
    learned : LearnedSignal or None
        The learned signal ("ilc"), ready for :func:`nanoscan.track.save_learned`.
    """

    scan: ScanResult
    feedforward: str
    setup: Setup | None = None
    ilc: ILCResult | None = None
    learned: LearnedSignal | None = None

    def ilc_dict(self) -> dict:
        """Return the JSON-ready learning record: ``iterations``, ``error_history_nm``, ``stop_reason``, ..."""
        if self.learned is None:
            return {}
        hist = self.learned.history
        return {key: hist[key] for key in ("iterations", "best_iteration", "stop_reason", "diverged",
                                           "error_history_nm", "convergence", "compute_ms", "band_hz") if key in hist}


def _learned_from(setup: Setup, res: ILCResult, prior: dict | None = None) -> LearnedSignal:
    hist = [{"x": h["x"], "y": h["y"], "x_repeatable": h["x_repeatable"], "y_repeatable": h["y_repeatable"]}
            for h in res.history]
    record = {"iterations": res.iterations, "best_iteration": res.best_iteration, "stop_reason": res.stop_reason,
              "diverged": res.diverged, "error_history_nm": hist, "convergence": res.convergence.to_dict(),
              "compute_ms": [t * 1e3 for t in res.compute_s], "compute_wall_ms": [t * 1e3 for t in res.compute_wall_s],
              "band_hz": {"inverse": [setup.band.pass_hz, setup.band.stop_hz],
                          "learning": [setup.ilc_band.pass_hz, setup.ilc_band.stop_hz],
                          "learned": res.band_hz, "data_driven": res.data_driven,
                          "confident": res.confident_hz}}
    if prior:
        record["previous"] = prior
    return LearnedSignal(signal=signal_with(setup, res.coef, res.k), coef=res.coef, k=res.k, scan=setup.scan_key(),
                         history=record)


def track_scan(stage, controller, model=None, *, feedforward: str = "none", rate_hz: float = 100.0, lines: int = 256,
               range_m: float = 10e-6, shape: str = "triangle", seed: int = 0, effects=None, lead_in_s: float = 0.05,
               iterations: int | None = None, tol_nm: float = TOL_NM, learned: LearnedSignal | None = None,
               frf=None, injection: str = "plant", learned_source: str = "learned signal", u_ff=None) -> TrackResult:
    """Return the :class:`TrackResult` of a scan with feedforward ``feedforward``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage scanned.
    controller : nanoscan.formats.Controller or None
        Feedback controller (None only with ``feedforward="none"``: open loop).
    model : control.StateSpace, optional
        Identified continuous 2x2 model (``nanoscan.formats.lti_json.load("model.json")``); needed for
        "inversion" and "ilc".
    feedforward : {"none", "inversion", "ilc"}
        The method.
    rate_hz, lines, range_m, shape, seed, effects, lead_in_s
        The scan (as :func:`nanoscan.scan.raster_scan.run_scan`; ``shape="rounded"`` follows the band).
    iterations : int, optional
        ILC cap (default 10; 0 when ``learned`` is given: replay it).
    tol_nm : float
        ILC tolerance on the repeatable in-band error [nm].
    learned : LearnedSignal, optional
        A learned signal to reuse (refused, one line, if it belongs to another scan).
    frf : FRF, optional
        The identification's FRF (fit error and coherence limit the band).
    injection : {"plant", "reference"}
        Where the feedforward enters.
    learned_source : str
        Name of the learned signal's file, for messages.
    u_ff : callable, optional
        With ``feedforward="none"``: a plant-input signal ``u_ff(n) -> (n, 2)`` [V] (``run_scan``),
        e.g. the drift monitor's dither.

    Returns
    -------
    TrackResult

    Raises
    ------
    ConfigError
        Unknown method, missing model or controller, a learned signal from another scan, or a
        rate the feedforward cannot follow within the actuator limits.
    """
    if feedforward not in FEEDFORWARDS:
        raise ConfigError(f"feedforward must be one of {', '.join(FEEDFORWARDS)}; got {feedforward!r}")
    if feedforward == "none":
        if learned is not None:
            raise ConfigError("--learned needs --feedforward ilc; got --feedforward none")
        res = run_scan(stage, controller, rate_hz=rate_hz, lines=lines, range_m=range_m, seed=seed, effects=effects,
                       shape=shape, lead_in_s=lead_in_s, u_ff=u_ff)
        return TrackResult(scan=res, feedforward="none")
    if u_ff is not None:
        raise ConfigError(f"a plant-input signal (--dither-mv) applies to --feedforward none only; got {feedforward}")
    if model is None:
        raise ConfigError(f"--feedforward {feedforward} needs the identified model (model.json); got none")
    setup = prepare(stage, controller, model, rate_hz=rate_hz, lines=lines, range_m=range_m, shape=shape,
                    lead_in_s=lead_in_s, effects=effects, frf=frf, injection=injection)
    if feedforward == "inversion":
        if learned is not None:
            raise ConfigError("--learned needs --feedforward ilc; got --feedforward inversion")
        return TrackResult(scan=scan_with(setup, base_signal(setup), seed=seed), feedforward="inversion", setup=setup)
    return _track_ilc(setup, seed=seed, iterations=iterations, tol_nm=tol_nm, learned=learned, source=learned_source)


def _track_ilc(setup: Setup, *, seed, iterations, tol_nm, learned, source) -> TrackResult:
    """Learn (or replay, or continue) the ILC correction of ``setup``; return the final scan."""
    start, prior = None, None
    if learned is not None:
        learned.check_matches(setup.scan_key(), source=source)
        if iterations in (None, 0):
            if learned.signal.shape != setup.reference_m.shape:
                raise ConfigError(f"{source}: signal has {learned.signal.shape[0]} samples, this scan "
                                  f"{setup.reference_m.shape[0]}; learn it again")
            scan = scan_with(setup, learned.signal, seed=seed)
            return TrackResult(scan=scan, feedforward="ilc", setup=setup, ilc=None, learned=learned)
        start, prior = learned.coef, learned.history
    res = learn(setup, iterations=DEFAULT_ITERATIONS if iterations is None else iterations, tol_nm=tol_nm,
                seed=seed, start=start)
    sig = _learned_from(setup, res, prior)
    return TrackResult(scan=scan_with(setup, sig.signal, seed=seed), feedforward="ilc", setup=setup, ilc=res,
                       learned=sig)


def beyond_runs(stage, controller, model, rates=BEYOND_RATES_HZ, *, lines: int = 256, range_m: float = 10e-6,
                shape: str = "rounded", seed: int = 0, frf=None, iterations: int = DEFAULT_ITERATIONS,
                effects=None, include_open: bool = True) -> dict:
    """Return {method: {rate_hz: TrackResult}} for open loop, feedback only, inversion and ILC.

    Parameters
    ----------
    stage, controller, model
        As :func:`track_scan`.
    rates : sequence of float
        Line rates [Hz].
    lines, range_m, shape, seed, effects
        The scans (every method scans the same raster).
    frf : FRF, optional
        Identification FRF for the band.
    iterations : int
        ILC cap.
    include_open : bool
        Also run the open loop (method key "open").

    Returns
    -------
    dict
        Keys "open" (if asked), "none", "inversion", "ilc"; inner keys the rates as given.
    """
    methods = (("open",) if include_open else ()) + FEEDFORWARDS
    out = {m: {} for m in methods}
    for rate in rates:
        setup = prepare(stage, controller, model, rate_hz=rate, lines=lines, range_m=range_m, shape=shape,
                        effects=effects, frf=frf)
        kw = dict(seed=seed, effects=effects, lead_in_s=setup.lead_in_s)
        if include_open:
            out["open"][rate] = TrackResult(scan=simulate_raster(stage, None, setup.raster, **kw), feedforward="open")
        out["none"][rate] = TrackResult(scan=scan_with(setup, None, seed=seed), feedforward="none", setup=setup)
        out["inversion"][rate] = TrackResult(scan=scan_with(setup, base_signal(setup), seed=seed),
                                             feedforward="inversion", setup=setup)
        out["ilc"][rate] = _track_ilc(setup, seed=seed, iterations=iterations, tol_nm=TOL_NM, learned=None,
                                      source="")
    return out


def beyond_table(stage, controller, model, rates=BEYOND_RATES_HZ, *, runs: dict | None = None, **kwargs) -> dict:
    """Return ``{method: {rate: {x_rms_true_nm, y_line_rms_true_nm, x_rms_measured_nm, y_line_rms_measured_nm}}}``.

    Methods "none" (H-inf alone), "inversion", "ilc" and "open" (open loop); rate keys are
    ``f"{rate:g}"`` strings, as metrics.json's ``beyond.<method>.<rate>.*`` wants them.

    Parameters
    ----------
    stage, controller, model, rates
        As :func:`beyond_runs`.
    runs : dict, optional
        The output of :func:`beyond_runs` (then nothing is simulated again).
    **kwargs
        Passed to :func:`beyond_runs`.

    Returns
    -------
    dict
    """
    runs = runs if runs is not None else beyond_runs(stage, controller, model, rates, **kwargs)
    table = {}
    for method, by_rate in runs.items():
        table[method] = {}
        for rate, tr in by_rate.items():
            m = tr.scan.metrics.to_dict_nm()
            table[method][f"{float(rate):g}"] = {key: float(m[key]) for key in BEYOND_KEYS}
    return table


def raster_shapes(runs: dict) -> dict:
    """Return ``{rate: {"shape", "linear_m", "window_m", "linear_over_window"}}`` of the rasters of ``runs``.

    The label every tracking figure carries (``nanoscan.track.shape``): a ``rounded`` raster
    curves inside the central window at high rates, so its figures are not those of a raster
    with evenly spaced pixels. ``runs`` is the output of :func:`beyond_runs`; rate keys as
    :func:`beyond_table`'s.
    """
    out = {}
    for rate, tr in runs["none"].items():
        r = tr.setup.raster
        out[f"{float(rate):g}"] = {"shape": r.shape, "linear_m": linear_span_m(r), "window_m": window_span_m(r),
                                   "linear_over_window": is_linear_over_window(r)}
    return out


def perturbed_stage(stage, *, freq_scale: float = 1.0, gain_scale: float = 1.0, name: str | None = None):
    """Return ``stage`` with its first resonance per axis scaled by ``freq_scale`` and every gain by ``gain_scale``.

    The stage is written as TOML (``nanoscan.stage.loader.dumps``), the copy edited (the
    first mode of each axis: ``freq_hz``; every mode's ``gain_*`` and the feed-through) and
    loaded back through the validating loader.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage to copy.
    freq_scale, gain_scale : float
        Factors (e.g. 0.9 for 10 % lower), in [0.5, 2].
    name : str, optional
        Name of the copy (default ``<name>_f<freq_scale>_g<gain_scale>``).

    Returns
    -------
    nanoscan.stage.Stage
    """
    for label, v in (("freq_scale", freq_scale), ("gain_scale", gain_scale)):
        if not 0.5 <= float(v) <= 2.0:
            raise ConfigError(f"{label} must be in [0.5, 2]; got {v!r}")
    doc = tomllib.loads(dumps(stage))
    first = {stage.modes_of(ax)[0].name for ax in ("x", "y") if stage.modes_of(ax)}
    for mode in doc["modes"]:
        if mode["name"] in first:
            mode["freq_hz"] = mode["freq_hz"] * freq_scale
        for key in ("gain_xx", "gain_xy", "gain_yx", "gain_yy"):
            mode[key] = mode[key] * gain_scale
    for key in doc.get("feedthrough", {}):
        doc["feedthrough"][key] = doc["feedthrough"][key] * gain_scale
    doc["name"] = name or f"{stage.name}_f{round(freq_scale * 100)}_g{round(gain_scale * 100)}"
    return parse_stage(doc, source=f"{stage.name} with first resonances x {freq_scale:g}, gains x {gain_scale:g}")
