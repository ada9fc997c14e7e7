"""``nanoscan check LOG --controller C.json [--json]``: the drift monitor on a closed-loop log.

LOG is the ``.npz`` that ``scan --out`` writes, or a CSV with the columns
``t, r_x, r_y, v_x, v_y, u_x, u_y`` (the reference RT loop's ``--csv``; docs/safety.md). The
command estimates each axis's first resonance, its drift from the design stage, and the margin
left to the controller's f1 stability boundary. Exit 0: every axis keeps ``--min-margin``;
exit 1: an axis is past it, or the log does not resolve it (record it with the dither); exit 2:
bad input (missing columns, too short: the line says how long it must be).
"""
from __future__ import annotations

import json
from pathlib import Path
from nanoscan.errors import ArgumentError, InputNotFoundError

# The commands' modules are imported lazily, inside each command: `nanoscan --help` must not load
# numpy, scipy, python-control and matplotlib.


def register(subparsers) -> None:
    """Add the ``check`` subcommand."""
    p = subparsers.add_parser(
        "check", help="drift monitor: each axis's first resonance from a closed-loop log, against the design",
        description="Estimate each axis's first resonance from a closed-loop log (scan --out .npz, or a CSV "
                    "t,r_x,r_y,v_x,v_y,u_x,u_y as the RT loop's --csv writes), its drift from the design stage and "
                    "the margin left to the controller's f1 stability boundary. Exit 1 past --min-margin.")
    p.add_argument("log", metavar="LOG", help="scan .npz (scan --out) or CSV log")
    p.add_argument("--controller", required=True, help="the controller that ran (nanoscan.controller/1 JSON)")
    p.add_argument("--stage", default=None,
                   help="the design stage (preset or TOML; default: the controller's meta.stage, else yong2009)")
    p.add_argument("--min-margin", type=float, default=None, metavar="PERCENT",
                   help="exit 1 when an axis's margin to the f1 boundary is below this [%% of the design f1] (default 2)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_run)


def _load_log(path: Path, stage):
    from nanoscan.robust import drift

    if not path.exists():
        raise InputNotFoundError(f"LOG: {path} not found")
    if path.suffix.lower() == ".npz":
        from nanoscan.scan.raster_scan import load_scan

        return drift.scan_log(load_scan(path), stage)
    return drift.read_csv_log(path)


def _run(args) -> int:
    from nanoscan.formats import controller_json as ctl
    from nanoscan import stage as st
    from nanoscan.robust import drift

    margin = drift.DEFAULT_MIN_MARGIN_PERCENT if args.min_margin is None else float(args.min_margin)
    if not (0.0 <= margin < 100.0):
        raise ArgumentError(f"--min-margin must be in [0, 100) percent; got {args.min_margin!r}")
    ctrl = ctl.load(args.controller)
    name = args.stage or (getattr(ctrl, "meta", None) or {}).get("stage") or "yong2009"
    stage = st.load(name)
    log = _load_log(Path(args.log), stage)
    rep = drift.drift_report(log, ctrl, stage, min_margin_percent=margin)
    if args.json:
        print(json.dumps(rep.to_dict(), indent=2))
    else:
        _print(rep)
    return 0 if rep.ok else 1


def _print(rep) -> None:
    lo, hi = rep.boundary
    print(f"design stage {rep.stage_name}: the controller keeps f1 within x{lo:.3f}..{hi:.3f}")
    for ax, a in rep.axes.items():
        if not a.resolved:
            why = ("no drive dither on this axis" if a.sigma_percent == float("inf")
                   else f"f1 uncertain by {a.sigma_percent:.2g} %, 1 sigma")
            print(f"{ax}: not resolved by this log ({why}): record it "
                  f"with the drive dither (scan --dither-mv 20 --out LOG.npz, or ns_rt_loop --dither-mv 20 --csv LOG.csv; "
                  f"docs/safety.md)")
            continue
        print(f"{ax}: f1 {a.f1_hz:.1f} Hz (design {a.design_f1_hz:.1f} Hz): drift {a.drift_percent:+.2f} % "
              f"(+-{a.sigma_percent:.2g} %), margin {a.margin_percent:.2f} % to the boundary")
    verdict = "ok" if rep.ok else f"ALERT: margin below {rep.min_margin_percent:g} % (or an axis not resolved)"
    print(f"verdict: {verdict}")
