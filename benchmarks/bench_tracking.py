"""Tracking beyond feedback (issue 12): open loop, H-inf, H-inf + inversion, H-inf + ILC, side by side.

yong2009, all simulator effects on, true position over the central 90 %, 256 lines over 10 um, at
40, 60, 100, 270 and 540 Hz, on the "rounded" raster (turnarounds as wide as the feedforward's band)
and on the plain triangle. Then the targets of issue 12 (met or not), the split of each error into
its repeatable and noise parts (two seeds), the ILC's cost per iteration against the scan's duration,
and the robustness runs: feedforward and ILC built from the *identified* model on stages whose
first resonances are 10 % lower/higher and whose gains are 10 % off.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_tracking.py [--run-dir DIR]`` where DIR
holds model.json, controller.json and frf.csv of ``nanoscan reproduce`` (without it the FRF is
measured, the model identified and the paper's controller designed first, in a temporary
directory, through the CLI).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RATES = (40, 60, 100, 270, 540)
TARGETS = {100: (3.0, 2.0), 270: (15.0, 3.0), 540: (40.0, 4.5)}     # issue 25, smoothed raster: X, Y RMS true [nm]
SHAPES = ("smoothed", "rounded")      # the paper's raster (linear over the central 90 %) first
METHODS = ("open", "none", "inversion", "ilc")
LABEL = {"open": "open loop", "none": "H-inf", "inversion": "H-inf+inversion", "ilc": "H-inf+ILC"}


def _inputs(run_dir: str | None):
    from nanoscan.formats import controller_json as controller, lti_json as lti
    from nanoscan.formats.frf_csv import read_frf_csv

    if run_dir is None:
        run_dir = tempfile.mkdtemp(prefix="bench_tracking_")
        py = [sys.executable, "-m", "nanoscan"]
        for args in (["measure-frf", "yong2009", "--out", f"{run_dir}/frf.csv"],
                     ["identify", f"{run_dir}/frf.csv", "--weight", "coherence", "--no-plots", "--out",
                      f"{run_dir}/model.json"],
                     ["design", f"{run_dir}/model.json", "--weights", "paper", "--out", f"{run_dir}/controller.json"]):
            subprocess.run(py + args, check=True, capture_output=True)
    d = Path(run_dir)
    return lti.load(d / "model.json"), controller.load(d / "controller.json"), read_frf_csv(d / "frf.csv"), d


def _row(tr) -> tuple:
    m = tr.scan.metrics
    return (m.x_rms_true * 1e9, m.y_line_rms_true * 1e9, m.x_rms_measured * 1e9, m.y_line_rms_measured * 1e9,
            int(tr.scan.saturated_samples.sum()))


def _table(runs: dict, shape: str) -> None:
    print(f"\n== {shape} raster: X RMS / Y line RMS, true (measured) [nm]; ratio = H-inf / H-inf+ILC ==")
    print(f"{'rate':>6s} " + " ".join(f"{LABEL[m]:>26s}" for m in METHODS) + f" {'ratio X':>8s} {'ratio Y':>8s}  ILC")
    for rate in runs["ilc"]:
        cells = []
        for m in METHODS:
            x, y, xm, ym, sat = _row(runs[m][rate])
            cells.append(f"{x:7.1f}/{y:5.2f} ({xm:6.0f}/{ym:4.1f}){'*' if sat else ' '}")
        hinf, ilc = _row(runs["none"][rate]), _row(runs["ilc"][rate])
        it = runs["ilc"][rate].ilc
        print(f"{rate:5g}  " + " ".join(f"{c:>26s}" for c in cells)
              + f" {hinf[0] / ilc[0]:8.1f} {hinf[1] / ilc[1]:8.2f}  {it.iterations - 1} updates ({it.stop_reason[:9]})")
    print("  (* = actuator saturated; measured X is against the reference, so it carries the sensor lag)")
    from nanoscan.track.shape import shape_note

    for rate in runs["none"]:
        print(f"  {shape_note(runs['none'][rate].setup.raster)}")


def _side_by_side(runs: dict) -> None:
    print("\n== H-inf + ILC (data-driven), smoothed beside rounded: X RMS / Y line RMS true [nm], learned band ==")
    print(f"{'rate':>6s} " + " ".join(f"{sh:>34s}" for sh in SHAPES))
    for rate in runs[SHAPES[0]]["ilc"]:
        cells = []
        for sh in SHAPES:
            tr = runs[sh]["ilc"][rate]
            x, y, _, _, sat = _row(tr)
            cells.append(f"{x:7.2f} / {y:5.2f}{'*' if sat else ' '} ({tr.ilc.iterations - 1} upd, {tr.ilc.band_hz:5.0f} Hz)")
        print(f"{rate:5g}  " + " ".join(f"{c:>34s}" for c in cells))


def _targets(runs: dict) -> None:
    print("\n== issue 25 targets (smoothed raster, true position) ==")
    for rate, (xt, yt) in TARGETS.items():
        tr = runs["ilc"][rate]
        x, y, _, _, sat = _row(tr)
        it = tr.ilc
        budget_ms = tr.scan.raster.duration_s / 100 * 1e3
        worst_ms = max(it.compute_s) * 1e3 if it.compute_s else 0.0
        median_ms = float(np.median(it.compute_s)) * 1e3 if it.compute_s else 0.0
        wall_ms = float(np.median(it.compute_wall_s)) * 1e3 if it.compute_wall_s else 0.0
        ok = lambda b: "met" if b else "MISSED"          # noqa: E731
        print(f"  {rate:3d} Hz: X {x:6.2f} nm <= {xt:g}: {ok(x <= xt)};  Y {y:5.2f} nm <= {yt:g}: {ok(y <= yt)};  "
              f"saturation {sat} samples: {ok(sat == 0)};  ILC {it.iterations - 1} updates <= 10: "
              f"{ok(it.iterations - 1 <= 10)};\n          ILC update CPU time {median_ms:.1f} ms median, {worst_ms:.1f} ms worst "
              f"<= {budget_ms:.1f} ms (1/100 of the {tr.scan.raster.duration_s:.2f} s scan): {ok(worst_ms <= budget_ms)} "
              f"(wall {wall_ms:.1f} ms median at load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
        c = it.convergence
        print(f"          convergence ||Q(I - beta L P)||: {c.nominal:.2f} model, {c.worst:.2f} worst on the +-10 % "
              f"spread; {it.stop_reason}")


def _split(setup_tr, seeds=(0, 1)) -> tuple:
    """Return (repeatable, noise) RMS [nm] of X and Y-line true errors from two seeds of the same scan."""
    from nanoscan.track.feedforward_scan import scan_with

    tr = setup_tr
    sig = None
    if tr.feedforward == "inversion":
        from nanoscan.track.feedforward_scan import base_signal
        sig = base_signal(tr.setup)
    elif tr.feedforward == "ilc":
        sig = tr.learned.signal
    res = [scan_with(tr.setup, sig, seed=s) for s in seeds]
    r = tr.setup.raster
    w = r.x_central
    ex = [r.reference[w, 0] - q.position[w, 0] for q in res]
    ey = []
    for q in res:
        y, line = q.position[w, 1], r.line[w]
        mean = np.bincount(line, y, r.lines) / np.maximum(np.bincount(line, minlength=r.lines), 1)
        ey.append(y - mean[line])
    out = []
    for e1, e2 in (ex, ey):
        noise = np.sqrt(np.mean((e1 - e2) ** 2) / 2)
        rep = np.sqrt(max(np.mean(((e1 + e2) / 2) ** 2) - noise**2 / 2, 0.0))
        out += [rep * 1e9, noise * 1e9]
    return tuple(out)


def _splits(runs: dict) -> None:
    print("\n== error split (smoothed raster): repeatable / noise, true position [nm] (seeds 0 and 1) ==")
    print(f"{'rate':>6s} " + " ".join(f"{LABEL[m]:>28s}" for m in ("none", "inversion", "ilc")))
    for rate in TARGETS:
        cells = []
        for m in ("none", "inversion", "ilc"):
            xr, xn, yr, yn = _split(runs[m][rate])
            cells.append(f"X {xr:6.1f}/{xn:4.2f} Y {yr:4.2f}/{yn:4.2f}")
        print(f"{rate:5d}  " + " ".join(f"{c:>28s}" for c in cells))


def _robust(stage, model, ctrl, frf, rates=(100, 270, 540)) -> None:
    from nanoscan import track
    from nanoscan.sim.loop import controller_ss, spectral_radius
    from nanoscan.track.holding import holding_controller

    hold = holding_controller(model, stage.fs_hz, crossover_hz=40.0)
    print("\n== robustness: feedforward and ILC from the identified (nominal) model on perturbed stages ==")
    print("   X / Y line RMS true [nm]; rho = closed-loop spectral radius (>= 1: the feedback loop is unstable)")
    for fsc, gsc in ((0.9, 0.9), (0.9, 1.1), (1.1, 0.9), (1.1, 1.1)):
        st = track.perturbed_stage(stage, freq_scale=fsc, gain_scale=gsc)
        for name, K in (("H-inf", ctrl), ("hold 40 Hz", hold)):
            rho = spectral_radius(st, controller_ss(K))
            cells = []
            for rate in rates:
                if rho >= 1.0:
                    cells.append("loop unstable: no feedforward can help")
                    continue
                vals = []
                for ff in ("none", "inversion", "ilc"):
                    tr = track.track_scan(st, K, model, feedforward=ff, rate_hz=rate, shape="smoothed", frf=frf)
                    vals.append(f"{tr.scan.metrics.x_rms_true * 1e9:.0f}/{tr.scan.metrics.y_line_rms_true * 1e9:.1f}")
                cells.append(" -> ".join(vals))
            print(f"  f1 x {fsc:.1f}, gains x {gsc:.1f}, {name:10s} rho {rho:.4f}: "
                  + "; ".join(f"{r} Hz {c}" for r, c in zip(rates, cells)))
    print("   (each cell: feedback only -> + inversion -> + ILC)")


def _y_detuned(stage, model, ctrl, frf, gain: float = 0.5) -> None:
    """The Y loop's gain lowered once the feedforward tracks: less sensor noise reaches the motion."""
    import control as ct

    from nanoscan import track
    from nanoscan.formats.controller_json import Controller
    from nanoscan.sim.loop import controller_ss, spectral_radius
    from nanoscan.track.feedforward_scan import scan_with

    Ky = ctrl.y * gain
    K2 = Controller(fs_hz=ctrl.fs_hz, x=ctrl.x, y=ct.ss(Ky.A, Ky.B, Ky.C, Ky.D, ctrl.y.dt),
                    meta={"method": f"paper H-inf, Y loop gain x {gain:g}"})
    rho = spectral_radius(stage, controller_ss(K2))
    print(f"\n== Y loop gain x {gain:g} (H-inf X loop unchanged), + ILC; closed-loop spectral radius {rho:.5f} ==")
    for rate in TARGETS:
        for name, K in (("H-inf", ctrl), (f"H-inf, Y x {gain:g}", K2)):
            tr = track.track_scan(stage, K, model, feedforward="ilc", rate_hz=rate, shape="smoothed", frf=frf)
            ys = [tr.scan.metrics.y_line_rms_true * 1e9] + [
                scan_with(tr.setup, tr.learned.signal, seed=s).metrics.y_line_rms_true * 1e9 for s in (1, 2, 3)]
            print(f"  {rate:3d} Hz {name:14s} + ILC: X {tr.scan.metrics.x_rms_true * 1e9:6.2f} nm, Y line "
                  f"{ys[0]:.2f} nm (seeds 0-3: {min(ys):.2f} .. {max(ys):.2f}), "
                  f"saturated {int(tr.scan.saturated_samples.sum())}")


def main() -> int:
    from nanoscan import track
    from nanoscan.stage import load

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run-dir", default=None, help="directory with model.json, controller.json, frf.csv")
    ap.add_argument("--no-robust", action="store_true", help="skip the perturbed stages")
    args = ap.parse_args()
    model, ctrl, frf, d = _inputs(args.run_dir)
    stage = load("yong2009")
    print(f"inputs: {d} (model order {model.nstates}, controller {ctrl.meta.get('method', '?')})")
    t0 = time.perf_counter()
    runs = {shape: track.beyond_runs(stage, ctrl, model, RATES, shape=shape, frf=frf) for shape in SHAPES + ("triangle",)}
    setup = runs["smoothed"]["ilc"][100].setup
    print(f"band of the inverse: flat to {setup.band.pass_hz:.0f} Hz, 0 at {setup.band.stop_hz:.0f} Hz "
          f"({setup.band.reason}); learning band to {setup.ilc_band.stop_hz:.0f} Hz ({setup.ilc_band.reason})")
    for shape in SHAPES + ("triangle",):
        _table(runs[shape], shape)
    _side_by_side(runs)
    _targets(runs["smoothed"])
    _splits(runs["smoothed"])
    _y_detuned(stage, model, ctrl, frf)
    if not args.no_robust:
        _robust(stage, model, ctrl, frf)
    print(f"\n(wall time {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
