"""The tolerance x bandwidth front: nominal H-infinity, today's uncertainty weights, and D-K (issue 24 item 3).

For f1 tolerances of +-10, 20, 30, 40 % (gains +-10 %), three designs:

- ``nominal``: ``design_stage(stage)`` (per-axis H-infinity; not designed for the box);
- ``weights``: ``nanoscan.robust.design.robust_design`` (today's method);
- ``dk``: ``nanoscan.robust.dk.dk_design`` (D-G-K over the 2x2 loop; ``require=False``: the best
  verified controller is reported also when it misses the box).

Every design is measured the same way on the exact stage: the smaller axis |S| -3 dB bandwidth of
the discrete 2x2 loop (``dk.s_bandwidth_hz``), the stable f1 interval (``boundary``, bisection),
the worst-vertex multiloop disk gain margin, the spectral radius at every vertex, and the mu
upper bound over the box (``mu_bound``, f1 and gains). "met" = stable at every vertex with a disk
margin >= 3 dB (the check ``design --robust`` makes). Targets (issue 24) on yong2009 at +-30 %:
D-K >= 85 % of the nominal |S| bandwidth, mu < 1, every vertex stable, disk margin >= 3 dB; D-K >=
weights at every tolerance. Then ``--stages N`` stages of the random family (``random_stage(seed)``,
seeds 0..N-1, ``--weights auto``) and the medians.

    PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_robust_front.py \
        [--stages 10] [--tolerances 0.1,0.2,0.3,0.4] [--plot front.png] [--out front.json]
"""
from __future__ import annotations

import argparse
import json
import math
import time
import warnings

import numpy as np

from nanoscan.design import design_stage
from nanoscan.errors import DesignError
from nanoscan.robust import boundary, mu_bound
from nanoscan.robust.design import robust_design
from nanoscan.robust.dk import dk_design, s_bandwidth_hz, vertex_radii, worst_vertex_disk_db
from nanoscan.stage import load
from nanoscan.stage.family import random_stage


def measure(stage, ctrl, box: dict) -> dict:
    """Return the figures of one controller over ``box`` (module docstring)."""
    radii = [r for _, r in vertex_radii(stage, ctrl, box)]
    stable = max(radii) < 1
    disk = worst_vertex_disk_db(stage, ctrl, box) if stable else -math.inf
    try:
        iv = boundary(stage, ctrl, "f1_scale", rel_tol=1e-3)
        interval = (iv.low, iv.high)
    except DesignError:
        interval = (math.nan, math.nan)
    rf = box["f1_scale"][1] - 1.0
    mu = mu_bound(stage, ctrl, f1_range=rf, gain_range=0.1).peak if stable else math.inf
    return {"bandwidth_hz": s_bandwidth_hz(stage, ctrl), "vertices_stable": bool(stable),
            "max_vertex_radius": float(max(radii)), "disk_db": float(disk), "f1_interval": interval, "mu": float(mu),
            "passed": bool(stable and disk >= 3.0)}


def one_stage(stage, weights: str, tolerances) -> list:
    """Return the rows (tolerance, method, figures) of one stage."""
    rows = []
    t0 = time.process_time()
    nominal = design_stage(stage, weights=weights).controller
    t_nom = time.process_time() - t0
    for tol in tolerances:
        box = {"f1_scale": (1 - tol, 1 + tol), "gain_x_scale": (0.9, 1.1), "gain_y_scale": (0.9, 1.1)}
        rows.append({"tolerance": tol, "method": "nominal", "cpu_s": t_nom, **measure(stage, nominal, box)})
        for method in ("weights", "dk"):
            t0 = time.process_time()
            try:
                if method == "weights":
                    ctrl = robust_design(stage, box, weights=weights).controller
                    extra = {}
                else:
                    res = dk_design(stage, box, weights=weights, require=False)
                    ctrl = res.controller
                    extra = {"dk_stopped": res.stopped, "dk_kept_iteration": res.best_iteration,
                             "dk_iterations": len(res.history), "dk_profile_cpu_s": res.profile_s}
            except (DesignError, ValueError) as exc:
                rows.append({"tolerance": tol, "method": method, "bandwidth_hz": math.nan, "passed": False,
                             "why": str(exc)[:200], "cpu_s": time.process_time() - t0})
                continue
            rows.append({"tolerance": tol, "method": method, "cpu_s": time.process_time() - t0,
                         **measure(stage, ctrl, box), **extra})
        for r in rows[-3:]:
            print(f"  {stage.name:12s} +-{100 * tol:3.0f} % {r['method']:8s} {_line(r)}", flush=True)
    return rows


def _line(r: dict) -> str:
    if "why" in r:
        return f"failed: {r['why'][:100]} ({r['cpu_s']:.0f} s)"
    lo, hi = r["f1_interval"]
    return (f"|S| bw {r['bandwidth_hz']:6.1f} Hz  f1 stable {lo:.3f}..{hi:.3f}  worst-vertex disk "
            f"{r['disk_db']:5.2f} dB  mu {r['mu']:.3g}  {'met' if r['passed'] else 'NOT met'}  ({r['cpu_s']:.0f} s CPU)")


def targets(rows: list) -> list:
    """Return the lines of issue 24's targets on the yong2009 rows."""
    by = {(r["tolerance"], r["method"]): r for r in rows}
    out = []
    for tol in sorted({r["tolerance"] for r in rows}):
        d, w = by.get((tol, "dk")), by.get((tol, "weights"))
        if d and w:
            bw_w = w["bandwidth_hz"] if w.get("passed") else 0.0
            ok = d.get("passed") and d["bandwidth_hz"] >= bw_w
            out.append(f"  +-{100 * tol:.0f} %: D-K {d['bandwidth_hz']:.1f} Hz ({'met' if d.get('passed') else 'not met'})"
                       f" vs weights {w['bandwidth_hz']:.1f} Hz ({'met' if w.get('passed') else 'not met'}): "
                       f"{'D-K >= weights' if ok else 'D-K below the weights or not met'}")
    d, n = by.get((0.3, "dk")), by.get((0.3, "nominal"))
    if d and n and "why" not in d:
        ratio = d["bandwidth_hz"] / n["bandwidth_hz"]
        out.append(f"  +-30 %: D-K keeps {100 * ratio:.0f} % of the nominal {n['bandwidth_hz']:.1f} Hz (target >= 85 %), "
                   f"mu {d['mu']:.3g} (target < 1), vertices {'stable' if d['vertices_stable'] else 'UNSTABLE'}, "
                   f"disk {d['disk_db']:.2f} dB (target >= 3)")
    return out


def medians(rows: list) -> list:
    """Return the lines of the family medians per tolerance and method (a design that failed or misses the box
    counts as 0 Hz: it is not a design for that box)."""
    out = []
    for tol in sorted({r["tolerance"] for r in rows}):
        for m in ("nominal", "weights", "dk"):
            rs = [r for r in rows if r["tolerance"] == tol and r["method"] == m]
            if not rs:
                continue
            bw = [r["bandwidth_hz"] if r.get("passed") and np.isfinite(r.get("bandwidth_hz", math.nan)) else 0.0
                  for r in rs]
            met = sum(bool(r.get("passed")) for r in rs)
            disk = [r["disk_db"] for r in rs if "disk_db" in r and np.isfinite(r["disk_db"])]
            out.append(f"  +-{100 * tol:3.0f} % {m:8s} median |S| bw {np.median(bw):6.1f} Hz (p10..p90 "
                       f"{np.percentile(bw, 10):.0f}..{np.percentile(bw, 90):.0f}), box met {met}/{len(rs)}, median "
                       f"worst-vertex disk {np.median(disk) if disk else math.nan:.2f} dB")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stages", type=int, default=10, help="random-family stages (seeds 0..N-1; 0: yong2009 only)")
    ap.add_argument("--tolerances", default="0.1,0.2,0.3,0.4", help="f1 tolerances (fractions)")
    ap.add_argument("--no-yong2009", action="store_true", help="skip yong2009")
    ap.add_argument("--plot", default=None, metavar="PATH", help="write the yong2009 front figure")
    ap.add_argument("--out", default=None, metavar="FILE", help="write every row as JSON")
    args = ap.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)    # overflow warnings of failed balanced truncations (caught)
    tols = [float(t) for t in args.tolerances.split(",")]
    doc = {"tolerances": tols, "yong2009": [], "family": {}}
    if not args.no_yong2009:
        print("yong2009 (paper weights):")
        doc["yong2009"] = one_stage(load("yong2009"), "paper", tols)
        print("targets:")
        print("\n".join(targets(doc["yong2009"])))
        if args.plot:
            from nanoscan.robust.plots import plot_front

            print(f"wrote {plot_front(doc['yong2009'], args.plot)}")
    for seed in range(args.stages):
        print(f"family stage seed {seed} (weights auto):")
        try:
            doc["family"][seed] = one_stage(random_stage(seed), "auto", tols)
        except (DesignError, ValueError) as exc:
            print(f"  seed {seed}: nominal design failed: {str(exc)[:120]}")
    if doc["family"]:
        print(f"family medians over seeds {sorted(doc['family'])}:")
        print("\n".join(medians([r for rows in doc["family"].values() for r in rows])))
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(doc, fh, indent=1, default=lambda o: None if isinstance(o, float) and not math.isfinite(o) else str(o))


if __name__ == "__main__":
    main()
