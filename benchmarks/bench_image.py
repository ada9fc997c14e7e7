"""Image error vs frame rate: raster (the old method) beside spiral (CAV, CLV) and Lissajous scans.

Every scan images the same 10 um square of a 2 um, 20 nm pillar grating with 64 x 64 pixels
in the same frame time, in closed loop on yong2009 with the paper's H-infinity design; the
figures of merit are taken over the same centred square (the one inscribed in the spiral's
disc, 6.7 um) for all. Pixels are placed by the reference (the instrument's way) and by the
sensor; "ideal" is the same trajectory on a perfect stage (the interpolation floor). Ratios
are against the raster at the same frame time.

Then the scores of issue 25, side by side with the previous placement: for each scan on the
ideal stage and in closed loop, pixels placed by the reference (the previous default), by the
raw sensor reading (the previous sensor placement: lagging by the sensor chain) and by the
lag-compensated sensor (``nanoscan.image.form.sensor_positions``): NCC of the registered image
with the sample, height error, distortion and valid fraction on the pillar grating (``--pixels``
px, 100 lines/s), ranked by NCC; and the pitch of a line grating by sub-pixel edges
(``nanoscan.image.pitch``) at ``--pitch-pixels`` px over 4.5 periods, with its uncertainty
(issue 25: within 0.1 % ideal, 0.3 % closed loop with sensor placement).

    PYTHONPATH=src python benchmarks/bench_image.py [--plot PATH] [--pixels N] [--pitch-pixels N]
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from nanoscan.design import design_stage
from nanoscan.image import acquire, figures_of_merit, form_images, ideal_acquisition, make_trajectory, parse_sample
from nanoscan.image.merit import rank
from nanoscan.image.pitch import image_pitch
from nanoscan.image.plots import plot_error_vs_frame_rate
from nanoscan.image.samples import MAP_MARGIN, MAP_NODES
from nanoscan.image.trajectories import SPIRAL_WINDOW
from nanoscan.stage import load

RANGE_M = 10e-6
SCANS = ("raster", "spiral-cav", "spiral-clv", "lissajous")
FRAME_TIMES_S = (0.25, 0.5, 1.0, 2.0, 4.0)


def _row(stage, ctrl, sample, kind, frame_time_s, pixels):
    traj = make_trajectory(kind, frame_time_s, pixels, RANGE_M, stage.fs_hz)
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
    ap.add_argument("--pitch-pixels", type=int, default=128)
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
    scores(stage, ctrl, sample, args.pixels)
    pitches(stage, ctrl, args.pitch_pixels)


#: The placements compared: the previous two (reference; sensor as read) beside the lag-compensated sensor.
PLACEMENTS = ("reference", "sensor, raw", "sensor")
RATE_HZ = 100.0        # lines per second: every scan takes the raster's frame time


def _placed(acq, placement: str):
    """Return the main image of ``acq`` placed as ``placement`` ("sensor, raw": the reading, no lag compensation)."""
    if placement == "sensor, raw":
        acq, placement = dataclasses.replace(acq, sensor_lag_s=(0.0, 0.0)), "sensor"
    return next(iter(form_images(acq, placement).values()))


def _acquisitions(stage, ctrl, sample, kind: str, pixels: int):
    """Yield (stage label, trajectory, acquisition): the ideal stage, then the closed loop (seed 0)."""
    traj = make_trajectory(kind, pixels / RATE_HZ, pixels, RANGE_M, stage.fs_hz)
    yield "ideal", traj, ideal_acquisition(traj, sample)
    yield "closed", traj, acquire(stage, ctrl, traj, sample, seed=0)


def scores(stage, ctrl, sample, pixels: int) -> None:
    """Print NCC, height error, distortion and valid fraction per scan, stage and placement, ranked by NCC."""
    merits = {}
    for kind in SCANS:
        for where, traj, acq in _acquisitions(stage, ctrl, sample, kind, pixels):
            for pl in PLACEMENTS if where == "closed" else ("reference",):
                merits[(kind, where, pl)] = figures_of_merit(_placed(acq, pl), sample, traj.window_m)
    print(f"\n== issue 25 scores: {pixels} px, {pixels / RATE_HZ:g} s a frame, pillar grating; each scan's own "
          f"window; ranked by NCC (the ideal stage: reference = sensor) ==")
    print(f"{'rank':>4s} {'scan':11s} {'stage':6s} {'placement':12s} {'NCC':>6s} {'height nm':>9s} {'distort nm':>10s} "
          f"{'valid %':>7s}")
    for n, key in enumerate(rank(merits), 1):
        f = merits[key]
        print(f"{n:4d} {key[0]:11s} {key[1]:6s} {key[2]:12s} {f.ncc:6.3f} {f.rms_height_error_m * 1e9:9.2f} "
              f"{f.distortion_m * 1e9:10.1f} {100 * f.valid_fraction:7.1f}")


def pitches(stage, ctrl, pixels: int, pitch_m: float = 2e-6) -> None:
    """Print the edge pitch of a line grating per scan, stage and placement, error and uncertainty in %."""
    sample = parse_sample(f"grating:pitch={pitch_m:g},height=20e-9,axis=x", MAP_MARGIN * RANGE_M, RANGE_M / MAP_NODES)
    print(f"\n== issue 25 pitch: line grating {pitch_m * 1e6:g} um, {pixels} px, {pixels / RATE_HZ:g} s a frame; "
          f"error against the nominal pitch [%] (1 sigma); targets 0.1 % ideal, 0.3 % closed loop + sensor ==")
    print(f"{'scan':11s} {'stage':6s} " + " ".join(f"{pl:>20s}" for pl in PLACEMENTS) + f" {'valid % (sensor)':>17s}")
    for kind in SCANS:
        for where, traj, acq in _acquisitions(stage, ctrl, sample, kind, pixels):
            cells, valid = [], float("nan")
            for pl in PLACEMENTS if where == "closed" else ("reference",):
                im = _placed(acq, pl)
                p = image_pitch(im, sample, traj.window_m)
                cells.append(f"{(p.pitch_m / pitch_m - 1) * 100:+8.3f} ({p.sigma_m / pitch_m * 100:.3f})" if p else
                             "no edges")
                valid = im.valid_fraction
            print(f"{kind:11s} {where:6s} " + " ".join(f"{c:>20s}" for c in cells) + f" {100 * valid:17.1f}")


if __name__ == "__main__":
    main()
