"""``--weights auto`` on many random stages, side by side with ``--weights paper`` (issue 11).

Draws ``--n`` stages (default 40) from ``nanoscan.stage.family`` (seeds ``--seed`` ...), designs
both axes through the stage route (``design_stage(stage, weights="auto")``: the exact linear
model of the stage, each channel reduced by balanced truncation) and, as the old method, with
the paper's weights. Per stage: design success, verified (achieved norm within 1 % of gamma and
the 2x2 digital loop with the delay stable on the true stage), gain and phase margins on the
true stage (worst axis), the |S| bandwidth of each axis over its first mode, and the Y line RMS
and X tracking RMS of open- and closed-loop raster scans at 2 % of the first resonance
(``nanoscan.scan.run_scan``, true positions, ``--lines`` lines). Then a summary against the
targets of issue 11: 100 % designed and verified, GM >= 6 dB and PM >= 40 deg on the true stage,
median |S| bandwidth >= 12 % of f1 and none under 8 %.

Run: ``PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_anystage.py``
(``--n 8 --no-scan`` for a quick look; ``--json FILE`` writes the rows).
"""
from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np

from nanoscan.design import design_stage
from nanoscan.errors import DesignError
from nanoscan.formats import AXES, jsonable
from nanoscan.scan.run import run_scan, stage_scan_range_limit
from nanoscan.stage.family import random_stage


def _first_mode_hz(stage, ax):
    modes = stage.modes_of(ax)
    return float(min(m.freq_hz for m in modes)) if modes else float("nan")


def _design_row(stage, weights):
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            res = design_stage(stage, weights=weights)
    except (DesignError, ValueError) as exc:
        return {"ok": False, "error": str(exc)[:160], "time_s": time.perf_counter() - t0}, None
    row = {"ok": True, "time_s": time.perf_counter() - t0, "warnings": list(res.warnings)}
    verified = bool(res.mimo_loops["true stage"]["stable"])
    for ax in AXES:
        rec = res.axes[ax]
        loop = rec["loops"]["true stage"]
        f1 = _first_mode_hz(stage, ax)
        verified &= abs(rec["achieved_norm"] / rec["gamma"] - 1) <= 0.01 and bool(loop["stable"])
        row[ax] = {"gamma": rec["gamma"], "gm_db": loop["gain_margin_db"], "pm_deg": loop["phase_margin_deg"],
                   "s_bw_hz": loop["s_bandwidth_hz"], "f1_hz": f1,
                   "bw_over_f1": (loop["s_bandwidth_hz"] or 0.0) / f1,
                   "controller_stable": rec["controller_stable"],
                   "binding": (rec.get("weights_auto") or {}).get("binding")}
    row["verified"] = verified
    return row, res


def _scans(stage, ctrl, lines):
    f1 = min(_first_mode_hz(stage, ax) for ax in AXES)
    rate = 0.02 * f1
    rng_m = min(10e-6, 0.8 * stage_scan_range_limit(stage))
    out = {"rate_hz": rate, "range_m": rng_m}
    for name, c in (("open", None), ("closed", ctrl)):
        m = run_scan(stage, c, rate_hz=rate, lines=lines, range_m=rng_m, seed=0).metrics
        out[name] = {"y_line_rms_nm": m.y_line_rms_true * 1e9, "y_ref_rms_nm": m.y_ref_rms_true * 1e9,
                     "x_rms_nm": m.x_rms_true * 1e9}
    return out


def _fmt(v, spec):
    return "  n/a" if v is None or not np.isfinite(v) else format(v, spec)


def _print_row(seed, stage, auto, paper, scans):
    f1 = "/".join(f"{_first_mode_hz(stage, ax):.0f}" for ax in AXES)
    head = f"{seed:4d} {stage.fs / 1e3:5.1f} {f1:>11} |"
    if not auto["ok"]:
        print(f"{head} auto FAILED: {auto['error']}")
        return
    gm = min(auto[ax]["gm_db"] for ax in AXES)
    pm = min(auto[ax]["pm_deg"] for ax in AXES)
    bw = " ".join(f"{100 * auto[ax]['bw_over_f1']:5.1f}" for ax in AXES)
    pbw = (" ".join(f"{100 * paper[ax]['bw_over_f1']:5.1f}" for ax in AXES) if paper and paper["ok"]
           else "  fails    ")
    sc = ""
    if scans:
        o, c = scans["open"], scans["closed"]
        sc = (f" | {o['y_line_rms_nm']:7.1f} {c['y_line_rms_nm']:7.1f} {o['y_ref_rms_nm']:8.1f} {c['y_ref_rms_nm']:7.1f}"
              f" {o['x_rms_nm']:7.0f} {c['x_rms_nm']:7.0f}")
    print(f"{head} {'yes' if auto['verified'] else ' NO'} {gm:5.1f} {pm:5.1f} {bw} | {pbw} | {auto['time_s']:5.1f}{sc}")


def _summary(rows):
    n = len(rows)
    ok = [r for r in rows if r["auto"]["ok"]]
    ver = [r for r in ok if r["auto"]["verified"]]
    gm = [min(r["auto"][ax]["gm_db"] for ax in AXES) for r in ok]
    pm = [min(r["auto"][ax]["pm_deg"] for ax in AXES) for r in ok]
    bw = np.array([r["auto"][ax]["bw_over_f1"] for r in ok for ax in AXES])
    paper_ok = [r for r in rows if r["paper"] and r["paper"]["ok"]]
    pbw = np.array([r["paper"][ax]["bw_over_f1"] for r in paper_ok for ax in AXES])
    print("\nsummary (auto weights; targets of issue 11 in brackets)")
    print(f"  designed            {len(ok)}/{n}   verified {len(ver)}/{n}   [100 %]")
    print(f"  GM >= 6 dB          {sum(g >= 6.0 for g in gm)}/{len(ok)}   PM >= 40 deg {sum(p >= 40.0 for p in pm)}/{len(ok)}"
          f"   [100 %]   (worst GM {min(gm):.1f} dB, worst PM {min(pm):.1f} deg)" if ok else "")
    if bw.size:
        print(f"  |S| bandwidth / f1  median {100 * np.median(bw):.1f} %  [>= 12 %], min {100 * bw.min():.1f} %  [>= 8 %],"
              f" axes under 8 %: {int(np.sum(bw < 0.08))}/{bw.size}")
    stable_k = sum(all(r["auto"][ax]["controller_stable"] for ax in AXES) for r in ok)
    print(f"  controllers stable  {stable_k}/{len(ok)}")
    print(f"  paper weights       designed {len(paper_ok)}/{n}" + (
        f", median |S| bandwidth / f1 {100 * np.median(pbw):.1f} %  (auto / paper median ratio "
        f"{np.median(bw) / np.median(pbw):.2f})" if pbw.size and bw.size else ""))
    sc = [r["scans"] for r in ok if r.get("scans")]
    if sc:
        yl = sum(s["closed"]["y_line_rms_nm"] < s["open"]["y_line_rms_nm"] for s in sc)
        yr = sum(s["closed"]["y_ref_rms_nm"] < s["open"]["y_ref_rms_nm"] for s in sc)
        xr = sum(s["closed"]["x_rms_nm"] < s["open"]["x_rms_nm"] for s in sc)
        ratio = np.median([s["closed"]["y_ref_rms_nm"] / s["open"]["y_ref_rms_nm"] for s in sc])
        print(f"  scans at 2 % of f1  closed better than open: Y line RMS {yl}/{len(sc)}, Y vs reference {yr}/{len(sc)} "
              f"(median closed/open {ratio:.3f}), X RMS {xr}/{len(sc)}")
    t = [r["auto"]["time_s"] for r in rows]
    print(f"  design time         median {np.median(t):.1f} s, max {max(t):.1f} s per stage (both axes)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lines", type=int, default=16)
    ap.add_argument("--no-scan", action="store_true")
    ap.add_argument("--no-paper", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    print(f"{'seed':>4} {'fs':>5} {'f1 x/y [Hz]':>11} | ver {'GM':>5} {'PM':>5} {'bw/f1 x  y %':>11} | "
          f"{'paper bw/f1':>11} | {'t [s]':>5} | {'Y open':>7} {'closed':>7} {'Yref op':>8} {'closed':>7} "
          f"{'X open':>7} {'closed':>7}  [nm]")
    rows = []
    for i in range(args.n):
        seed = args.seed + i
        stage = random_stage(seed)
        auto, res = _design_row(stage, "auto")
        paper = None if args.no_paper else _design_row(stage, "paper")[0]
        scans = _scans(stage, res.controller, args.lines) if (res is not None and not args.no_scan) else None
        rows.append({"seed": seed, "auto": auto, "paper": paper, "scans": scans})
        _print_row(seed, stage, auto, paper, scans)
    _summary(rows)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(jsonable(rows), fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
