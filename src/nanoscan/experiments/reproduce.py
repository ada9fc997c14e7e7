"""``nanoscan reproduce``: the paper end to end on the built-in stage ``yong2009``.

measure the FRF -> identify -> reduce -> design with the paper's weights -> raster scans
at 40, 60 and 100 Hz in open and closed loop -> noise and resolution -> report.html and
metrics.json. Each step is a function of the previous steps' results; a failing step is
named in the error and the report.

A run is written into a staging directory beside ``out`` and swapped in as a whole at the
end (``nanoscan.formats.run_set``): an interrupted run leaves the previous run as it was,
never a new model beside an old report. A run whose step failed is still swapped in, with
the failure in its report and ``metrics.json`` (``failed_step``) and the results of the
steps before it.

This module was ``nanoscan.experiments.paper`` (that name still imports it); the paper's
equations and printed numbers are ``nanoscan.paper``.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nanoscan.formats import controller_json as ctl
from nanoscan import paper
from nanoscan.formats import lti_json as lti
from nanoscan import progress as _progress
from nanoscan.design import design_stage
from nanoscan.design import plots as dplots
from nanoscan.errors import NanoscanError, StepError
from nanoscan.experiments import beyond
from nanoscan.formats import AXES, run_set, write_json_atomic
from nanoscan.ident import frf_experiment, identify, reduce_to_design
from nanoscan.ident import plots as iplots
from nanoscan.formats.frf_csv import write_frf_csv
from nanoscan.ident.meta import result_meta
from nanoscan.noise import noise_analysis
from nanoscan.noise import plots as nplots
from nanoscan.report import Report
from nanoscan.scan import plots as splots
from nanoscan.scan import run_scan
from nanoscan.sim.guard import check_loop
from nanoscan.stage import Stage, load, stage_summary
from nanoscan.stage.plots import plot_stage_frf

RATES_HZ = (40, 60, 100)


@dataclass
class Settings:
    """What ``reproduce`` runs; ``fast`` trades fidelity for time (shorter FRF and noise records)."""

    out: Path
    fast: bool = False
    seed: int = 0
    stage: object = "yong2009"      # preset name, TOML path or Stage (pipeline: None with ``frf``)
    lines: int = 256
    range_m: float = paper.SCAN_RANGE_M
    frf_seconds: float = 20.0
    noise_seconds: float = 1.0
    rates_hz: tuple = RATES_HZ
    weights: str = "paper"
    paper: bool = True              # compare with the paper's figures (reproduce); False: any stage (pipeline)
    frf: object = None              # pipeline --frf: the measured FRF (a path) instead of an experiment
    stage_settings: object = None   # pipeline --settings: converter/sensor/actuator settings of Stage.from_model

    @classmethod
    def make(cls, out, fast=False, seed=0, stage="yong2009"):
        s = cls(out=Path(out), fast=fast, seed=seed, stage=stage)
        if fast:
            # Fewer lines would enlarge the Y steps (range / lines) and with them the staircase's
            # transient, changing what Table 1 measures; the scans are cheap, so --fast keeps
            # 256 lines and shortens the FRF and noise records instead.
            s.frf_seconds, s.noise_seconds = 4.0, 0.5
        return s


@dataclass
class State:
    """Results passed from step to step; ``dir`` is where the run's files go (its staging directory)."""

    settings: Settings
    figdir: Path
    report: Report
    dir: Path = None
    metrics: dict = field(default_factory=dict)
    data: dict = field(default_factory=dict)


def _nested_set(d: dict, dotted: str, value) -> None:
    keys = dotted.split(".")
    for k in keys[:-1]:
        d = d.setdefault(k, {})
    d[keys[-1]] = value


# ---------------------------------------------------------------------------------------
# Steps. Each takes the State, stores its results and writes its section of the report.

def step_stage(st: State) -> str:
    stage = st.settings.stage if isinstance(st.settings.stage, Stage) else load(st.settings.stage)
    st.data["stage"] = stage
    return _describe_stage(st, stage)


def first_resonance_hz(stage) -> float:
    """Return the lowest mode frequency [Hz] of ``stage`` (``inf`` for a stage without modes)."""
    return float(min((m.freq_hz for m in stage.modes), default=math.inf))


def _describe_stage(st: State, stage) -> str:
    """Write the stage's report section and ``stage.first_resonance_hz`` (any-stage runs)."""
    summ = stage_summary(stage)
    cc = {k: ("-" if v is None else f"{v:.1f}") for k, v in summ["cross_coupling_db_100hz"].items()}
    if not st.settings.paper:
        _nested_set(st.metrics, "stage.first_resonance_hz", first_resonance_hz(stage))
    fig = st.figdir / "stage_frf.png"
    plot_stage_frf(stage, fig)
    sec = st.report.section("The stage")
    sec.text(f"Stage '{stage.name}': {stage.description}. Modes excited by u_x at "
             + ", ".join(f"{f / 1e3:.3f}" for f in summ["modes_hz"]["x"]) + " kHz, by u_y at "
             + ", ".join(f"{f / 1e3:.3f}" for f in summ["modes_hz"]["y"]) + " kHz. "
             f"Cross-coupling at 100 Hz: {cc['yx']} dB (y from x), {cc['xy']} dB (x from y). How each number was chosen: "
             + ("docs/stage-format.md." if st.settings.paper else "the stage file, or its provenance (Stage.from_model)."))
    sec.figure(fig, "The stage's exact open-loop frequency responses"
               + (" (compare the paper's Fig. 6)." if st.settings.paper else "."))
    return f"{stage.name}, {len(stage.modes)} modes"


def step_measure_frf(st: State) -> str:
    stage = st.data["stage"]
    frf = frf_experiment(stage, seconds=st.settings.frf_seconds, seed=st.settings.seed)
    st.data["frf"] = frf
    # the header as measure-frf writes it (fs_hz among it), so `pipeline --frf` on this file decides from it
    write_frf_csv(st.dir / "frf.csv", frf, comments=[f"{k}: {json.dumps(v)}" for k, v in frf.meta.items()])
    fig = st.figdir / "frf_measured.png"
    plot_stage_frf(stage, fig, measured=frf)
    coh = frf.coherence
    sec = st.report.section("FRF experiment")
    sec.text(f"Band-limited random noise of 30 mV peak (10 Hz-10 kHz) into one input at a time, "
             f"{st.settings.frf_seconds:g} s of record in all ({st.settings.frf_seconds / 2:g} s per input), "
             + ("sensor noise and 16-bit converters on (Sec. 4). " if st.settings.paper
                else "sensor noise and the stage's converters on. ")
             + "H1 estimate, Welch with a Hann window and 50 % overlap. Median coherence of the direct "
             f"channels: {np.median(coh[:, 0, 0]):.3f} (xx), {np.median(coh[:, 1, 1]):.3f} (yy).")
    sec.figure(fig, "Measured FRF (dots) over the stage's exact FRF (lines)"
               + ("; compare the paper's Fig. 6." if st.settings.paper else "."))
    return f"{frf.freq_hz.size} frequency points"


def step_identify(st: State) -> str:
    frf = st.data["frf"]
    res = identify(frf, order="auto", weight="coherence")
    st.data["ident"] = res
    models = reduce_to_design(res, order=2)
    st.data["design_models"] = models
    meta = result_meta(res, source=str(st.settings.out / "frf.csv"), design_models=models)
    if "stage" in st.data:
        meta["stage"] = st.data["stage"].name     # lets `nanoscan design model.json` verify on the true stage
    lti.save(res.model, st.dir / "model.json", meta=meta)
    fig_fit = st.figdir / "ident_fit.png"
    fig_sv = st.figdir / "ident_singular_values.png"
    iplots.plot_frf_fit(res, frf, fig_fit)
    iplots.plot_singular_values(res, fig_sv)
    rows = _identification_metrics(st, models)
    st.metrics.setdefault("identification", {})["order"] = int(res.order)
    st.metrics["identification"]["fit_percent"] = {k: float(v) for k, v in res.fit_percent.items()}
    sec = st.report.section("Identification and reduction")
    sec.text(f"Frequency-domain subspace fit (McKelvey, Akcay & Ljung 1996) of order {res.order} "
             + ("(the paper: 14th/12th order per axis), " if st.settings.paper else "")
             + "refined by weighted Levenberg-Marquardt; fit per channel: "
             + ", ".join(f"{k} {v:.1f} %" for k, v in res.fit_percent.items()) + ". "
             "Reduced to 2nd-order design models in the form of Eq. (2)/(3).")
    head = ["axis", "design-model resonance [Hz]"] + (["Eq. (2)/(3) [Hz]", "difference"] if st.settings.paper else [])
    sec.table(head + ["damping"], rows)
    sec.figure(fig_fit, "Measured FRF, high-order and 2nd-order models"
               + (" (compare the paper's Fig. 11)." if st.settings.paper else "."))
    sec.figure(fig_sv, "Singular values of the subspace step, used to choose the order.")
    return f"order {res.order}"


def _identification_metrics(st: State, models) -> list:
    """Store each axis's design-model resonance and damping; return the report's table rows."""
    rows = []
    for ax in AXES:
        p = np.asarray(models[ax].poles())
        wn = float(np.max(np.abs(p)))
        f1 = wn / (2 * np.pi)
        z1 = float(-np.real(p[np.argmax(np.abs(p))]) / wn)
        _nested_set(st.metrics, f"identification.{ax}.first_resonance_hz", f1)
        _nested_set(st.metrics, f"identification.{ax}.first_damping", z1)
        if st.settings.paper:
            eq = paper.gxx() if ax == "x" else paper.gyy()
            f_eq = float(np.max(np.abs(eq.poles()))) / (2 * np.pi)
            rows.append([ax, f"{f1:.1f}", f"{f_eq:.1f}", f"{100 * (f1 / f_eq - 1):+.2f} %", f"{z1:.4f}"])
        else:
            rows.append([ax, f"{f1:.1f}", f"{z1:.4f}"])
    return rows


#: The design figures recorded per axis in metrics.json by any-stage runs (``design.<axis>.<key>``).
DESIGN_KEYS = ("gamma", "achieved_norm", "gain_margin_db", "phase_margin_deg", "s_bandwidth_hz")


def step_design(st: State) -> str:
    """Design on the identified model (``--weights``), verified on the stage; record it (``record_design``)."""
    s = st.settings
    res = design_stage(st.dir / "model.json", weights=s.weights, method="hinf", stage=st.data["stage"])
    return record_design(st, res)


def record_design(st: State, res) -> str:
    """Save the design's controller in the run, its ``design.<axis>.*`` metrics and its report section."""
    s = st.settings
    # the record names the model where the run ends up, not its staging directory
    res = dataclasses.replace(res, controller=dataclasses.replace(
        res.controller, meta=dict(res.controller.meta, source=str(s.out / "model.json"))))
    st.data["design"] = res
    ctl.save(res.controller, st.dir / "controller.json")
    meta = res.controller.meta
    rows = []
    for ax in AXES:
        rec = meta[ax]
        g, n = float(rec["gamma"]), float(rec["achieved_norm"])
        _nested_set(st.metrics, f"design.{ax}.gamma", g)
        _nested_set(st.metrics, f"design.{ax}.achieved_norm", n)
        if not s.paper:
            for key in DESIGN_KEYS[2:]:
                v = rec.get(key, rec.get("bandwidth_s_hz") if key == "s_bandwidth_hz" else None)
                _nested_set(st.metrics, f"design.{ax}.{key}", None if v is None else float(v))
        rows.append([ax, f"{g:.3f}", f"{n:.3f}", _fmt(rec.get("wu")), _fmt(rec.get("bandwidth_s_hz")),
                     _fmt(rec.get("gain_margin_db")), _fmt(rec.get("phase_margin_deg"))])
    _design_section(st, res, rows)
    return ", ".join(f"{ax}: gamma {st.metrics['design'][ax]['gamma']:.3f}" for ax in AXES)


def _design_section(st: State, res, rows) -> None:
    cmp = st.settings.paper
    sec = st.report.section("H-infinity design")
    weights = ("the paper's W_p (Eq. 6) and band-pass weights W_bpx, W_bpy (Eq. 4/5)" if st.settings.weights == "paper"
               else "automatic weights from the stage (W_p's crossover searched for the margin targets, band-pass "
                    "weights on the coupling peaks; controller.json meta.<axis>.weights_auto)")
    sec.text(f"Per-axis mixed-sensitivity design with {weights}, a constant W_u, and an integrator; synthesized by "
             "our own gamma iteration on the two H-infinity Riccati equations and verified independently "
             "(closed-loop norm, stability on the design, identified and true models with ZOH and the "
             "computation delay).")
    sec.table(["axis", "gamma", "achieved norm", "W_u", "|S| -3 dB [Hz]", "gain margin [dB]", "phase margin [deg]"], rows)
    for name, fn, cap, fig_no in (("design_weights.png", "plot_weights", "Weights over the coupling FRF", 12),
                                  ("design_controllers.png", "plot_controllers", "Controller frequency responses", 13),
                                  ("design_closed_loop.png", "plot_closed_loop", "Open vs closed-loop 2x2 FRF", 14)):
        fig = st.figdir / name
        getattr(dplots, fn)(res, fig)
        sec.figure(fig, cap + (f" (compare the paper's Fig. {fig_no})." if cmp else "."))


def _rate_label(rate) -> str:
    """Return the metrics key of a scan rate: ``40`` for 40 Hz, ``26.82`` for 26.8213 Hz."""
    return str(rate) if isinstance(rate, int) else f"{float(rate):.2f}".rstrip("0").rstrip(".")


def step_scans(st: State) -> str:
    s = st.settings
    sec = st.report.section("Raster scans and Table 1" if s.paper else "Raster scans")
    details = _run_scans(st, sec)
    st.data["scan_details"] = details
    # the stability guard's verdict on the loop the scans closed (issue 22: loop.stable, loop.spectral_radius)
    st.metrics["loop"] = check_loop(st.data["stage"], st.data["design"].controller, rate_hz=max(s.rates_hz)).to_dict()
    if s.paper:
        _table1(st, sec, details)
    else:
        _scan_metrics(st, sec, details)
    return "; ".join(f"{_rate_label(r)} Hz OL {details['open_loop'][_rate_label(r)]['y_line_rms_measured_nm']:.1f} / "
                     f"CL {details['closed_loop'][_rate_label(r)]['y_line_rms_measured_nm']:.1f} nm" for r in s.rates_hz)


def _run_scans(st: State, sec) -> dict:
    """Return ``{loop: {rate label: metrics in nm}}`` of the open- and closed-loop scans; draw the figures.

    Figures at the lowest and the highest rate (the paper's 40 and 100 Hz).
    """
    stage, ctrl = st.data["stage"], st.data["design"].controller
    s = st.settings
    shown = {min(s.rates_hz), max(s.rates_hz)}
    details = {"open_loop": {}, "closed_loop": {}}
    for rate in s.rates_hz:
        for loop, K in (("open_loop", None), ("closed_loop", ctrl)):
            r = run_scan(stage, K, rate_hz=rate, lines=s.lines, range_m=s.range_m, seed=s.seed)
            details[loop][_rate_label(rate)] = r.metrics.to_dict_nm()
            if rate in shown:
                lab = _rate_label(rate)
                fr = st.figdir / f"raster_{loop}_{lab}hz.png"
                ft = st.figdir / f"traces_{loop}_{lab}hz.png"
                splots.plot_raster(r, fr)
                splots.plot_traces(r, ft)
                fig_r = " (compare the paper's " + ("Fig. 8" if loop == "open_loop" else "Fig. 16") + ")"
                fig_t = " (compare the paper's " + ("Fig. 7" if loop == "open_loop" else "Fig. 15") + ")"
                sec.figure(ft, f"{loop.replace('_', ' ')} time traces at {lab} Hz{fig_t if s.paper else ''}.")
                sec.figure(fr, f"{loop.replace('_', ' ')} raster at {lab} Hz, 90 % of the X span{fig_r if s.paper else ''}; "
                               f"absolute X and Y. {splots.offset_note(r)}")
    return details


def _table1(st: State, sec, extra: dict) -> None:
    """The paper's Table 1 and the X tracking error: metrics ``table1``, ``x_tracking_rms_nm``, ``scan_details_nm``."""
    s = st.settings
    t1 = {f"{loop}_nm": {k: m["y_line_rms_measured_nm"] for k, m in extra[loop].items()} for loop in extra}
    xtr = {loop: {k: m["x_rms_measured_nm"] for k, m in extra[loop].items()} for loop in extra}
    st.metrics["table1"] = dict(t1)
    st.metrics["table1"]["paper"] = {
        "open_loop_nm": {str(k): v for k, v in paper.TABLE1_OPEN_LOOP_NM.items()},
        "closed_loop_nm": {str(k): v for k, v in paper.TABLE1_CLOSED_LOOP_NM.items()},
    }
    st.metrics["x_tracking_rms_nm"] = xtr
    st.metrics["scan_details_nm"] = extra
    rows = []
    for loop, ref in (("open_loop", paper.TABLE1_OPEN_LOOP_NM), ("closed_loop", paper.TABLE1_CLOSED_LOOP_NM)):
        row = [loop.replace("_", " ")]
        for rate in s.rates_hz:
            ours = t1[f"{loop}_nm"][str(rate)]
            p = ref.get(rate)
            row.append(f"{ours:.1f} (paper {p:.1f}, {100 * (ours / p - 1):+.0f} %)" if p else f"{ours:.1f}")
        rows.append(row)
    sec.text(f"Table 1: RMS deviation of the Y scan lines, as the sensor sees it, while the X reference is in the "
             f"central 90 % of its span ({s.lines} lines over {s.range_m * 1e6:g} um; docs/metrics.md argues this "
             "reading of the paper's table). X tracking error is reported separately below.")
    sec.table(["RMS error [nm]"] + [f"{r} Hz" for r in s.rates_hz], rows, caption="Table 1, ours vs the paper's printed values")
    _loop_table(sec, s.rates_hz, extra, "x_rms_measured_nm", "X tracking RMS [nm]")
    _loop_table(sec, s.rates_hz, extra, "y_line_rms_true_nm", "Y line RMS, true motion [nm]",
                caption="What the stage truly did (only simulation knows): the sensor's noise is not in it.")


def _loop_table(sec, rates, extra, key, title, caption="") -> None:
    rows = [[loop.replace("_", " ")] + [f"{extra[loop][_rate_label(r)][key]:.1f}" for r in rates]
            for loop in ("open_loop", "closed_loop")]
    sec.table([title] + [f"{_rate_label(r)} Hz" for r in rates], rows, caption=caption)


#: The scan figures recorded per rate and loop by any-stage runs (``scans.<rate>.<loop>.<key>``).
SCAN_KEYS = ("y_line_rms_true_nm", "y_line_rms_measured_nm", "x_rms_true_nm", "x_rms_measured_nm")


def _scan_metrics(st: State, sec, details: dict) -> None:
    """Any-stage scan figures: metrics ``scans.<rate>.<loop>``; true motion only on a simulated stage."""
    s = st.settings
    keys = SCAN_KEYS if s.frf is None else tuple(k for k in SCAN_KEYS if "_true_" not in k)
    scans = st.metrics.setdefault("scans", {})
    for loop, per_rate in details.items():
        for lab, m in per_rate.items():           # a rate label may hold a '.': no dotted paths here
            scans.setdefault(lab, {})[loop] = {k: m[k] for k in keys}
    f1 = st.data.get("rates_basis_hz")
    sec.text(f"Triangle/staircase rasters, {s.lines} lines over {s.range_m * 1e6:g} um, at "
             + ", ".join(f"{_rate_label(r)} Hz" for r in s.rates_hz)
             + (f" ({', '.join(st.data['rates_spec'])} of the first resonance {f1:.1f} Hz)" if f1 else "")
             + ". Y line RMS: deviation of the Y lines while X is in the central 90 % of its span (the paper's Table 1 "
               "reading, docs/metrics.md); X RMS: tracking error of the X triangle."
             + ("" if s.frf is None else " The stage is rebuilt from the measured FRF (Stage.from_model): only what "
                                         "the sensor sees is reported, a model's 'true' motion is not the stage's."))
    _loop_table(sec, s.rates_hz, details, "y_line_rms_measured_nm", "Y line RMS, sensor [nm]")
    _loop_table(sec, s.rates_hz, details, "x_rms_measured_nm", "X tracking RMS, sensor [nm]")
    if s.frf is None:
        _loop_table(sec, s.rates_hz, details, "y_line_rms_true_nm", "Y line RMS, true motion [nm]")


def step_noise(st: State) -> str:
    res = noise_analysis(st.data["stage"], st.data["design"].controller, seconds=st.settings.noise_seconds,
                         seed=st.settings.seed)
    st.metrics["noise"] = {
        "measured_sigma_nm": res.measured_sigma_m * 1e9,
        "projected_sigma_nm": res.projected_sigma_m * 1e9,
        "true_sigma_nm": res.true_sigma_m * 1e9,
        "resolution_nm": res.resolution_m * 1e9,
        "supported_lines": int(res.supported_lines),
    }
    fig = st.figdir / "noise.png"
    nplots.plot_noise(res, fig)
    sec = st.report.section("Noise and resolution")
    n = st.metrics["noise"]
    sec.text(f"Open-loop sensor noise at rest: sigma {n['measured_sigma_nm']:.2f} nm. Projected through the closed "
             f"loop (Sec. 7): sigma of the actual position {n['projected_sigma_nm']:.2f} nm; the simulation's true "
             f"position at rest in closed loop: {n['true_sigma_nm']:.2f} nm. Resolution (6 sigma of the projected "
             f"position, docs/noise.md): {n['resolution_nm']:.1f} nm, supporting {n['supported_lines']} lines over "
             f"{st.settings.range_m * 1e6:g} um (from the larger of the projected and the simulated sigma)"
             + (" (the paper: at least 512)." if st.settings.paper else "."))
    sec.figure(fig, "Measured open-loop noise and projected closed-loop position"
               + (" (compare the paper's Fig. 17)." if st.settings.paper else "."))
    return f"{n['supported_lines']} lines"


def _fmt(v) -> str:
    if v is None:
        return "-"
    try:
        return f"{float(v):.3g}"
    except (TypeError, ValueError):
        return str(v)


STEPS = (
    ("load the stage", step_stage),
    ("measure the FRF (random-noise experiment)", step_measure_frf),
    ("identify and reduce", step_identify),
    ("design H-infinity controllers (paper weights)", step_design),
    ("raster scans at 40/60/100 Hz, open and closed loop", step_scans),
    ("noise and resolution", step_noise),
)

#: The sections beyond the paper that follow (images, feedforward/ILC, robustness; experiments.beyond).
BEYOND = beyond.STEPS


def run_steps(st: State, steps, show: bool = True):
    """Run ``steps`` (``(title, fn)`` pairs) on ``st`` in order; return ``(title, exc)`` of a failure or None.

    Each step is a ``nanoscan.progress`` task named ``[i/n] title``, and leaves one line when it
    ends (its time and result), shown where the CLI shows progress (``show`` False: never). A
    failing step gets a report section with its error; the steps after it do not run.
    """
    say = _progress.say if show else (lambda text: None)
    for i, (title, fn) in enumerate(steps, 1):
        name = f"[{i}/{len(steps)}] {title}"
        t0 = time.perf_counter()
        with _progress.task(name) if show else contextlib.nullcontext():
            try:
                detail = fn(st)
            except Exception as exc:  # the step's own error, reported with its name
                sec = st.report.section(title, status="failed")
                sec.text(f"{type(exc).__name__}: {exc}")
                sec.pre(traceback.format_exc(limit=6))
                say(f"{name}: FAILED: {type(exc).__name__}: {exc}")
                return title, exc
        say(f"{name}: done in {time.perf_counter() - t0:.1f} s" + (f": {detail}" if detail else ""))
    return None


def run_pipeline(s: Settings, rep: Report, steps, *, progress: bool = True, keep_failed: bool = True,
                 prepare=None) -> dict:
    """Run ``steps`` for settings ``s`` into a staging directory and swap it in at ``s.out``; return the metrics.

    ``metrics.json`` and ``report.html`` are written last, and only then does the run replace
    what was at ``s.out``; an interrupt leaves ``s.out`` as it was. ``keep_failed``: a run whose
    step failed is swapped in too, with the failure in its report and metrics (``reproduce``);
    otherwise nothing is written and the step's own error is raised (``pipeline``).
    ``prepare(state)`` runs before the first step. ``progress`` False: the steps are not reported
    to ``nanoscan.progress`` (which shows them only where a caller such as the CLI enabled it).

    Raises
    ------
    StepError
        A step failed (``keep_failed``: after the run is swapped in; otherwise for errors that
        are not nanoscan's or ValueErrors, which are raised as they are).
    OutputError
        ``s.out`` is a file or cannot be written (before any work).
    """
    t0 = time.perf_counter()
    show = progress
    with run_set(s.out, owned=RUN_FILES) as tmp:
        figdir = tmp / "figures"
        figdir.mkdir()
        st = State(settings=s, figdir=figdir, report=rep, dir=tmp)
        if prepare is not None:
            prepare(st)
        failure = run_steps(st, steps, show)
        if failure and not keep_failed:
            title, exc = failure
            if isinstance(exc, (NanoscanError, ValueError, OSError)):
                raise exc
            raise StepError(f"step '{title}' failed: {type(exc).__name__}: {exc}") from exc
        st.metrics["runtime_s"] = time.perf_counter() - t0
        st.metrics["fast"] = bool(s.fast)
        st.metrics["seed"] = int(s.seed)
        if failure:
            st.metrics["failed_step"] = failure[0]
        write_json_atomic(tmp / "metrics.json", st.metrics)
        rep.write(tmp / "report.html")
    if show:
        _progress.say(f"wrote {s.out / 'report.html'} and {s.out / 'metrics.json'} ({st.metrics['runtime_s']:.1f} s)")
    if failure:
        title, exc = failure
        raise StepError(f"step '{title}' failed: {type(exc).__name__}: {exc}") from exc
    return st.metrics


#: Names a run owns in ``out`` even when an old directory has no run manifest: replaced or dropped.
RUN_FILES = ("report.html", "metrics.json", "model.json", "controller.json", "frf.csv", "figures")


def reproduce(out="out/paper", *, fast: bool = False, seed: int = 0, progress: bool = True) -> dict:
    """Run the paper pipeline; return the metrics dict (also written to ``out/metrics.json``).

    Parameters
    ----------
    out : path
        The run directory (replaced as a whole at the end).
    fast : bool
        Shorter FRF and noise records.
    seed : int
        Seed of every random source.
    progress : bool
        Report the steps to ``nanoscan.progress`` (shown on stderr where the CLI enables it).

    Returns
    -------
    dict
        The metrics (``docs/metrics.md``).

    Raises
    ------
    StepError
        A step failed; the run, with the report and metrics of the steps that finished
        before it, is written all the same.
    OutputError
        ``out`` is a file or cannot be written (nothing is done).
    """
    s = Settings.make(out, fast=fast, seed=seed)
    rep = Report("nanoscan: the paper reproduced",
                 subtitle="Yong, Liu & Moheimani, H-infinity control for reducing cross-coupling in a compliant XY "
                          f"nanopositioning stage, on the built-in stage '{s.stage}'"
                          + (" (--fast: shorter FRF and noise records)" if fast else ""))
    return run_pipeline(s, rep, STEPS + BEYOND, progress=progress)
