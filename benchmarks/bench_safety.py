"""Safety when the stage is not the model (issue 22, item 6): guard, simulation, watchdog, drift monitor.

Run: PYTHONPATH=src .venv/bin/python benchmarks/bench_safety.py [--lines N] [--seed S]

The paper design (``design_stage(yong2009, weights="paper")``) on stages drifted from yong2009:
first modes f1 x0.7 / 0.9 / 1.08 / 1.2, the X and Y input gains x0.8 / 1.3, the nominal stage,
and gain_x x3.0 (past the gain boundary 2.775: x1.3 is stable for this design). For each:

- guard: ``nanoscan.sim.guard.check_loop`` (spectral radius of the discrete closed loop, delays in);
- simulated: ``nanoscan.sim.simulate`` with its supervision, on the 100 Hz raster of N lines
  (every effect on): "ok", or "diverged <axis> at <t> ms";
- watchdog: the float32 export with the watchdog (thresholds from yong2009) in the reference RT
  loop (``ns_rt_loop --replay``) on the drifted plant, the same raster, every effect and noise on,
  no dither: the trip time [ms] from the start and the fault, or "none";
- drift: ``nanoscan.robust.drift.drift_report`` on the loop's own ``--csv`` log with
  ``--dither-mv 20`` (64 lines), for the loops that did not trip: each axis's f1 estimate against
  the plant's true f1.

Asserted: 0 unflagged unstable loops (a loop that diverged or tripped that the guard called
stable, or an unstable one that neither the simulator nor the watchdog stopped), and 0 false
trips (a trip on a loop the guard calls stable, nominal included).
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from nanoscan.design import design_stage
from nanoscan.errors import DivergenceError
from nanoscan.export.rt import build_rt_on_plant
from nanoscan.robust import drift
from nanoscan.robust.vary import vary_stage
from nanoscan.scan.raster_scan import lead_in, make_raster
from nanoscan.sim.core import EFFECTS, simulate
from nanoscan.sim.guard import check_loop
from nanoscan.stage import load

CSRC = Path(__file__).resolve().parents[1] / "csrc"
ALL = (1 << len(EFFECTS)) - 1
CASES = [("nominal", {}), ("f1 x0.7", {"f1_scale": 0.7}), ("f1 x0.9", {"f1_scale": 0.9}),
         ("f1 x1.08", {"f1_scale": 1.08}), ("f1 x1.2", {"f1_scale": 1.2}),
         ("gain x0.8", {"gain_x_scale": 0.8, "gain_y_scale": 0.8}),
         ("gain x1.3", {"gain_x_scale": 1.3, "gain_y_scale": 1.3}), ("gain_x x3.0", {"gain_x_scale": 3.0})]


def _reference(stage, lines: int) -> np.ndarray:
    r = make_raster(range_m=10e-6, lines=lines, rate_hz=100.0, fs_hz=stage.fs_hz)
    return np.vstack([lead_in(r.reference[0], stage.fs_hz, 0.05), r.reference])


def _simulated(plant, ref, ctrl, seed: int) -> str:
    try:
        simulate(plant, ref, ctrl, seed=seed)
    except DivergenceError as e:
        return f"diverged {e.axis} at {e.time_s * 1e3:.1f} ms"
    return "ok"


def _row(name, vary, stage, ctrl, lines, seed, td):
    plant = vary_stage(stage, **vary) if vary else stage
    chk = check_loop(plant, ctrl)
    ref = _reference(plant, lines)
    sim = _simulated(plant, ref, ctrl, seed)
    loop = build_rt_on_plant(ctrl, stage, plant, Path(td) / name.replace(" ", "_"), "kb", CSRC, single=True)
    g = np.array([stage.sensor_gain(a) for a in "xy"])
    rep = loop.replay(ref / g, seed=seed, flags=ALL)
    trip = rep.trip()
    est = None
    if trip is None:
        log = Path(td) / f"{name.replace(' ', '_')}.csv"
        dl = loop.replay(_reference(plant, 64) / g, seed=seed, flags=ALL, dither_mv=20.0, csv=log)
        if dl.trip() is None:
            r = drift.drift_report(drift.read_csv_log(log), ctrl, stage)
            est = {a: r.axes[a].f1_hz / plant.modes_of(a)[0].freq_hz - 1.0 for a in "xy"}
    return dict(name=name, stable=chk.stable, rho=chk.spectral_radius, sim=sim,
                trip_ms=None if trip is None else trip / stage.fs_hz * 1e3,
                fault=0 if trip is None else int(rep.fault[trip]), est=est)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=16)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    stage = load("yong2009")
    ctrl = design_stage(stage, weights="paper", method="hinf").controller
    faults = {0: "", 1: "sat x", 2: "sat y", 3: "env x", 4: "env y"}
    print(f"paper design on drifted yong2009; {a.lines}-line 100 Hz raster, every effect on, seed {a.seed}")
    print(f"{'stage':<12} {'guard':<9} {'rho':>10} {'simulated':<24} {'watchdog trip':<18} drift estimate (error vs true f1)")
    rows, unflagged, false_trips = [], 0, 0
    with tempfile.TemporaryDirectory() as td:
        for name, vary in CASES:
            r = _row(name, vary, stage, ctrl, a.lines, a.seed, td)
            rows.append(r)
            stopped = r["sim"] != "ok" or r["trip_ms"] is not None
            unflagged += (r["stable"] and r["sim"] != "ok") or (not r["stable"] and not stopped)
            false_trips += r["stable"] and r["trip_ms"] is not None
            trip = "none" if r["trip_ms"] is None else f"{r['trip_ms']:.2f} ms ({faults[r['fault']]})"
            est = "-" if r["est"] is None else "  ".join(f"{ax} {e * 100:+.2f} %" for ax, e in r["est"].items())
            print(f"{name:<12} {'stable' if r['stable'] else 'UNSTABLE':<9} {r['rho']:>10.6f} {r['sim']:<24} "
                  f"{trip:<18} {est}", flush=True)
    print(f"unflagged unstable loops: {unflagged}; false trips on stable loops: {false_trips}")
    assert unflagged == 0 and false_trips == 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
