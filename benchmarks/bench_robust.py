"""Stability boundaries by bisection side by side with a dense grid of eigenvalue checks.

For the paper design on yong2009, each stage parameter's stable interval is found (1) by
``nanoscan.robust.boundary`` (walk + bisection, tolerance 1e-4) and (2) by a dense grid of closed-loop
eigenvalue checks (``grid_boundary``; spacing printed). Prints both edges, their difference (must be
within the grid spacing plus the bisection tolerance), the eigenvalue problems solved and the time
of each. Also the time of the disk margins and the mu bound, and (``--tradeoff``, default on) the
robust design of issue 14 item 6 over f1 0.7..1.3 and gains 0.9..1.1: the table of W_u, |S|
bandwidth and stable f1 interval of every design tried (robust range vs bandwidth).

    PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_robust.py
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from nanoscan.design import design_stage
from nanoscan.robust import boundary, disk_margins, mu_bound
from nanoscan.robust.boundary import grid_boundary
from nanoscan.robust.design import parse_box, robust_design, tradeoff_table
from nanoscan.sim.loop import controller_ss
from nanoscan.stage import load

#: grids of the reference (log spacing for scales); spans chosen around the edges found
GRIDS = {
    "f1_scale": np.geomspace(0.5, 2.0, 2801),
    "gain_x_scale": np.geomspace(0.5, 4.0, 2081),
    "gain_y_scale": np.geomspace(0.5, 4.0, 2081),
    "extra_delay_samples": np.linspace(-2.0, 6.0, 1601),
}


def tradeoff(stage) -> None:
    """Print the robust design over f1 0.7..1.3, gains 0.9..1.1 and the trade-off of the designs tried."""
    res = robust_design(stage, parse_box("f1=0.7:1.3,gain=0.9:1.1"))
    print(f"robust design over f1 0.7..1.3, gains 0.9..1.1 (3 dB disk margin at the vertices): W_u {res.wu:.3g}, "
          f"|S| bandwidth {res.bandwidth_hz:.1f} Hz = {res.bandwidth_ratio * 100:.0f} % of the nominal "
          f"{res.nominal_bandwidth_hz:.1f} Hz (target >= 60 %), {res.time_s:.0f} s")
    print(tradeoff_table(res))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-tradeoff", action="store_true", help="skip the robust design trade-off (about 2 min)")
    args = ap.parse_args()
    stage = load("yong2009")
    ctrl = design_stage(stage, weights="paper").controller
    K = controller_ss(ctrl)
    print("paper design on yong2009: stable interval by bisection vs a dense eigenvalue grid")
    print(f"  {'parameter':22s} {'bisection':>19s} {'grid':>19s} {'|diff|':>8s} {'spacing':>8s} "
          f"{'eig bis':>7s} {'eig grid':>8s} {'t bis [s]':>9s} {'t grid [s]':>10s} {'ratio':>6s}")
    for name, grid in GRIDS.items():
        t0 = time.perf_counter()
        iv = boundary(stage, ctrl, name, rel_tol=1e-4, ctrl=K)
        t1 = time.perf_counter()
        lo, hi = grid_boundary(stage, ctrl, name, grid, ctrl=K)
        t2 = time.perf_counter()
        spacing = float(np.max(np.diff(grid)))
        diff = max(abs(lo - iv.low) if lo > grid[0] else 0.0, abs(hi - iv.high) if hi < grid[-1] else 0.0)
        print(f"  {name:22s} {iv.low:8.4f} .. {iv.high:7.4f} {lo:8.4f} .. {hi:7.4f} {diff:8.5f} {spacing:8.5f} "
              f"{iv.evaluations:7d} {grid.size:8d} {t1 - t0:9.2f} {t2 - t1:10.2f} {(t2 - t1) / (t1 - t0):5.1f}x")
        ok = diff <= spacing + 1e-4 * max(1.0, abs(iv.high))
        print(f"  {'':22s} {'same within tolerance' if ok else 'DIFFERENT'}; grid edges clipped to its span "
              f"[{grid[0]:g}, {grid[-1]:g}]")
    t0 = time.perf_counter()
    dm = disk_margins(stage, ctrl)
    t1 = time.perf_counter()
    mu = mu_bound(stage, ctrl)
    t2 = time.perf_counter()
    m = dm["input"]["multiloop"]
    print(f"disk margin (input, multiloop) {m.gain_db:.2f} dB / {m.phase_deg:.1f} deg in {t1 - t0:.2f} s; "
          f"mu bound (f1, gains +-10 %) {mu.peak:.3f} at {mu.peak_hz:.0f} Hz in {t2 - t1:.2f} s")
    print(f"  1/mu guarantees f1 within +-{10 / mu.peak:.1f} %, gains within +-{10 / mu.peak:.1f} % together"
          if math.isfinite(mu.peak) and mu.peak > 0 else "")
    if not args.no_tradeoff:
        tradeoff(stage)


if __name__ == "__main__":
    main()
