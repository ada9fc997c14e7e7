"""Stability boundaries by bisection side by side with a dense grid of eigenvalue checks.

For the paper design on yong2009, each stage parameter's stable interval is found (1) by
``nanoscan.robust.boundary`` (walk + bisection, tolerance 1e-4) and (2) by a dense grid of closed-loop
eigenvalue checks (``grid_boundary``; spacing printed). Prints both edges, their difference (must be
within the grid spacing plus the bisection tolerance), the eigenvalue problems solved and the time
of each. Also the time of the disk margins and the mu bound.

    PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_robust.py
"""
from __future__ import annotations

import math
import time

import numpy as np

from nanoscan.design import design_stage
from nanoscan.robust import boundary, disk_margins, mu_bound
from nanoscan.robust.boundary import grid_boundary
from nanoscan.robust.plant import controller_ss
from nanoscan.stage import load

#: grids of the reference (log spacing for scales); spans chosen around the edges found
GRIDS = {
    "f1_scale": np.geomspace(0.5, 2.0, 2801),
    "gain_x_scale": np.geomspace(0.5, 4.0, 2081),
    "gain_y_scale": np.geomspace(0.5, 4.0, 2081),
    "extra_delay_samples": np.linspace(-2.0, 6.0, 1601),
}


def main() -> None:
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


if __name__ == "__main__":
    main()
