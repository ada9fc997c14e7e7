"""``nanoscan scan STAGE --controller controller.json|none ...``: simulate a raster scan.

Prints the scan metrics (nm; JSON with ``--json``), saves the time series as NPZ at
``--out`` and, next to it, the XY raster (``<stem>_raster.png``, paper Fig. 8 / 16) and
the time traces (``<stem>_traces.png``, Fig. 7 / 15).
"""
from __future__ import annotations

import json
from pathlib import Path


def load_controller_arg(value: str):
    """Return None for ``none`` (open loop), else the controller loaded from the path ``value``."""
    if value.strip().lower() in ("none", "open", "open-loop"):
        return None
    from nanoscan import controller

    return controller.load(value)


def parse_effects(disabled: list[str] | None):
    """Return the ``effects`` argument for the simulator with the named effects switched off."""
    if not disabled:
        return None
    from nanoscan.sim import EFFECTS

    names = [n.strip() for item in disabled for n in item.split(",") if n.strip()]
    unknown = [n for n in names if n not in EFFECTS]
    if unknown:
        raise ValueError(f"--disable: unknown effect {unknown[0]!r}; allowed: {', '.join(EFFECTS)}")
    return {name: name not in names for name in EFFECTS}


def figure_paths(out: Path) -> tuple[Path, Path]:
    """Return the raster and traces figure paths that go next to the NPZ file ``out``."""
    return out.with_name(out.stem + "_raster.png"), out.with_name(out.stem + "_traces.png")


def _scan(args) -> int:
    from nanoscan.scan.run import run_scan, save_scan
    from nanoscan.stage import load

    stage = load(args.stage)
    ctrl = load_controller_arg(args.controller)
    effects = parse_effects(args.disable)
    res = run_scan(stage, ctrl, rate_hz=args.rate, lines=args.lines, range_m=args.range, seed=args.seed,
                   effects=effects, shape=args.shape, lead_in_s=args.lead_in)
    out = Path(args.out)
    save_scan(res, out)
    figs = []
    if not args.no_plots:
        from nanoscan.scan import plots

        fr, ft = figure_paths(out)
        figs = [str(plots.plot_raster(res, fr)), str(plots.plot_traces(res, ft))]
    m = res.metrics.to_dict_nm()
    doc = {"stage": stage.name, "loop": res.loop, "rate_hz": args.rate, "lines": args.lines, "range_m": args.range,
           "shape": args.shape, "seed": args.seed, "samples": res.raster.n_samples,
           "saturated_samples": [int(v) for v in res.saturated_samples], "metrics_nm": m,
           "out": str(out), "figures": figs}
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    r = res.raster
    print(f"{res.loop}-loop raster on {stage.name}: {r.lines} lines x {r.range_m * 1e6:g} um at {r.rate_hz:g} Hz "
          f"({r.n_samples} samples, lines {r.pitch_m * 1e9:.1f} nm apart, {args.shape})")
    print(f"  window: X reference in the central {r.central_fraction * 100:g} % ({m['samples_used']} samples)")
    print(f"  {'[nm]':28s} {'sensor':>9s} {'true':>9s}")
    rows = [("Y line RMS (Table 1)", "y_line_rms"), ("Y line peak", "y_peak"),
            ("Y vs reference RMS", "y_ref_rms"), ("Y vs reference peak", "y_ref_peak"),
            ("X tracking RMS", "x_rms"), ("X tracking peak", "x_peak")]
    for label, key in rows:
        print(f"  {label:28s} {m[key + '_measured_nm']:9.2f} {m[key + '_true_nm']:9.2f}")
    sat = res.saturated_samples
    if sat.sum():
        print(f"  actuator saturated: {int(sat[0])} samples on X, {int(sat[1])} on Y")
    print(f"  wrote {out}" + (f", {figs[0]}, {figs[1]}" if figs else ""))
    return 0


def register(subparsers) -> None:
    """Add the ``scan`` subcommand."""
    p = subparsers.add_parser("scan", help="simulate a raster scan and print its metrics",
                              description="Simulate a raster scan (triangle on X, staircase on Y) in open or "
                                          "closed loop; print the metrics over the central 90 %% of X.")
    p.add_argument("stage", metavar="STAGE", help="preset name (yong2009) or stage TOML path")
    p.add_argument("--controller", default="none", metavar="FILE|none",
                   help="controller.json (nanoscan.controller/1) or 'none' for open loop (default)")
    p.add_argument("--rate", type=float, default=100.0, help="line (triangle) rate in Hz, up to fs/10 (default 100)")
    p.add_argument("--lines", type=int, default=256, help="number of scan lines (default 256)")
    p.add_argument("--range", type=float, default=10e-6, help="scan range in metres (default 10e-6)")
    p.add_argument("--shape", choices=("triangle", "smoothed"), default="triangle", help="X waveform")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--lead-in", type=float, default=0.05, metavar="S",
                   help="approach from rest to the start corner and hold, in s, before the raster (default 0.05)")
    p.add_argument("--disable", action="append", metavar="EFFECT",
                   help="switch a simulator effect off (repeatable or comma-separated: hysteresis, creep, ...)")
    p.add_argument("--out", default="scan.npz", help="NPZ file of the time series (default scan.npz)")
    p.add_argument("--no-plots", action="store_true", help="do not write the figures")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_scan)
