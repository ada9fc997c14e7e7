"""What ``bench_anystage`` measures of one controller on the TRUE stage, and the routes that design it.

Routes (each ends in a ``controller.json`` that is read back with ``nanoscan.formats.controller_json.load``):

* ``model``: ``design_stage(stage, weights="auto")`` on the stage's exact linear model (no
  measurement); the reference the measured routes are compared with.
* ``stage``: ``nanoscan.experiments.pipeline.pipeline(out, stage=stage)``: the simulated FRF
  experiment, identification, reduction, design (the stage route of ``nanoscan pipeline``).
* ``frf``: the FRF measured on the stage as the pipeline measures it (``frf_experiment``, the
  pipeline's record length; by default another record, seed ``seed + FRF_SEED_OFFSET``: with the
  stage route's seed the FRF is the stage route's very FRF, and the controller came out
  bit-identical to the stage route's on the stages tried, the design using only the identified
  model and the converter and actuator settings), written as an FRF CSV, then ``pipeline(out, frf=csv,
  settings=toml)`` with the settings a lab would write down for its stage (``lab_settings``):
  converters, sensor gain and noise, amplifier drive, gain, bias and voltage range. The sensor
  low-pass and delay, the amplifier bandwidth and the nonlinear effects are left out: a lab does
  not know them; ``Stage.from_model`` fits the lags and turns the effects off. The travel is left
  out too: the family gives every stage 25 um, more than the actuator reaches on a stage whose
  direct DC gain is under 2 V/V (2.5 um/V x gain x 5 V of input span), which ``Stage.from_model``
  rightly refuses; without it the rebuilt stage's travel is what its actuator reaches.

Evaluation (``evaluate``), always on the true stage, whatever the route designed on:

* verified: every axis's recorded ``achieved_norm`` (the design's own independent closed-loop
  norm) within 1 % of its ``gamma``, each axis's digital loop (ZOH, computation delay) and the
  2x2 digital loop stable on the true stage's linear model (closed-loop poles of the plant
  ``design.frequency.digital_plant`` builds, the one ``design_stage`` verifies on);
* margins: each axis's SISO loop (the other loop open, as ``design_stage`` reports them) and
  loop-at-a-time with the other loop closed, l_i = 1 / [(I + K G)^-1]_ii - 1, read by
  ``design.verification.margins``; the |S| -3 dB bandwidth per axis over that axis's first mode.
  The FRFs are taken by direct solves (``direct_frf``), not by ``design.frequency.frf``, which
  was wrong on seeds 11 and 36 (``design_stage``'s own "true stage" figures and
  ``mimo_figures``' loop-at-a-time margins with it; see ``direct_frf``);
* scans at 2 % of the stage's first resonance (rounded to 0.01 Hz as ``pipeline`` rounds its
  rates), true positions, open and closed loop (``run_scan``), and the closed loop's noise floor.

The noise floor: the part of the closed loop's Table 1 figure (Y line RMS, true position) that
the sensor noise causes. The same closed-loop scan (same raster, same seed) is run twice on the
stage with its nonlinear effects off (hysteresis, creep, drift, quantization, saturation; the
delays stay), once with the sensor noise on and once off; the floor is the Y line RMS, over the
same window and per-line means, of the difference of the two true Y positions. That loop is
linear, so the difference is exactly the sensor noise fed through the closed loop, which no
controller of that bandwidth removes (doubling the noise density doubles it: tested). The
difference taken with every effect on is not the noise's: switching the converters' quantization
off changed the closed loop's Y lines by 4 nm on seed 1 (quantization, hysteresis and the
integrator interact), against 1.6 nm from the sensor noise, and the ADC's quantization noise
(0.2 nm RMS at 16 bits, 2.5 um/V) is negligible beside the sensor noise (about 5 nm RMS over
the band). An open loop does not feed the sensor back, so its true position has no such floor;
where the open loop's Y line RMS is at or below the closed loop's floor, the closed loop cannot
beat it and the Y-line comparison is exempted (the issue's "wherever open loop is above the
closed loop's noise floor"). ``nanoscan.noise``'s closed-loop sigma at rest was not used: it
counts noise below the line rate, which the per-line means of Table 1 remove.
"""
from __future__ import annotations

import math
import shutil
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import control as ct
import numpy as np

from nanoscan.formats import controller_json as ctl
from nanoscan.design import design_stage
from nanoscan.design.frequency import digital_plant, grid_hz
from nanoscan.design.stage_design import siso_of
from nanoscan.design.verification import _first_crossing, margins
from nanoscan.experiments.pipeline import pipeline
from nanoscan.experiments.reproduce import Settings, first_resonance_hz
from nanoscan.formats import AXES
from nanoscan.ident import frf_experiment
from nanoscan.formats.frf_csv import write_frf_csv
from nanoscan.scan.metrics import scan_metrics
from nanoscan.scan.raster_scan import run_scan, stage_scan_range_limit

ROUTES = ("model", "stage", "frf")
#: The frf route's FRF record is measured with seed ``seed + FRF_SEED_OFFSET`` (another record than the stage route's).
FRF_SEED_OFFSET = 100_000
#: The scans run at this fraction of the stage's first resonance (issue 11: "at 2 % of f1").
SCAN_FRACTION_OF_F1 = 0.02
#: The scan range [m]: the pipeline's (paper.SCAN_RANGE_M, 10 um), within 80 % of the stage's limit.
SCAN_RANGE_M = 10e-6
#: Points of the log grid the margins and bandwidths are read on (0.1 Hz to 0.999 Nyquist): the design's
#: 3,000-point grid put the Y gain margin of seed 2 at 7.88 dB where python-control on the exact plant
#: finds 7.77 dB (a sharp phase crossover between grid points); on 20,000 points they agree to 0.01 dB.
EVAL_GRID_POINTS = 20_000
#: Verified: the achieved norm within this fraction of gamma (issue 11).
NORM_RTOL = 0.01
#: The linear loop of the noise floor: every nonlinear effect off (the delays and the sensor noise stay).
LINEAR_EFFECTS = {"hysteresis": False, "creep": False, "drift": False, "quantization": False, "saturation": False}


def first_mode_hz(stage, ax: str) -> float:
    """Return the lowest mode [Hz] that input/output ``ax`` of ``stage`` sees (nan without one)."""
    modes = stage.modes_of(ax)
    return float(min(m.freq_hz for m in modes)) if modes else float("nan")


def scan_rate_hz(stage) -> float:
    """Return the scan rate [Hz]: 2 % of the stage's lowest mode, rounded to 0.01 Hz like ``pipeline``."""
    return round(SCAN_FRACTION_OF_F1 * first_resonance_hz(stage), 2)


def lab_settings(stage) -> dict:
    """Return the ``Stage.from_model`` settings a lab would write for ``stage`` (module docstring).

    Parameters
    ----------
    stage : nanoscan.stage.Stage

    Returns
    -------
    dict
        ``converters`` and ``axes.<ax>`` tables: ``sensor.gain_m_per_v``,
        ``sensor.noise_m_per_rthz``, ``amplifier.{drive, gain, bias_v, v_min, v_max}``.
    """
    c = stage.converters
    axes = {}
    for ax in AXES:
        a = stage.axes[ax]
        amp = a.amplifier
        axes[ax] = {"sensor": {"gain_m_per_v": float(a.sensor.gain_m_per_v),
                               "noise_m_per_rthz": float(a.sensor.noise_m_per_rthz)},
                    "amplifier": {"drive": amp.drive, "gain": float(amp.gain), "bias_v": float(amp.bias_v),
                                  "v_min": float(amp.v_min), "v_max": float(amp.v_max)}}
    return {"name": f"{stage.name}-lab",
            "converters": {"bits": int(c.bits), "range_v": float(c.range_v), "sample_rate_hz": float(c.sample_rate_hz),
                           "computation_delay_samples": int(c.computation_delay_samples)},
            "axes": axes}


def settings_toml(settings: dict) -> str:
    """Return ``settings`` (``lab_settings``' shape: scalars and nested tables) as TOML text."""
    def table(prefix, d, out):
        scal = {k: v for k, v in d.items() if not isinstance(v, dict)}
        if prefix and scal:                 # a table of tables only needs no header of its own
            out.append(f"\n[{prefix}]")
        for k, v in scal.items():
            out.append(f"{k} = " + (f'"{v}"' if isinstance(v, str) else repr(v)))
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v, out)
    lines: list = []
    table("", settings, lines)
    return "\n".join(lines) + "\n"


# -- routes -----------------------------------------------------------------------------------

def _quiet(fn, *args, **kw):
    """Return (fn(...), [warning lines]) with warnings recorded instead of printed."""
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        out = fn(*args, **kw)
    return out, sorted({str(w.message).splitlines()[0][:200] for w in rec})


def run_route(route: str, stage, workdir, *, seed: int = 0, fast: bool = False, frf_seed: int | None = None) -> dict:
    """Run ``route`` on ``stage`` in ``workdir``; return ``{"ok", "time_s", "controller_json", ...}``.

    Parameters
    ----------
    route : {"model", "stage", "frf"}
        Module docstring.
    stage : nanoscan.stage.Stage
        The true stage.
    workdir : path
        Scratch directory of this stage and route (replaced).
    seed : int
        Seed of the pipeline's random sources (FRF excitation, scans, noise).
    fast : bool
        The pipeline's ``--fast`` (4 s FRF record instead of 20 s).
    frf_seed : int, optional
        Seed of the ``frf`` route's FRF experiment (default ``seed + FRF_SEED_OFFSET``).

    Returns
    -------
    dict
        ``ok``; on failure ``error`` (type and first line); else ``controller_json`` (path), the
        route's own ``metrics`` (pipeline routes), ``warnings`` and ``time_s`` (wall time of the
        route, the FRF measurement of the ``frf`` route included).
    """
    work = Path(workdir)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    t0 = time.perf_counter()
    out = {"route": route, "ok": False}
    try:
        if route == "model":
            res, warn = _quiet(design_stage, stage, weights="auto")
            ctl.save(res.controller, work / "controller.json")
            out["metrics"] = None
        elif route == "stage":
            out["metrics"], warn = _quiet(pipeline, work / "run", stage=stage, weights="auto", rates="2%", seed=seed,
                                          fast=fast, progress=False)
        elif route == "frf":
            out["metrics"], warn = _frf_route(stage, work, seed=seed, fast=fast,
                                              frf_seed=seed + FRF_SEED_OFFSET if frf_seed is None else frf_seed)
        else:
            raise ValueError(f"route must be one of {', '.join(ROUTES)}; got {route!r}")
    except Exception as exc:  # a bench records every failure of a route and goes on with the next
        out.update(error=f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:300],
                   time_s=time.perf_counter() - t0)
        return out
    out.update(ok=True, time_s=time.perf_counter() - t0, warnings=warn,
               controller_json=str(work / ("controller.json" if route == "model" else "run/controller.json")))
    return out


def _frf_route(stage, work: Path, *, seed: int, fast: bool, frf_seed: int):
    """Measure the FRF as ``pipeline`` does, write it and the lab's settings, run ``pipeline --frf``."""
    rec = Settings.make(work, fast=fast, seed=seed)             # the pipeline's record length for --fast or not
    frf, warn = _quiet(frf_experiment, stage, seconds=rec.frf_seconds, seed=frf_seed)
    csv = work / "frf.csv"
    write_frf_csv(csv, frf)
    toml = work / "settings.toml"
    toml.write_text(settings_toml(lab_settings(stage)), encoding="utf-8")
    metrics, warn2 = _quiet(pipeline, work / "run", frf=csv, settings=toml, weights="auto", rates="2%", seed=seed,
                            fast=fast, progress=False)
    return metrics, sorted(set(warn) | set(warn2))


# -- evaluation on the true stage --------------------------------------------------------------

def _finite(v):
    return None if v is None or not math.isfinite(v) else float(v)


def direct_frf(sys, f_hz) -> np.ndarray:
    """Return the (n, ny, nu) response of the discrete ``sys`` at ``f_hz`` [Hz] by one LU solve per frequency.

    Not ``design.frequency.frf``: on the ZOH realizations of some family stages (poles clustered
    near z = 1 and repeated, one oscillator per mode and driving input) it was wrong. Seed 11's
    2x2 plant (its balanced Hessenberg path) put G_xy at -6.8e5 instead of -0.089 at 136 Hz (fixed
    in 2441a03); seed 36's Y channel (its modal path, eigenvector condition number under 1e8)
    gives -4280 instead of 2.32 at 60 Hz still at 2441a03, so ``design_stage``'s own "true stage"
    loop put that axis's |S| bandwidth at 4.9 kHz (python-control on the exact plant: 60 Hz). A
    dense solve of (zI - A) X = B per frequency is exact to rounding here (about 40 states).
    """
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (sys.A, sys.B, sys.C, sys.D))
    z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) * float(sys.dt))
    if A.size == 0:
        return np.broadcast_to(D.astype(complex), (z.size,) + D.shape).copy()
    out = np.empty((z.size,) + D.shape, dtype=complex)
    for i0 in range(0, z.size, 1000):          # chunks keep the batched solve's memory small
        zz = z[i0:i0 + 1000]
        M = zz[:, None, None] * np.eye(A.shape[0])[None] - A[None]
        out[i0:i0 + 1000] = C[None] @ np.linalg.solve(M, np.broadcast_to(B.astype(complex), (zz.size,) + B.shape)) + D
    return out


def _stable(K, Gd) -> bool:
    """Return whether the discrete loop u = -K v, v = Gd u is stable (closed-loop poles inside |z| = 1)."""
    return bool(np.max(np.abs(ct.feedback(ct.series(K, Gd), np.eye(Gd.noutputs)).poles())) < 1.0)


def loop_figures(stage, controller, true2=None) -> dict:
    """Return the per-axis and 2x2 loop figures of ``controller`` on ``stage``'s true linear model.

    The digital plant is the design's (``design.frequency.digital_plant``: ``stage.linear()``, ZOH,
    the computation delay), its FRF taken by ``direct_frf``; the margins and the |S| crossing are
    read by ``design.verification``'s own functions on a ``EVAL_GRID_POINTS`` grid.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.formats.Controller
        Per-axis SISO, discrete at ``stage.fs_hz``.
    true2 : control.StateSpace, optional
        ``stage.linear()`` when already built.

    Returns
    -------
    dict
        ``{"x": {...}, "y": {...}, "mimo": {"stable"}}``; per axis ``gamma``,
        ``achieved_norm``, ``norm_ok``, ``stable``, ``gm_db``, ``pm_deg`` (SISO loop),
        ``gm_lat_db``, ``pm_lat_deg`` (loop at a time, other loop closed), ``s_bw_hz``, ``f1_hz``,
        ``bw_over_f1``, ``binding`` (the auto design's binding target, if any), ``auto`` (the
        auto design's ``first_resonance_hz``, W_p crossover ``bandwidth_hz`` and its
        ``fraction_of_f1``, from ``meta.<axis>.weights_auto``).
    """
    true2 = stage.linear() if true2 is None else true2
    fs, d = float(stage.fs_hz), int(stage.converters.computation_delay_samples)
    if controller.is_mimo:
        raise ValueError("bench_anystage evaluates per-axis controllers (x, y); got a 2x2 one")
    f = grid_hz(fs, n=EVAL_GRID_POINTS)
    Gd = digital_plant(true2, fs, d)
    K2 = ct.append(controller.x, controller.y)
    Gf, Kf = direct_frf(Gd, f), direct_frf(K2, f)
    S_in = np.linalg.inv(np.eye(2)[None] + Kf @ Gf)
    out = {"mimo": {"stable": _stable(K2, Gd)}}
    for i, ax in enumerate(AXES):
        K = controller.x if ax == "x" else controller.y
        f1 = first_mode_hz(stage, ax)
        L = Gf[:, i, i] * Kf[:, i, i]
        gm, _, pm, _, _ = margins(L, f)
        gm_lat, _, pm_lat, _, _ = margins(1.0 / S_in[:, i, i] - 1.0, f)
        bw = _finite(_first_crossing(f, 20 * np.log10(np.abs(1.0 / (1.0 + L))), -3.0, rising=True))
        rec = controller.meta.get(ax, {}) if isinstance(controller.meta, dict) else {}
        g, n = rec.get("gamma"), rec.get("achieved_norm")
        wa = rec.get("weights_auto") or {}
        out[ax] = {"gamma": g, "achieved_norm": n, "norm_ok": bool(g and n and abs(n / g - 1.0) <= NORM_RTOL),
                   "stable": _stable(K, digital_plant(siso_of(true2, i, i), fs, d)),
                   "gm_db": float(gm), "pm_deg": float(pm), "gm_lat_db": float(gm_lat), "pm_lat_deg": float(pm_lat),
                   "s_bw_hz": bw, "f1_hz": f1, "bw_over_f1": (bw or 0.0) / f1, "binding": wa.get("binding"),
                   "auto": {k: wa.get(k) for k in ("first_resonance_hz", "bandwidth_hz", "fraction_of_f1")}}
    out["verified"] = bool(out["mimo"]["stable"] and all(out[ax]["norm_ok"] and out[ax]["stable"] for ax in AXES))
    return out


def _scan_setup(stage) -> tuple:
    """Return (rate [Hz], range [m]) of the scans on ``stage``."""
    return scan_rate_hz(stage), min(SCAN_RANGE_M, 0.8 * stage_scan_range_limit(stage))


def _nm(m) -> dict:
    return {"y_line_rms_nm": m.y_line_rms_true * 1e9, "y_ref_rms_nm": m.y_ref_rms_true * 1e9,
            "x_rms_nm": m.x_rms_true * 1e9}


def open_loop_scan(stage, *, lines: int = 256, seed: int = 0) -> dict:
    """Return the open-loop scan figures [nm] (true positions) of ``scan_figures`` (the same for every route)."""
    rate, rng_m = _scan_setup(stage)
    return _nm(run_scan(stage, None, rate_hz=rate, lines=lines, range_m=rng_m, seed=seed).metrics)


def scan_figures(stage, controller, *, lines: int = 256, seed: int = 0, open_loop=None) -> dict:
    """Return the open- and closed-loop scan figures [nm] on the true stage and the closed loop's noise floor.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.formats.Controller
    lines : int
        Raster lines (256: the pipeline's).
    seed : int
        Seed of the simulator's noise and drift (the same in every run).
    open_loop : dict, optional
        ``open_loop_scan``'s result when already computed.

    Returns
    -------
    dict
        ``rate_hz``, ``range_m``; ``open`` and ``closed``: ``y_line_rms_nm``, ``y_ref_rms_nm``,
        ``x_rms_nm`` (true positions, ``run_scan``'s metrics); ``floor_nm`` (module docstring).
    """
    rate, rng_m = _scan_setup(stage)
    out = {"rate_hz": rate, "range_m": rng_m,
           "open": open_loop if open_loop is not None else open_loop_scan(stage, lines=lines, seed=seed)}
    closed = run_scan(stage, controller, rate_hz=rate, lines=lines, range_m=rng_m, seed=seed)
    out["closed"] = _nm(closed.metrics)
    noisy, quiet = (run_scan(stage, controller, rate_hz=rate, lines=lines, range_m=rng_m, seed=seed,
                             effects=dict(LINEAR_EFFECTS, noise=on)) for on in (True, False))
    diff = noisy.position - quiet.position
    out["floor_nm"] = scan_metrics(SimpleNamespace(position=diff, measured=diff), quiet.raster).y_line_rms_true * 1e9
    return out


def scan_verdict(sc: dict) -> dict:
    """Return the issue's scan criterion on ``scan_figures``' result.

    Returns
    -------
    dict
        ``y_ref_win`` (closed below open, whole-line offsets included), ``exempt`` (the open
        loop's Y line RMS at or below the closed loop's noise floor), ``y_line_win`` (closed
        below open; None where exempt), ``ok`` (both hold, the second unless exempt),
        ``x_win`` (informative: closed X tracking below open).
    """
    o, c = sc["open"], sc["closed"]
    exempt = bool(o["y_line_rms_nm"] <= sc["floor_nm"])
    y_line = None if exempt else bool(c["y_line_rms_nm"] < o["y_line_rms_nm"])
    y_ref = bool(c["y_ref_rms_nm"] < o["y_ref_rms_nm"])
    return {"y_ref_win": y_ref, "exempt": exempt, "y_line_win": y_line, "ok": bool(y_ref and y_line is not False),
            "x_win": bool(c["x_rms_nm"] < o["x_rms_nm"])}


def evaluate(stage, controller_json, *, lines: int = 256, seed: int = 0, scans: bool = True, true2=None,
             open_loop=None) -> dict:
    """Return the evaluation of the controller in ``controller_json`` on the true ``stage`` (module docstring).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The true stage.
    controller_json : path
        The route's ``controller.json`` (read with ``nanoscan.formats.controller_json.load``).
    lines, seed
        As ``scan_figures``.
    scans : bool
        Run the scans (False: loop figures only).
    true2 : control.StateSpace, optional
        ``stage.linear()`` when already built.
    open_loop : dict, optional
        ``open_loop_scan``'s result when already computed.

    Returns
    -------
    dict
        ``loops`` (``loop_figures``), ``scans`` and ``verdict`` (or None), ``eval_time_s``.
    """
    t0 = time.perf_counter()
    K = ctl.load(controller_json)
    out = {"loops": loop_figures(stage, K, true2)}
    out["scans"] = scan_figures(stage, K, lines=lines, seed=seed, open_loop=open_loop) if scans else None
    out["verdict"] = scan_verdict(out["scans"]) if scans else None
    out["eval_time_s"] = time.perf_counter() - t0
    return out


def worst(loops: dict, key: str) -> float:
    """Return the smaller of the two axes' ``key`` in ``loop_figures``' result."""
    return float(np.nanmin([loops[ax][key] for ax in AXES]))
