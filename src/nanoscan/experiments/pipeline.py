"""``nanoscan pipeline``: the whole pipeline on any stage, or on a measured FRF only.

stage route (``pipeline STAGE``): measure the FRF on the stage -> identify -> reduce ->
design (``--weights auto`` by default) -> verify -> open- and closed-loop scans at ``--rates``
-> noise -> ``report.html`` and ``metrics.json``.

FRF route (``pipeline --frf FRF.csv [--settings S.toml]``): read the FRF -> identify ->
reduce -> rebuild a simulatable stage from the identified model and the settings
(``Stage.from_model``) -> design -> scans -> noise -> report. Only what the sensor sees is
reported from the scans: the rebuilt stage's "true" motion is a model's, not the stage's.

The steps are those of ``nanoscan reproduce`` (``experiments.reproduce``), run with
``paper=False``; unlike ``reproduce``, a failed run writes nothing (bad input: exit 2, a
design that cannot exist: exit 1, one line each). ``docs/pipeline.md`` describes the keys
of ``metrics.json``.
"""
from __future__ import annotations

import math
import re
import shutil
import warnings
from pathlib import Path

import numpy as np

from nanoscan import paper
from nanoscan.errors import ConfigError, InputNotFoundError
from nanoscan.experiments.reproduce import (
    Settings, State, _nested_set, first_resonance_hz, run_pipeline, step_identify, step_measure_frf, step_noise,
    step_scans,
)
from nanoscan.experiments.tolerance import DEFAULT_TOLERANCE, describe_box, parse_tolerance, step_design_tolerant
from nanoscan.formats import AXES, read_frf_csv
from nanoscan.formats.frf_csv import check_nyquist
from nanoscan.formats.meta import DefaultUsedWarning
from nanoscan.report import Report
from nanoscan.scan.raster_scan import stage_scan_range_limit
from nanoscan.stage import Stage, load, stage_summary
from nanoscan.stage.from_model import (
    DEFAULTS, MODE_DAMPING_MAX, _check_settings, _read_settings, _resolve, stage_from_model,
)
from nanoscan.stage.plots import plot_stage_frf

#: Default scan rates: percentages of the stage's first resonance (0.01 x f1 is ~27 Hz on yong2009).
DEFAULT_RATES = "1%,2%,4%"
#: A rate given as a percentage of the first resonance must lie in (0, MAX_RATE_PERCENT] %.
MAX_RATE_PERCENT = 25.0
#: Rates given in Hz must lie in (0, MAX_RATE_HZ] (the raster's turnaround needs a few samples a line).
MAX_RATE_HZ = 5000.0
#: Where the travel does not allow the paper's 10 um raster, the default scan range is this fraction of
#: the largest range a centred raster can have (head-room for the scan's overshoot).
RANGE_TRAVEL_FRACTION = 0.8
_RATE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(%|hz|Hz|HZ)?\s*$")


def parse_rates(spec: str) -> tuple:
    """Return the rates of ``--rates`` as ``(value, unit)`` pairs, unit ``"%"`` or ``"Hz"``.

    Parameters
    ----------
    spec : str
        Comma-separated rates: ``40,60,100`` or ``40Hz,...`` in Hz, ``1%,2%`` as percentages of
        the first resonance (mixing both is allowed).

    Returns
    -------
    tuple of (float, str)
        The rates in the order given.

    Raises
    ------
    ConfigError
        An empty list, an entry that is not a number, or a value out of its range.
    """
    items = [x for x in str(spec).split(",")]
    if not spec or not any(x.strip() for x in items):
        raise ConfigError(f"--rates must list at least one rate (Hz, or % of the first resonance); got {spec!r}")
    out = []
    for item in items:
        m = _RATE.match(item)
        if not m:
            raise ConfigError(f"--rates: each rate is a number in Hz or a percentage like 2%; got {item.strip()!r}")
        v, unit = float(m.group(1)), "%" if m.group(2) == "%" else "Hz"
        top = MAX_RATE_PERCENT if unit == "%" else MAX_RATE_HZ
        if not (math.isfinite(v) and 0 < v <= top):
            raise ConfigError(f"--rates: a rate in {unit} must be in (0, {top:g}]; got {item.strip()!r}")
        out.append((v, unit))
    return tuple(out)


def resolve_rates(rates, f1_hz: float) -> tuple:
    """Return the scan rates [Hz] of ``parse_rates`` pairs, percentages taken of ``f1_hz``.

    Rates are rounded to 0.01 Hz (they name the ``scans.<rate>`` keys); duplicates are dropped.

    Raises
    ------
    ConfigError
        A percentage with no finite first resonance to take it of.
    """
    out = []
    for v, unit in rates:
        if unit == "%":
            if not (math.isfinite(f1_hz) and f1_hz > 0):
                raise ConfigError(f"--rates {v:g}%: the stage has no resonance to take a percentage of; give rates in Hz")
            hz = round(v / 100.0 * f1_hz, 2)
        else:
            hz = round(v, 2)
        hz = int(hz) if hz == int(hz) else hz
        if hz not in out:
            out.append(hz)
    return tuple(out)


def _spec_text(rates) -> list:
    return [f"{v:g}{unit}" if unit == "%" else f"{v:g} Hz" for v, unit in rates]


# -- start-up checks: inputs decide, defaults fill the gaps, a conflict is an error ----------

def _used(plan: dict, key: str, value, source: str, default: bool) -> None:
    """Record the value a run uses for ``key`` and where it comes from (``plan["inputs"]``)."""
    plan["inputs"][key] = {"value": value, "source": source, "default": bool(default)}


def _frf_sample_rate(plan: dict, frf_path, frf, checked: dict, where: str) -> float:
    """Return the design's sample rate [Hz] of the FRF route: the FRF header's ``fs_hz``, else ``--settings``,
    else the default (warned); a settings value that contradicts the header is refused."""
    given = checked["converters"].get("sample_rate_hz")
    head = frf.meta.get("header", {}).get("fs_hz")
    if head is not None:
        check_nyquist(frf, head, str(frf_path))
        if given is not None and not math.isclose(float(given), head, rel_tol=1e-9):
            raise ConfigError(f"{where}: converters.sample_rate_hz = {float(given):g} Hz contradicts the FRF header of "
                              f"{frf_path} (fs_hz: {head:g} Hz); give one value (or drop the setting)")
        _used(plan, "sample_rate_hz", head, f"FRF header ({frf_path}: fs_hz)", False)
        return head
    if given is not None:
        _used(plan, "sample_rate_hz", float(given), f"settings ({where}: converters.sample_rate_hz)", False)
        return float(given)
    default, why = DEFAULTS["converters"]["sample_rate_hz"]
    line = (f"{frf_path}: no '# fs_hz:' header line and no converters.sample_rate_hz in --settings: the design uses "
            f"the default sample rate {default:g} Hz ({why.removeprefix('default: ')})")
    warnings.warn(line, DefaultUsedWarning, stacklevel=3)
    plan["warnings"].append(line)
    _used(plan, "sample_rate_hz", default, DEFAULTS["converters"]["sample_rate_hz"][1], True)
    return default


def _predicted_range_limit(frf, checked: dict, where: str) -> float:
    """Return the largest centred raster [m] of the stage ``Stage.from_model`` will rebuild, predicted from the
    FRF's lowest-frequency gain (the model's DC gain) and the settings (``scan.run.stage_scan_range_limit``)."""
    doc, _ = _resolve(checked, where)
    lim = math.inf
    for a, ax in enumerate(AXES):
        t = doc["axes"][ax]
        amp, sen = t["amplifier"], t["sensor"]
        if amp["gain"] == 0 or not amp["v_min"] < amp["v_max"]:
            continue                     # Stage.from_model names the bad setting
        reach = sen["gain_m_per_v"] * abs(frf.G[0, a, a]) * (amp["v_max"] - amp["v_min"]) / abs(amp["gain"])
        travel = t["travel_m"] if t["travel_m"] is not None else min(reach, 1e-2)
        head = min(amp["bias_v"] - amp["v_min"], amp["v_max"] - amp["bias_v"])
        lim = min(lim, travel, 2.0 * travel * head / (amp["v_max"] - amp["v_min"]))
    return lim


def choose_range(range_m, limit_m: float, what: str) -> dict:
    """Return ``{"value", "source", "default", "reason"}`` of the scan range [m] on a stage allowing ``limit_m``.

    Given: refused above ``limit_m``. Default: the paper's 10 um where the travel allows it,
    else ``RANGE_TRAVEL_FRACTION`` of ``limit_m``.

    Raises
    ------
    ConfigError
        ``range_m`` is not a finite number > 0, or above ``limit_m`` (one line naming the travel).
    """
    if range_m is not None:
        if isinstance(range_m, bool) or not isinstance(range_m, (int, float)) or not (math.isfinite(range_m)
                                                                                    and range_m > 0):
            raise ConfigError(f"--range must be a scan range in metres > 0; got {range_m!r}")
        if range_m > limit_m * (1 + 1e-12):
            raise ConfigError(f"--range {range_m:g} m is above the {limit_m:g} m a raster centred on the bias can "
                              f"span on {what} (its travel and actuator head-room); give --range <= {limit_m:g}")
        return {"value": float(range_m), "source": "--range", "default": False, "reason": "given"}
    if limit_m >= paper.SCAN_RANGE_M:
        return {"value": paper.SCAN_RANGE_M, "source": "default: the paper's 10 um x 10 um raster (Sec. 4)",
                "default": True, "reason": f"the travel allows it ({limit_m * 1e6:.3g} um)"}
    return {"value": RANGE_TRAVEL_FRACTION * limit_m, "default": True,
            "source": f"default: {100 * RANGE_TRAVEL_FRACTION:g} % of the largest raster on {what}",
            "reason": f"the paper's 10 um is beyond the {limit_m * 1e6:.3g} um a centred raster can span"}


def check_inputs(*, stage=None, frf=None, settings=None, range_m=None) -> dict:
    """Return the plan of a pipeline run, decided from its inputs before any work; refuse what conflicts.

    Parameters
    ----------
    stage : str, path or Stage, optional
        The stage route's stage (loaded here).
    frf, settings : path, optional
        The FRF route's measured FRF and ``--settings``.
    range_m : float, optional
        ``--range`` [m].

    Returns
    -------
    dict
        ``inputs``: ``{name: {"value", "source", "default"}}`` of every value a default could fill
        (``sample_rate_hz``, ``range_m``); ``range``: the scan-range decision (``choose_range``);
        ``warnings``: one line per default used loudly; ``stage`` (a Stage) or ``frf`` (an FRF),
        ``measured`` (what the FRF header sets for ``Stage.from_model``).

    Raises
    ------
    ConfigError, FormatError, FileNotFoundError
        One line: an FRF header value that is not allowed, an FRF above the header's fs/2, a
        settings value contradicting the header, bad settings, ``--range`` above the travel.
    """
    plan = {"inputs": {}, "warnings": []}
    if frf is None:
        st = stage if isinstance(stage, Stage) else load(stage)
        plan["stage"] = st
        _used(plan, "sample_rate_hz", float(st.fs_hz), f"the stage ({st.source or st.name})", False)
        limit, what = stage_scan_range_limit(st), f"stage {st.name!r}"
    else:
        data = read_frf_csv(frf)
        raw, where = _read_settings(settings)
        checked = _check_settings(raw, where)
        plan["frf"] = data
        fs_hz = _frf_sample_rate(plan, frf, data, checked, where)
        plan["measured"] = {"converters.sample_rate_hz": (fs_hz, plan["inputs"]["sample_rate_hz"]["source"])}
        limit = _predicted_range_limit(data, checked, where)
        what = "the stage rebuilt from the FRF (travel from --settings, or what its DC gain reaches)"
    plan["range"] = choose_range(range_m, limit, what)
    plan["range_given"] = range_m
    _used(plan, "range_m", plan["range"]["value"], plan["range"]["source"], plan["range"]["default"])
    return plan


# -- steps of the pipeline (besides reproduce's) ---------------------------------------------

def step_read_frf(st: State) -> str:
    """Record the measured FRF (``--frf``, read by ``check_inputs``), keep a copy in the run as ``frf.csv``."""
    frf = st.data["plan"]["frf"]
    st.data["frf"] = frf
    shutil.copyfile(st.settings.frf, st.dir / "frf.csv")
    hdr = frf.meta.get("header", {})
    sec = st.report.section("Measured FRF")
    sec.text(f"Read {st.settings.frf}: {frf.freq_hz.size} frequency points, {frf.freq_hz[0]:g} Hz to "
             f"{frf.freq_hz[-1]:g} Hz"
             + (f"; its header: " + ", ".join(f"{k} {v}" for k, v in hdr.items()) if hdr else "; no header values")
             + ". No stage description: the stage is rebuilt from the identified model.")
    return f"{frf.freq_hz.size} frequency points"


def check_resonance(st: State) -> None:
    """Raise ConfigError unless the identified design models resonate inside the FRF's band, below fs/4."""
    frf = st.data["frf"]
    lo, hi = float(frf.freq_hz[0]), float(frf.freq_hz[-1])
    fs_hz = _sample_rate(st)
    for ax in ("x", "y"):
        f1 = st.metrics["identification"][ax]["first_resonance_hz"]
        z1 = st.metrics["identification"][ax]["first_damping"]
        if not (lo <= f1 <= hi) or not z1 < MODE_DAMPING_MAX:
            raise ConfigError(f"FRF {ax}{ax}: no resonance in its band {lo:g}-{hi:g} Hz (the 2nd-order fit puts "
                              f"one at {f1:.4g} Hz with damping {z1:.3g}); the pipeline needs a lightly damped "
                              f"first mode (damping < {MODE_DAMPING_MAX:g}) inside the measured band")
        if f1 > fs_hz / 4:
            raise ConfigError(f"FRF {ax}{ax}: first resonance {f1:.4g} Hz is above fs/4 = {fs_hz / 4:g} Hz "
                              f"(sample rate {fs_hz:g} Hz); sample faster or measure the stage's first mode")


def _sample_rate(st: State) -> float:
    stage = st.data.get("stage")
    if stage is not None:
        return float(stage.fs_hz)
    return float(st.data["plan"]["inputs"]["sample_rate_hz"]["value"])


def step_identify_checked(st: State) -> str:
    """``reproduce``'s identification, then the resonance checks of the pipeline."""
    detail = step_identify(st)
    check_resonance(st)
    return detail


def step_stage_loaded(st: State) -> str:
    """The stage route's stage (loaded by ``check_inputs``) and its report section."""
    stage = st.data["plan"]["stage"]
    st.data["stage"] = stage
    return describe_stage(st, stage)


def step_stage_from_model(st: State) -> str:
    """Rebuild a simulatable stage from the identified model and ``--settings``; settle the scan range on it."""
    plan = st.data["plan"]
    stage = stage_from_model(st.dir / "model.json", st.settings.stage_settings,
                             name=str(st.settings.out / "model.json"), measured=plan["measured"])
    st.data["stage"] = stage
    # the range was checked against the predicted travel at start-up; now against the rebuilt stage's own
    limit = stage_scan_range_limit(stage)
    plan["range"] = choose_range(plan["range_given"], limit, f"the rebuilt stage {stage.name!r}")
    st.settings.range_m = plan["range"]["value"]
    _used(plan, "range_m", plan["range"]["value"], plan["range"]["source"], plan["range"]["default"])
    detail = describe_stage(st, stage)
    _provenance_table(st, stage)
    return detail


def _provenance_table(st: State, stage) -> None:
    """The rebuilt stage's provenance: one row per value (value, where it comes from), then the fit."""
    prov = getattr(stage, "provenance", None) or {}
    rows = [[k, _show(v["value"]), v["source"]] for k, v in sorted(prov.items()) if k != "fit"]
    if rows:
        st.report.sections[-1].table(["setting", "value", "source"], rows,
                                     caption="Where each value of the rebuilt stage comes from")
    fit = prov.get("fit")
    if fit:
        st.report.sections[-1].text(
            f"Fit: modes kept at {', '.join(f'{f:.1f}' for f in fit['modes_hz'])} Hz over the band "
            f"{fit['band_hz'][0]:g}-{fit['band_hz'][1]:g} Hz; sensor delay x {fit['delay_s']['x'] * 1e6:.2f} us, "
            f"y {fit['delay_s']['y'] * 1e6:.2f} us; worst relative misfit "
            + ", ".join(f"{k} {v:.3g}" for k, v in fit["rel_error"].items()) + f". Method: {fit['method']}.")


def _show(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def describe_stage(st: State, stage) -> str:
    """Write the stage's report section and ``stage.first_resonance_hz``: each mode once, in Hz."""
    summ = stage_summary(stage)
    cc = {k: ("-" if v is None else f"{v:.1f}") for k, v in summ["cross_coupling_db_100hz"].items()}
    _nested_set(st.metrics, "stage.first_resonance_hz", first_resonance_hz(stage))
    fig = st.figdir / "stage_frf.png"
    plot_stage_frf(stage, fig)
    modes = sorted(stage.modes, key=lambda m: m.freq_hz)
    sec = st.report.section("The stage")
    sec.text(f"Stage '{stage.name}': {stage.description}. Sample rate {stage.fs_hz:g} Hz. {len(modes)} modes: "
             + ", ".join(f"{m.freq_hz:.1f} Hz (damping {m.damping:.3g})" for m in modes)
             + f". Cross-coupling at 100 Hz: {cc['yx']} dB (y from x), {cc['xy']} dB (x from y). How each number was "
               "chosen: the stage file, or its provenance (Stage.from_model).")
    sec.figure(fig, "The stage's exact open-loop frequency responses.")
    return f"{stage.name}, {len(modes)} modes"


def step_scans_at_rates(st: State) -> str:
    """Resolve ``--rates`` against the first resonance, then ``reproduce``'s scans."""
    s = st.settings
    f1 = st.metrics["stage"]["first_resonance_hz"]
    s.rates_hz = resolve_rates(st.data["rates"], f1)
    st.data["rates_spec"] = _spec_text(st.data["rates"])
    if any(u == "%" for _, u in st.data["rates"]):
        st.data["rates_basis_hz"] = f1
    st.metrics.setdefault("settings", {})["rates_hz"] = list(s.rates_hz)
    return step_scans(st)


def step_inputs(st: State) -> str:
    """The report's table and ``metrics.inputs`` / ``metrics.defaults``: every value a default could fill, with its source."""
    plan = st.data["plan"]
    inputs = dict(plan["inputs"])
    stage = st.data.get("stage")
    for k, v in sorted(((getattr(stage, "provenance", None) or {}).items())):
        if k != "fit" and str(v["source"]).startswith("default"):
            inputs[f"stage.{k}"] = {"value": v["value"], "source": v["source"], "default": True}
    rng = plan["range"]
    st.metrics["inputs"] = {k: dict(v) for k, v in inputs.items()}
    st.metrics["inputs"]["range_m"]["reason"] = rng["reason"]
    st.metrics["defaults"] = sorted(k for k, v in inputs.items() if v["default"])
    st.metrics["settings"]["range_m"] = rng["value"]
    st.metrics["settings"]["sample_rate_hz"] = inputs["sample_rate_hz"]["value"]
    sec = st.report.section("Inputs and the defaults used")
    sec.text("What decided each value of the run: the inputs first (the FRF's header, --settings, --range, the "
             f"stage file); a default only where they say nothing. Scan range {rng['value'] * 1e6:.4g} um: "
             f"{rng['source']} ({rng['reason']})." + "".join(f" Warning: {w}." for w in plan["warnings"]))
    sec.table(["value", "used", "source", "default?"],
              [[k, _show(v["value"]), v["source"], "yes" if v["default"] else "no"] for k, v in inputs.items()])
    return f"{len(st.metrics['defaults'])} defaults used"


def steps_for(settings: Settings) -> tuple:
    """Return the ``(title, step)`` pairs of a pipeline run (stage route or FRF route)."""
    w = f"H-infinity design ({settings.weights} weights) for the tolerance, and verification"
    tail = (("inputs and the defaults used", step_inputs), (w, step_design_tolerant),
            ("open- and closed-loop raster scans", step_scans_at_rates), ("noise and resolution", step_noise))
    if settings.frf is not None:
        return (("read the measured FRF", step_read_frf), ("identify and reduce", step_identify_checked),
                ("rebuild the stage from the model", step_stage_from_model)) + tail
    return (("load the stage", step_stage_loaded), ("measure the FRF (random-noise experiment)", step_measure_frf),
            ("identify and reduce", step_identify_checked)) + tail


def pipeline(out, *, stage=None, frf=None, settings=None, weights: str = "auto", rates: str = DEFAULT_RATES,
             seed: int = 0, fast: bool = False, progress: bool = True, range_m: float | None = None,
             tolerance: str = DEFAULT_TOLERANCE) -> dict:
    """Run the whole pipeline on a stage or a measured FRF; return the metrics (also ``out/metrics.json``).

    Parameters
    ----------
    out : path
        The run directory (replaced as a whole at the end; nothing is written on failure).
    stage : str, path or Stage, optional
        A preset name, a stage TOML file or a Stage (the stage route). Exactly one of ``stage``
        and ``frf``.
    frf : path, optional
        A measured 2x2 FRF (CSV, ``docs/frf-format.md``): the FRF route. Its header's ``fs_hz``
        sets the design's sample rate.
    settings : path or dict, optional
        Converter, sensor and actuator settings for ``Stage.from_model`` (FRF route only); a
        ``converters.sample_rate_hz`` that contradicts the FRF header is refused.
    weights : {"auto", "paper"}
        Design weights (``design_stage``).
    rates : str
        Scan rates: ``"40,60,100"`` [Hz] or ``"1%,2%,4%"`` of the first resonance.
    seed : int
        Seed of every random source.
    fast : bool
        Shorter FRF and noise records.
    progress : bool
        Print the steps to stderr.
    range_m : float, optional
        Scan range [m] (default: the paper's 10 um where the travel allows it, else 80 % of the
        largest centred raster; ``choose_range``), checked against the travel before any work.
    tolerance : str
        The drift from the model the design must tolerate (``experiments.tolerance``): default
        ``DEFAULT_TOLERANCE`` (f1 +-15 %, gains +-10 %), ``"none"`` for the nominal design.

    Returns
    -------
    dict
        The metrics (``docs/pipeline.md``); ``inputs`` and ``defaults`` say where each value came from.

    Raises
    ------
    ConfigError, FormatError, OutputError, FileNotFoundError
        Bad input (one line; nothing written), checked before any work where it can be
        (``check_inputs``).
    DesignError, StepError
        The design or another step could not be done (nothing written).
    """
    if (stage is None) == (frf is None):
        raise ConfigError("pipeline needs exactly one of a STAGE (preset or TOML) and --frf FRF.csv")
    if settings is not None and frf is None:
        raise ConfigError("--settings applies to the --frf route only (a stage file holds its own settings)")
    if weights not in ("auto", "paper"):
        raise ConfigError(f"--weights must be 'auto' or 'paper'; got {weights!r}")
    parsed = parse_rates(rates)
    box = parse_tolerance(tolerance)
    for p in (frf, settings):
        if isinstance(p, (str, Path)) and not Path(p).is_file():
            raise InputNotFoundError(f"{p}: not found (or not a file)")
    plan = check_inputs(stage=stage, frf=frf, settings=settings, range_m=range_m)
    _used(plan, "weights", weights, "--weights" if weights != "auto" else "default: auto (weights placed on the stage)",
          weights == "auto")
    _used(plan, "rates", ",".join(_spec_text(parsed)), "--rates" if rates != DEFAULT_RATES else
          f"default: {DEFAULT_RATES} of the first resonance", rates == DEFAULT_RATES)
    _used(plan, "lines", Settings.lines, "default: the paper's 256 lines (Sec. 4)", True)
    _used(plan, "tolerance", tolerance, "--tolerance" if tolerance != DEFAULT_TOLERANCE else
          "default: f1 +-15 %, gains +-10 % (experiments.tolerance: a sample's mass, temperature)",
          tolerance == DEFAULT_TOLERANCE)
    if "stage" in plan:
        resolve_rates(parsed, first_resonance_hz(plan["stage"]))       # a bad rate before the work
    s = Settings.make(out, fast=fast, seed=seed, stage=stage)
    s.paper, s.weights, s.frf, s.stage_settings = False, weights, frf, settings
    s.range_m = plan["range"]["value"]
    name = Path(frf).name if frf is not None else (stage.name if isinstance(stage, Stage) else str(stage))
    rep = Report(f"nanoscan pipeline: {name}",
                 subtitle=("measured FRF -> identified model -> rebuilt stage" if frf is not None else "stage")
                 + f" -> {weights} weights, tolerance {'none' if box is None else describe_box(box)} -> scans at {', '.join(_spec_text(parsed))} -> noise"
                 + (" (--fast: shorter FRF and noise records)" if fast else ""))
    steps = steps_for(s)
    return run_pipeline(s, rep, steps, progress=progress, keep_failed=False,
                        prepare=lambda st: _prepare(st, parsed, frf, weights, plan, (str(tolerance), box)))


def _prepare(st: State, parsed, frf, weights, plan, tolerance) -> None:
    st.data["rates"] = parsed
    st.data["plan"] = plan
    st.data["tolerance"] = tolerance
    st.metrics["settings"] = {"route": "frf" if frf is not None else "stage", "weights": weights,
                              "rates": _spec_text(parsed)}
    _nested_set(st.metrics, "settings.seed", int(st.settings.seed))


__all__ = ["DEFAULT_RATES", "DEFAULT_TOLERANCE", "RANGE_TRAVEL_FRACTION", "check_inputs", "choose_range", "parse_rates", "pipeline",
           "resolve_rates", "steps_for"]
