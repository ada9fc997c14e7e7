"""The pipeline on many random stages, through each route, judged on the true stage (issue 11 item 7).

Draws ``--n`` stages (default 40) from ``nanoscan.stage.family`` (seeds ``--seed`` ...). Each is
designed through up to three routes (``--routes``; ``_anystage_eval`` describes them):

* ``model``: ``design_stage(stage, weights="auto")`` on the stage's exact linear model;
* ``stage``: ``nanoscan pipeline STAGE`` (simulated FRF experiment -> identify -> design);
* ``frf``: an FRF measured on the stage (another record than the stage route's; ``--frf-seed-offset
  0`` gives the stage route's very FRF) written as a CSV, then ``nanoscan pipeline --frf FRF.csv
  --settings S.toml`` with the settings a lab would write (converters, sensor gain and noise,
  actuator range).

Every route's ``controller.json`` is read back and evaluated on the TRUE stage: verified
(achieved norm within 1 % of gamma; each axis's and the 2x2 digital loop with the computation
delay stable on the true stage), gain and phase margins (worst axis; SISO loop as the design
reports them, and loop-at-a-time with the other loop closed), the |S| -3 dB bandwidth of each
axis over its first mode, and open- vs closed-loop raster scans at 2 % of the first resonance
(true positions, ``--lines`` lines): Y line RMS (Table 1's figure), Y deviation from the
reference (whole-line offsets included) and X tracking RMS, with the closed loop's noise floor
(``_anystage_eval``: the Y line RMS that the sensor noise alone causes in that closed-loop scan).
A summary per route against the targets of issue 11: 100 % designed and verified; GM >= 6 dB and
PM >= 40 deg on the true stage; median |S| bandwidth >= 12 % of f1 and none under 8 %; in 100 %
the closed loop beats open loop on Y vs reference, and on Y line RMS wherever the open loop is
above the closed loop's noise floor (the exempted stages are listed). The measured routes are
printed side by side with the exact-model route (ratio of median bandwidths), and the model
route with the paper's weights (the old method; ``--no-paper`` skips it).

Run: ``PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_anystage.py --jobs 2
--json /tmp/anystage/final.json`` (about 40 s of CPU a stage for the three routes);
``--n 4 --routes model --no-scan`` for a quick look. Scratch runs go to ``--work`` (default
/tmp/anystage/work).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")    # before numpy: one thread a process (2 shared cores)

import argparse  # noqa: E402
import concurrent.futures as cf  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _anystage_eval as ev  # noqa: E402

from nanoscan.design import design_stage  # noqa: E402
from nanoscan.formats import AXES, jsonable  # noqa: E402
from nanoscan.stage.family import random_stage  # noqa: E402

#: Targets of issue 11 item 7.
GM_DB, PM_DEG, BW_MEDIAN, BW_MIN = 6.0, 40.0, 0.12, 0.08


def _paper_row(stage) -> dict:
    """Return the paper weights' design on the exact model (the old method): ``ok``, bw/f1 per axis."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = design_stage(stage, weights="paper")
    except Exception as exc:  # the old method fails on many stages: recorded, not raised
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}"[:160]}
    return {"ok": True, **{ax: (res.axes[ax]["loops"]["true stage"]["s_bandwidth_hz"] or 0.0)
                           / ev.first_mode_hz(stage, ax) for ax in AXES}}


def stage_row(seed: int, opts: dict) -> dict:
    """Return the row of stage ``seed``: every route run and evaluated on the true stage."""
    stage = random_stage(seed)
    row = {"seed": seed, "fs_hz": float(stage.fs_hz), "f1_hz": {ax: ev.first_mode_hz(stage, ax) for ax in AXES},
           "delay_s": {ax: float(stage.axes[ax].sensor.delay_s) for ax in AXES}, "routes": {}}
    true2 = stage.linear()
    ol = ev.open_loop_scan(stage, lines=opts["lines"], seed=seed) if opts["scan"] else None
    for route in opts["routes"]:
        r = ev.run_route(route, stage, Path(opts["work"]) / f"s{seed}" / route, seed=seed, fast=opts["fast"],
                         frf_seed=seed + opts["frf_seed_offset"])
        if r["ok"]:
            try:
                r["eval"] = ev.evaluate(stage, r["controller_json"], lines=opts["lines"], seed=seed,
                                        scans=opts["scan"], true2=true2, open_loop=ol)
            except Exception as exc:  # an evaluation that cannot be done is the route's failure
                r.update(ok=False, error=f"evaluation: {type(exc).__name__}: {exc}"[:300])
        if not opts["keep_metrics"]:
            r.pop("metrics", None)
        row["routes"][route] = r
    if "model" in opts["routes"] and opts["paper"]:
        row["paper"] = _paper_row(stage)
    st, fr = row["routes"].get("stage"), row["routes"].get("frf")
    if st and fr and st["ok"] and fr["ok"]:
        row["frf_same_controller_as_stage"] = _same_controller(st["controller_json"], fr["controller_json"])
    return row


def _same_controller(a, b) -> bool:
    """Return whether the controller files ``a`` and ``b`` hold the same x and y controllers."""
    da, db = (json.loads(Path(p).read_text(encoding="utf-8")) for p in (a, b))
    return all(da.get(k) == db.get(k) for k in ("x", "y", "xy"))


# -- verdicts ---------------------------------------------------------------------------------

def failures(r: dict) -> list:
    """Return what keeps route result ``r`` from the issue's targets (empty: all met), one short phrase each."""
    if not r["ok"]:
        return [f"not designed: {r['error']}"]
    lp = r["eval"]["loops"]
    out = []
    if not lp["verified"]:
        bad = [f"{ax} norm {lp[ax]['achieved_norm']}/{lp[ax]['gamma']}" for ax in AXES if not lp[ax]["norm_ok"]]
        bad += [f"{ax} loop unstable" for ax in AXES if not lp[ax]["stable"]]
        bad += ["2x2 loop unstable"] if not lp["mimo"]["stable"] else []
        out.append("not verified: " + ", ".join(bad))
    for ax in AXES:
        a = lp[ax]
        why = f" (binding {a['binding']})" if a.get("binding") else ""
        if min(a["gm_db"], a["gm_lat_db"]) < GM_DB:
            out.append(f"GM {ax} {min(a['gm_db'], a['gm_lat_db']):.1f} dB{why}")
        if min(a["pm_deg"], a["pm_lat_deg"]) < PM_DEG:
            out.append(f"PM {ax} {min(a['pm_deg'], a['pm_lat_deg']):.1f} deg{why}")
        if a["bw_over_f1"] < BW_MIN:
            au = a.get("auto") or {}
            how = (f"; design's f1 {au['first_resonance_hz']:.0f} Hz, W_p crossover {100 * au['fraction_of_f1']:.1f} % "
                   f"of it" if au.get("first_resonance_hz") and au.get("fraction_of_f1") else "")
            out.append(f"bw {ax} {100 * a['bw_over_f1']:.1f} % of f1 {a['f1_hz']:.0f} Hz{why}{how}")
    v, sc = r["eval"]["verdict"], r["eval"]["scans"]
    if v is not None:
        if not v["y_ref_win"]:
            out.append(f"Y vs ref CL {sc['closed']['y_ref_rms_nm']:.1f} >= OL {sc['open']['y_ref_rms_nm']:.1f} nm")
        if v["y_line_win"] is False:
            out.append(f"Y line CL {sc['closed']['y_line_rms_nm']:.2f} >= OL {sc['open']['y_line_rms_nm']:.2f} nm "
                       f"(floor {sc['floor_nm']:.2f})")
    return out


# -- printing ---------------------------------------------------------------------------------

HEADER = (f"{'seed':>4} {'fs':>5} {'f1 x/y [Hz]':>11} {'route':>5} | ver {'GM':>5} {'PM':>5} {'GMlat':>5} {'PMlat':>5} "
          f"{'bw/f1 x  y %':>11} | {'Yline OL':>8} {'CL':>6} {'floor':>5} | {'Yref OL':>7} {'CL':>6} | "
          f"{'X OL':>5} {'CL':>5} | scan | {'t [s]':>5}")


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None or not np.isfinite(v) else format(v, spec)


def format_row(row: dict, route: str) -> str:
    """Return the printed line of ``row``'s ``route``."""
    f1 = "/".join(f"{row['f1_hz'][ax]:.0f}" for ax in AXES)
    head = f"{row['seed']:4d} {row['fs_hz'] / 1e3:5.1f} {f1:>11} {route:>5} |"
    r = row["routes"][route]
    if not r["ok"]:
        return f"{head} FAILED ({r['time_s']:.1f} s): {r['error']}"
    lp = r["eval"]["loops"]
    bw = " ".join(f"{100 * lp[ax]['bw_over_f1']:5.1f}" for ax in AXES)
    line = (f"{head} {'yes' if lp['verified'] else ' NO'} {ev.worst(lp, 'gm_db'):5.1f} {ev.worst(lp, 'pm_deg'):5.1f} "
            f"{ev.worst(lp, 'gm_lat_db'):5.1f} {ev.worst(lp, 'pm_lat_deg'):5.1f} {bw} |")
    sc, v = r["eval"]["scans"], r["eval"]["verdict"]
    if sc:
        o, c = sc["open"], sc["closed"]
        tag = "ok" if v["ok"] else "FAIL"
        tag += "*" if v["exempt"] else ""
        line += (f" {o['y_line_rms_nm']:8.2f} {c['y_line_rms_nm']:6.2f} {sc['floor_nm']:5.2f} | {o['y_ref_rms_nm']:7.1f}"
                 f" {c['y_ref_rms_nm']:6.1f} | {o['x_rms_nm']:5.0f} {c['x_rms_nm']:5.0f} | {tag:4s} |")
    else:
        line += " (no scans) |"
    return line + f" {r['time_s']:5.1f}" + (f"  [{'; '.join(failures(r))}]" if failures(r) else "")


def route_summary(rows: list, route: str) -> dict:
    """Return the figures of ``route`` over ``rows`` against the issue's targets."""
    rs = [(row["seed"], row["routes"][route]) for row in rows if route in row["routes"]]
    n = len(rs)
    ok = [(s, r) for s, r in rs if r["ok"]]
    lps = [r["eval"]["loops"] for _, r in ok]
    bw = np.array([lp[ax]["bw_over_f1"] for lp in lps for ax in AXES])
    gm = [min(ev.worst(lp, "gm_db"), ev.worst(lp, "gm_lat_db")) for lp in lps]
    pm = [min(ev.worst(lp, "pm_deg"), ev.worst(lp, "pm_lat_deg")) for lp in lps]
    out = {"route": route, "n": n, "designed": len(ok), "verified": sum(lp["verified"] for lp in lps),
           "gm_ok": sum(g >= GM_DB for g in gm), "pm_ok": sum(p >= PM_DEG for p in pm),
           "worst_gm_db": min(gm, default=None), "worst_pm_deg": min(pm, default=None),
           "bw_median": float(np.median(bw)) if bw.size else None, "bw_min": float(bw.min()) if bw.size else None,
           "axes_under_8": int(np.sum(bw < BW_MIN)), "axes": int(bw.size),
           "time_median_s": float(np.median([r["time_s"] for _, r in rs])) if rs else None,
           "time_max_s": max((r["time_s"] for _, r in rs), default=None),
           "eval_median_s": float(np.median([r["eval"]["eval_time_s"] for _, r in ok])) if ok else None,
           "failing": {s: failures(r) for s, r in rs if failures(r)}}
    vs = [(s, r["eval"]["verdict"], r["eval"]["scans"]) for s, r in ok if r["eval"]["verdict"]]
    if vs:
        out["scan"] = {"n": len(vs), "y_ref_win": sum(v["y_ref_win"] for _, v, _ in vs),
                       "y_line_win": sum(bool(v["y_line_win"]) for _, v, _ in vs),
                       "y_line_judged": sum(v["y_line_win"] is not None for _, v, _ in vs),
                       "exempt": {s: (sc["open"]["y_line_rms_nm"], sc["floor_nm"]) for s, v, sc in vs if v["exempt"]},
                       "ok": sum(v["ok"] for _, v, _ in vs), "x_win": sum(v["x_win"] for _, v, _ in vs),
                       "y_ref_ratio_median": float(np.median([sc["closed"]["y_ref_rms_nm"] / sc["open"]["y_ref_rms_nm"]
                                                              for _, _, sc in vs]))}
    return out


def print_summary(s: dict, ref: dict | None) -> None:
    """Print ``route_summary``'s figures (``ref``: the model route's, for the bandwidth ratio)."""
    n = s["n"]
    print(f"\n{s['route']} route ({n} stages; issue 11 targets in brackets)")
    print(f"  designed {s['designed']}/{n}, verified {s['verified']}/{n}   [100 %]")
    if s["designed"]:
        print(f"  GM >= 6 dB {s['gm_ok']}/{n}, PM >= 40 deg {s['pm_ok']}/{n}   [100 %]   (worst of SISO and "
              f"loop-at-a-time, worst axis: GM {s['worst_gm_db']:.1f} dB, PM {s['worst_pm_deg']:.1f} deg)")
        ratio = (f"; {s['route']}/model median ratio {s['bw_median'] / ref['bw_median']:.2f}"
                 if ref and ref.get("bw_median") and ref is not s else "")
        print(f"  |S| bandwidth / f1: median {100 * s['bw_median']:.1f} % [>= 12 %], min {100 * s['bw_min']:.1f} % "
              f"[>= 8 %], axes under 8 %: {s['axes_under_8']}/{s['axes']}{ratio}")
    sc = s.get("scan")
    if sc:
        ex = ", ".join(f"{k} (OL {o:.2f} <= floor {f:.2f} nm)" for k, (o, f) in sc["exempt"].items()) or "none"
        print(f"  scans at 2 % of f1: CL better on Y vs reference {sc['y_ref_win']}/{sc['n']} (median CL/OL "
              f"{sc['y_ref_ratio_median']:.3f}); on Y line RMS {sc['y_line_win']}/{sc['y_line_judged']} judged")
        print(f"    exempted from the Y line comparison (OL at or below the CL noise floor): {len(sc['exempt'])}: {ex}")
        print(f"    scan criterion met {sc['ok']}/{n} [100 %]; X RMS CL better {sc['x_win']}/{sc['n']} (not a target)")
    print(f"  time per stage: route median {s['time_median_s']:.1f} s, max {s['time_max_s']:.1f} s"
          + (f"; evaluation median {s['eval_median_s']:.1f} s" if s["eval_median_s"] is not None else ""))
    print(f"  stages missing a target: {len(s['failing'])}/{n}")
    for seed, why in s["failing"].items():
        print(f"    {seed:4d}: {'; '.join(why)}")


def print_paper(rows: list, model: dict | None) -> None:
    """Print the paper weights' (old method) designs on the exact model beside the auto ones."""
    pr = [row["paper"] for row in rows if row.get("paper")]
    if not pr:
        return
    ok = [p for p in pr if p["ok"]]
    bw = np.array([p[ax] for p in ok for ax in AXES])
    line = f"\npaper weights on the exact model (the old method): designed {len(ok)}/{len(pr)}"
    if bw.size:
        line += f", median |S| bandwidth / f1 {100 * np.median(bw):.1f} %, min {100 * bw.min():.1f} %"
        if model and model.get("bw_median"):
            line += f" (auto / paper median ratio {model['bw_median'] / np.median(bw):.2f})"
    print(line)


def _args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40, help="number of stages (default 40)")
    ap.add_argument("--seed", type=int, default=0, help="first family seed (default 0)")
    ap.add_argument("--routes", default="model,stage,frf", help="comma-separated subset of model,stage,frf")
    ap.add_argument("--lines", type=int, default=256, help="raster lines of the scans (default 256, the pipeline's)")
    ap.add_argument("--fast", action="store_true", help="the pipeline's --fast (4 s FRF record instead of 20 s)")
    ap.add_argument("--frf-seed-offset", type=int, default=ev.FRF_SEED_OFFSET,
                    help="the frf route measures its FRF with seed + this (0: the stage route's very FRF)")
    ap.add_argument("--no-scan", action="store_true", help="loop figures only")
    ap.add_argument("--no-paper", action="store_true", help="skip the paper weights' design (old method)")
    ap.add_argument("--jobs", type=int, default=1, help="stages run in this many processes (default 1)")
    ap.add_argument("--work", default="/tmp/anystage/work", help="scratch directory of the runs")
    ap.add_argument("--keep-metrics", action="store_true", help="keep each pipeline's metrics.json in --json")
    ap.add_argument("--json", default=None, help="write rows and summaries to this file")
    args = ap.parse_args(argv)
    routes = tuple(r.strip() for r in args.routes.split(",") if r.strip())
    bad = [r for r in routes if r not in ev.ROUTES]
    if bad or not routes:
        ap.error(f"--routes must list some of {', '.join(ev.ROUTES)}; got {args.routes!r}")
    if args.n < 1 or args.jobs < 1 or args.lines < 2:
        ap.error(f"--n and --jobs must be >= 1 and --lines >= 2; got {args.n}, {args.jobs}, {args.lines}")
    return args, routes


def run(argv=None) -> dict:
    """Run the bench (``main``'s work); return ``{"rows", "summary", "settings"}``."""
    args, routes = _args(argv)
    opts = {"routes": routes, "lines": args.lines, "fast": args.fast, "scan": not args.no_scan,
            "paper": not args.no_paper, "work": args.work,
            "frf_seed_offset": args.frf_seed_offset, "keep_metrics": args.keep_metrics}
    seeds = [args.seed + i for i in range(args.n)]
    print(HEADER, flush=True)
    t0 = time.perf_counter()
    rows = []
    with cf.ProcessPoolExecutor(args.jobs) if args.jobs > 1 else _Serial() as pool:
        for row in pool.map(stage_row, seeds, [opts] * len(seeds)):
            rows.append(row)
            for route in routes:
                print(format_row(row, route), flush=True)
    summary = {route: route_summary(rows, route) for route in routes}
    for route in routes:
        print_summary(summary[route], summary.get("model"))
    if "model" in routes and opts["paper"]:
        print_paper(rows, summary.get("model"))
    same = [row["frf_same_controller_as_stage"] for row in rows if "frf_same_controller_as_stage" in row]
    if same:
        print(f"\nfrf route's controller identical to the stage route's: {sum(same)}/{len(same)} stages "
              f"(--frf-seed-offset {args.frf_seed_offset})")
    print(f"\nwall time {time.perf_counter() - t0:.0f} s for {len(rows)} stages, {args.jobs} process(es)"
          f"{', --fast' if args.fast else ''}")
    out = {"settings": {k: v for k, v in vars(args).items()}, "rows": rows, "summary": summary}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(jsonable(out), fh, indent=1)
    return out


class _Serial:
    """``map`` in this process (``--jobs 1``), with the executor's context-manager protocol."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    @staticmethod
    def map(fn, *its):
        return map(fn, *its)


def main(argv=None) -> int:
    """Run the bench; return 0."""
    run(argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
