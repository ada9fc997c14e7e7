"""The pipeline's default tolerance design, against the method before it, on yong2009 and the random family.

For each stage (``yong2009`` and ``nanoscan.stage.family.random_stage(seed)`` for seeds 0..N-1,
the family documented in docs/stage-family.md) and the box of ``pipeline``'s default
``--tolerance f1=-15%:+15%,gain=-10%:+10%``, with ``--weights auto``, two robust designs side by
side in this process:

- ``vertices``: ``robust_design(..., vertex_search=True)``: the box's vertices in the auto
  bandwidth search first (what ``pipeline`` does now);
- ``weights``: ``robust_design(..., vertex_search=False)``: the uncertainty-weight knobs only
  (design-model damping, then W_u: the method before it).

Printed per stage: the nominal |S| bandwidth (the smaller axis), each method's bandwidth, its
worst-vertex multiloop disk margin, its f1 stability interval and its CPU time; then the medians
and the ratios vertices/weights. Both are verified the same way (``verify_box``: every vertex
stable with >= 3 dB disk margin, each parameter's interval containing its range); a method that
finds no design is listed as failed, not dropped.

Run: ``PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_tolerance.py [--stages 10]``
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

from nanoscan.errors import DesignError
from nanoscan.experiments.tolerance import DEFAULT_TOLERANCE, parse_tolerance
from nanoscan.robust.design import robust_design
from nanoscan.stage import load
from nanoscan.stage.family import random_stage


def _one(stage, box, vertex_search: bool) -> dict:
    t0 = time.process_time()
    try:
        r = robust_design(stage, box, weights="auto", vertex_search=vertex_search)
    except DesignError as exc:
        return {"ok": False, "why": str(exc)[:90], "cpu_s": time.process_time() - t0}
    f1 = r.intervals["f1_scale"]
    return {"ok": True, "bw": r.bandwidth_hz, "bw0": r.nominal_bandwidth_hz, "cpu_s": time.process_time() - t0,
            "gm": min(v["disk_margin_db"] for v in r.vertices), "f1": (f1.low, f1.high),
            "method": r.controller.meta["robust"]["method"]}


def _cell(d: dict) -> str:
    if not d["ok"]:
        return f"{'failed':>8s} {'':>6s} {'':>13s} {d['cpu_s']:6.1f}"
    return f"{d['bw']:8.1f} {d['gm']:6.2f} {d['f1'][0]:5.3f}..{d['f1'][1]:5.3f} {d['cpu_s']:6.1f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stages", type=int, default=10, help="family stages after yong2009 (default 10)")
    ap.add_argument("--tolerance", default=DEFAULT_TOLERANCE, help=f"the box (default {DEFAULT_TOLERANCE})")
    args = ap.parse_args(argv)
    box = parse_tolerance(args.tolerance)
    stages = [("yong2009", load("yong2009"))] + [(f"family {s}", random_stage(s)) for s in range(args.stages)]
    print(f"box {args.tolerance}; weights auto; per method: |S| bw [Hz], worst-vertex disk GM [dB], f1 interval, CPU [s]")
    print(f"{'stage':>10s} {'nominal':>8s} | {'vertices (now)':^36s} | {'weights (before)':^36s}")
    rows = []
    for name, st in stages:
        new, old = _one(st, box, True), _one(st, box, False)
        bw0 = new.get("bw0", old.get("bw0", math.nan))
        print(f"{name:>10s} {bw0:8.1f} | {_cell(new)} | {_cell(old)}", flush=True)
        rows.append((bw0, new, old))
    for label, key in (("vertices", 1), ("weights", 2)):
        ok = [r[key] for r in rows if r[key]["ok"]]
        frac = [r[key]["bw"] / r[0] for r in rows if r[key]["ok"]]
        print(f"{label}: {len(ok)}/{len(rows)} designed; median bandwidth kept {100 * statistics.median(frac):.1f} % "
              f"of nominal (range {100 * min(frac):.1f}-{100 * max(frac):.1f} %); median worst-vertex disk GM "
              f"{statistics.median(d['gm'] for d in ok):.2f} dB; median CPU "
              f"{statistics.median(d['cpu_s'] for d in ok):.1f} s" if ok else f"{label}: none designed")
    both = [(r[1], r[2]) for r in rows if r[1]["ok"] and r[2]["ok"]]
    if both:
        print(f"vertices / weights, on the {len(both)} stages both designed: bandwidth ratio median "
              f"{statistics.median(a['bw'] / b['bw'] for a, b in both):.2f}, CPU ratio median "
              f"{statistics.median(a['cpu_s'] / b['cpu_s'] for a, b in both):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
