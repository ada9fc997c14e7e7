"""Image error vs frame rate: raster (the old method) beside spiral (CAV, CLV) and Lissajous scans.

Every scan images the same 10 um square of a 2 um, 20 nm pillar grating with 64 x 64 pixels
in the same frame time, in closed loop on yong2009 with the paper's H-infinity design; the
figures of merit are taken over the same centred square (the one inscribed in the spiral's
disc, 6.7 um) for all. Pixels are placed by the reference (the instrument's way) and by the
sensor; "ideal" is the same trajectory on a perfect stage (the interpolation floor). Ratios
are against the raster at the same frame time.

    PYTHONPATH=src python benchmarks/bench_image.py [--plot PATH] [--pixels N]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from nanoscan.design import design_stage
from nanoscan.image import acquire, figures_of_merit, form_images, ideal_acquisition, make_trajectory, parse_sample
from nanoscan.image.plots import plot_error_vs_frame_rate
from nanoscan.image.samples import MAP_MARGIN, MAP_NODES
from nanoscan.image.trajectories import SPIRAL_WINDOW
from nanoscan.stage import load

RANGE_M = 10e-6
SCANS = ("raster", "spiral-cav", "spiral-clv", "lissajous")
FRAME_TIMES_S = (0.25, 0.5, 1.0, 2.0, 4.0)


def _row(stage, ctrl, sample, kind, frame_time_s, pixels):
    traj = make_trajectory(kind, frame_time_s, pixels, RANGE_M, stage.fs)
    t0 = time.perf_counter()
    acq = acquire(stage, ctrl, traj, sample, seed=0)
    window = SPIRAL_WINDOW * RANGE_M
    ref = figures_of_merit(next(iter(form_images(acq, "reference").values())), sample, window)
    sen = figures_of_merit(next(iter(form_images(acq, "sensor").values())), sample, window)
    ideal = figures_of_merit(next(iter(form_images(ideal_acquisition(traj, sample)).values())), sample, window)
    return {"scan": kind, "frame_time_s": traj.frame_time_s, "frame_rate_hz": 1.0 / traj.frame_time_s,
            "rms_height_error_nm": ref.rms_height_error_m * 1e9, "distortion_nm": ref.distortion_m * 1e9,
            "sensor_rms_height_error_nm": sen.rms_height_error_m * 1e9,
            "ideal_rms_height_error_nm": ideal.rms_height_error_m * 1e9, "seconds": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pixels", type=int, default=64)
    ap.add_argument("--plot", default=str(Path(tempfile.gettempdir()) / "bench_image.png"))
    args = ap.parse_args()
    stage = load("yong2009")
    ctrl = design_stage(stage).controller
    sample = parse_sample("grating:pitch=2e-6,height=20e-9,axis=xy", MAP_MARGIN * RANGE_M, RANGE_M / MAP_NODES)
    table = [_row(stage, ctrl, sample, k, T, args.pixels) for T in FRAME_TIMES_S for k in SCANS]
    print(f"closed loop, yong2009, {args.pixels} x {args.pixels} px over {RANGE_M * 1e6:g} um, pillar grating "
          f"2 um / 20 nm; figures over the central {SPIRAL_WINDOW * RANGE_M * 1e6:.2f} um square")
    print(f"{'frame s':>8s} {'scan':11s} {'RMS err nm':>10s} {'/raster':>8s} {'distort nm':>10s} {'/raster':>8s} "
          f"{'sensor RMS':>10s} {'/raster':>8s} {'ideal RMS':>9s} {'run s':>6s}")
    for T in FRAME_TIMES_S:
        rows = [r for r in table if abs(r["frame_time_s"] - T) < 1e-9]
        base = rows[0]
        for r in rows:
            print(f"{T:8.2f} {r['scan']:11s} {r['rms_height_error_nm']:10.2f} "
                  f"{r['rms_height_error_nm'] / base['rms_height_error_nm']:8.2f} {r['distortion_nm']:10.1f} "
                  f"{r['distortion_nm'] / base['distortion_nm']:8.2f} {r['sensor_rms_height_error_nm']:10.2f} "
                  f"{r['sensor_rms_height_error_nm'] / base['sensor_rms_height_error_nm']:8.2f} "
                  f"{r['ideal_rms_height_error_nm']:9.2f} {r['seconds']:6.2f}")
    print(f"plot: {plot_error_vs_frame_rate(table, args.plot)}")


if __name__ == "__main__":
    main()
