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
import tomllib
from pathlib import Path

from nanoscan.errors import ConfigError
from nanoscan.experiments.reproduce import (
    Settings, State, _describe_stage, _nested_set, run_pipeline, step_design, step_identify, step_measure_frf,
    step_noise, step_scans, step_stage,
)
from nanoscan.formats import read_frf_csv
from nanoscan.report import Report
from nanoscan.stage import Stage
from nanoscan.stage.from_model import DEFAULTS, MODE_DAMPING_MAX

#: Default scan rates: percentages of the stage's first resonance (0.01 x f1 is ~27 Hz on yong2009).
DEFAULT_RATES = "1%,2%,4%"
#: A rate given as a percentage of the first resonance must lie in (0, MAX_RATE_PERCENT] %.
MAX_RATE_PERCENT = 25.0
#: Rates given in Hz must lie in (0, MAX_RATE_HZ] (the raster's turnaround needs a few samples a line).
MAX_RATE_HZ = 5000.0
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


# -- steps of the pipeline (besides reproduce's) ---------------------------------------------

def step_read_frf(st: State) -> str:
    """Read the measured FRF (``--frf``), keep a copy in the run as ``frf.csv``."""
    frf = read_frf_csv(st.settings.frf)
    st.data["frf"] = frf
    shutil.copyfile(st.settings.frf, st.dir / "frf.csv")
    sec = st.report.section("Measured FRF")
    sec.text(f"Read {st.settings.frf}: {frf.freq_hz.size} frequency points, {frf.freq_hz[0]:g} Hz to "
             f"{frf.freq_hz[-1]:g} Hz. No stage description: the stage is rebuilt from the identified model.")
    return f"{frf.freq_hz.size} frequency points"


def check_resonance(st: State) -> None:
    """Raise ConfigError unless the identified design models resonate inside the FRF's band, below fs/4."""
    frf = st.data["frf"]
    lo, hi = float(frf.freq_hz[0]), float(frf.freq_hz[-1])
    fs = _sample_rate(st)
    for ax in ("x", "y"):
        f1 = st.metrics["identification"][ax]["first_resonance_hz"]
        z1 = st.metrics["identification"][ax]["first_damping"]
        if not (lo <= f1 <= hi) or not z1 < MODE_DAMPING_MAX:
            raise ConfigError(f"FRF {ax}{ax}: no resonance in its band {lo:g}-{hi:g} Hz (the 2nd-order fit puts "
                              f"one at {f1:.4g} Hz with damping {z1:.3g}); the pipeline needs a lightly damped "
                              f"first mode (damping < {MODE_DAMPING_MAX:g}) inside the measured band")
        if f1 > fs / 4:
            raise ConfigError(f"FRF {ax}{ax}: first resonance {f1:.4g} Hz is above fs/4 = {fs / 4:g} Hz "
                              f"(sample rate {fs:g} Hz); sample faster or measure the stage's first mode")


def _sample_rate(st: State) -> float:
    stage = st.data.get("stage")
    if stage is not None:
        return float(stage.fs_hz)
    return _settings_rate(st.settings.stage_settings)


def _settings_rate(settings) -> float:
    """Return the sample rate of ``--settings`` (converters.sample_rate_hz), Stage.from_model's default otherwise."""
    default = DEFAULTS["converters"]["sample_rate_hz"][0]
    if settings is None:
        return default
    if isinstance(settings, dict):
        v = settings.get("converters", {}).get("sample_rate_hz", default)
        return float(v) if isinstance(v, (int, float)) and v > 0 else default
    try:
        doc = tomllib.loads(Path(settings).read_text(encoding="utf-8-sig"))
    except (OSError, tomllib.TOMLDecodeError):
        return default        # Stage.from_model reports a bad settings file in its own words
    v = doc.get("converters", {}).get("sample_rate_hz", default)
    return float(v) if isinstance(v, (int, float)) and v > 0 else default


def step_identify_checked(st: State) -> str:
    """``reproduce``'s identification, then the resonance checks of the pipeline."""
    detail = step_identify(st)
    check_resonance(st)
    return detail


def step_stage_from_model(st: State) -> str:
    """Rebuild a simulatable stage from the identified model and ``--settings``."""
    stage = Stage.from_model(st.dir / "model.json", st.settings.stage_settings)
    st.data["stage"] = stage
    detail = _describe_stage(st, stage)
    prov = getattr(stage, "provenance", None) or {}
    if prov:
        rows = [[k, str(v)] for k, v in sorted(prov.items()) if not isinstance(v, dict)][:60]
        st.report.sections[-1].table(["value", "source"], rows, caption="Where each value of the rebuilt stage comes from")
    return detail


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


def steps_for(settings: Settings) -> tuple:
    """Return the ``(title, step)`` pairs of a pipeline run (stage route or FRF route)."""
    w = f"H-infinity design ({settings.weights} weights) and verification"
    tail = ((w, step_design), ("open- and closed-loop raster scans", step_scans_at_rates),
            ("noise and resolution", step_noise))
    if settings.frf is not None:
        return (("read the measured FRF", step_read_frf), ("identify and reduce", step_identify_checked),
                ("rebuild the stage from the model", step_stage_from_model)) + tail
    return (("load the stage", step_stage), ("measure the FRF (random-noise experiment)", step_measure_frf),
            ("identify and reduce", step_identify_checked)) + tail


def pipeline(out, *, stage=None, frf=None, settings=None, weights: str = "auto", rates: str = DEFAULT_RATES,
             seed: int = 0, fast: bool = False, progress: bool = True) -> dict:
    """Run the whole pipeline on a stage or a measured FRF; return the metrics (also ``out/metrics.json``).

    Parameters
    ----------
    out : path
        The run directory (replaced as a whole at the end; nothing is written on failure).
    stage : str, path or Stage, optional
        A preset name, a stage TOML file or a Stage (the stage route). Exactly one of ``stage``
        and ``frf``.
    frf : path, optional
        A measured 2x2 FRF (CSV, ``docs/frf-format.md``): the FRF route.
    settings : path or dict, optional
        Converter, sensor and actuator settings for ``Stage.from_model`` (FRF route only).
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

    Returns
    -------
    dict
        The metrics (``docs/pipeline.md``).

    Raises
    ------
    ConfigError, FormatError, OutputError, FileNotFoundError
        Bad input (one line; nothing written).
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
    for p in (frf, settings):
        if isinstance(p, (str, Path)) and not Path(p).is_file():
            raise FileNotFoundError(f"{p}: not found (or not a file)")
    s = Settings.make(out, fast=fast, seed=seed, stage=stage)
    s.paper, s.weights, s.frf, s.stage_settings = False, weights, frf, settings
    name = Path(frf).name if frf is not None else (stage.name if isinstance(stage, Stage) else str(stage))
    rep = Report(f"nanoscan pipeline: {name}",
                 subtitle=("measured FRF -> identified model -> rebuilt stage" if frf is not None else "stage")
                 + f" -> {weights} weights -> scans at {', '.join(_spec_text(parsed))} -> noise"
                 + (" (--fast: shorter FRF and noise records)" if fast else ""))
    steps = steps_for(s)
    return run_pipeline(s, rep, steps, progress=progress, keep_failed=False,
                        prepare=lambda st: _prepare(st, parsed, frf, weights))


def _prepare(st: State, parsed, frf, weights) -> None:
    st.data["rates"] = parsed
    st.metrics["settings"] = {"route": "frf" if frf is not None else "stage", "weights": weights,
                              "rates": _spec_text(parsed)}
    _nested_set(st.metrics, "settings.seed", int(st.settings.seed))


__all__ = ["DEFAULT_RATES", "parse_rates", "pipeline", "resolve_rates", "steps_for"]
