"""``nanoscan reproduce`` (the paper end to end) and ``nanoscan pipeline`` (any stage, or a measured FRF).

The pipelines are imported inside the commands (as in every ``cli`` module) so that
``nanoscan --help`` does not load the numerical stack.
"""
from __future__ import annotations

import argparse

from nanoscan.errors import ConfigError

#: ``pipeline --tolerance``'s default (``nanoscan.experiments.tolerance.DEFAULT_TOLERANCE``, which a test
#: keeps equal: the CLI's parser must not import the numerical stack)
DEFAULT_TOLERANCE = "f1=-15%:+15%,gain=-10%:+10%"

# The commands' modules are imported lazily, inside each command: `nanoscan --help` must not load
# numpy, scipy, python-control and matplotlib.


#: Seeds every random source accepts (numpy's SeedSequence, the C core's splitmix64 state).
SEED_MAX = 2**63 - 1


def _check_run_args(args, inputs) -> None:
    """Refuse, before any work, a seed out of range and an --out that holds an input (one line each)."""
    from nanoscan.formats import check_outputs

    if not 0 <= args.seed <= SEED_MAX:
        raise ConfigError(f"--seed must be an integer in [0, 2**63 - 1]; got {args.seed}")
    check_outputs((), inputs=[p for p in inputs if p], dirs={"--out": args.out})


def _reproduce(args) -> int:
    from nanoscan.experiments.reproduce import reproduce

    _check_run_args(args, [])
    if args.stage is not None and args.stage != "yong2009":
        raise ConfigError(f"reproduce runs the paper on its stage yong2009 only; got --stage {args.stage}. "
                          f"For another stage: nanoscan pipeline {args.stage} --weights paper --rates 40,60,100 --out DIR")
    m = reproduce(args.out, fast=args.fast, seed=args.seed)
    t = m.get("table1", {})
    if t:
        print("Table 1 (RMS error, nm)   " + "  ".join(f"{r:>14}" for r in ("40 Hz", "60 Hz", "100 Hz")))
        for loop in ("open_loop", "closed_loop"):
            ours = t[f"{loop}_nm"]
            ref = t["paper"][f"{loop}_nm"]
            print(f"  {loop.replace('_', ' '):<22} " + "  ".join(f"{ours[k]:6.1f} ({ref[k]:4.1f})" for k in ("40", "60", "100")))
        print("  (ours, with the paper's value in brackets)")
    print(f"report: {args.out}/report.html   metrics: {args.out}/metrics.json   runtime {m['runtime_s']:.1f} s")
    return 0


def _pipeline(args) -> int:
    from nanoscan.experiments.pipeline import pipeline

    if (args.stage is None) == (args.frf is None):
        raise ConfigError("pipeline needs exactly one of STAGE (a preset or a stage TOML) and --frf FRF.csv")
    _check_run_args(args, [args.stage, args.frf, args.settings])
    from nanoscan.experiments.tolerance import parse_tolerance

    parse_tolerance(args.tolerance)             # a bad --tolerance before any work (exit 2)
    m = pipeline(args.out, stage=args.stage, frf=args.frf, settings=args.settings, weights=args.weights,
                 rates=args.rates, seed=args.seed, fast=args.fast, range_m=args.range, tolerance=args.tolerance)
    print(f"stage first resonance {m['stage']['first_resonance_hz']:.1f} Hz; design "
          + ", ".join(f"{ax}: gamma {m['design'][ax]['gamma']:.3f}, GM {_f(m['design'][ax]['gain_margin_db'])} dB, "
                      f"PM {_f(m['design'][ax]['phase_margin_deg'])} deg, |S| bandwidth "
                      f"{_f(m['design'][ax]['s_bandwidth_hz'])} Hz" for ax in ("x", "y")))
    tol = m["design"]["x"]["tolerance"]
    cost = ", ".join(f"{ax} {m['design'][ax]['tolerance']['bandwidth_cost_percent']:.0f} %" for ax in ("x", "y")
                     if m["design"][ax]["tolerance"]["bandwidth_cost_percent"] is not None)
    print(f"tolerance {tol['spec']}: {m['robust']['keeps']}" + (f"; |S| bandwidth cost {cost}" if tol["box"] else ""))
    print("Y line RMS, sensor [nm]   " + "  ".join(f"{r:>10} Hz" for r in m["scans"]))
    for loop in ("open_loop", "closed_loop"):
        print(f"  {loop.replace('_', ' '):<22}  " + "  ".join(f"{m['scans'][r][loop]['y_line_rms_measured_nm']:13.2f}"
                                                           for r in m["scans"]))
    print(f"noise: {m['noise']['supported_lines']} lines; report: {args.out}/report.html   metrics: "
          f"{args.out}/metrics.json   runtime {m['runtime_s']:.1f} s")
    return 0


def _f(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def register(sub) -> None:
    """Add ``reproduce`` and ``pipeline`` to the CLI."""
    p = sub.add_parser("reproduce", help="run the paper's pipeline on yong2009 and write an HTML report",
                       description="Measure the FRF, identify, reduce, design with the paper's weights, scan at "
                                   "40/60/100 Hz open and closed loop, analyse noise; write report.html and metrics.json.")
    p.add_argument("--out", default="out/paper", help="output directory (default out/paper)")
    p.add_argument("--fast", action="store_true", help="shorter FRF and noise records (<= 15 s); the scans keep their 256 lines")
    p.add_argument("--seed", type=int, default=0, help="seed of every random source (default 0)")
    p.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="no progress display (the steps, on stderr when it is a terminal)")
    p.add_argument("--stage", default=None, help=argparse.SUPPRESS)     # only points to `pipeline`
    p.set_defaults(func=_reproduce)
    q = sub.add_parser("pipeline", help="the whole pipeline on your stage or measured FRF: design, scans, noise, report",
                       description="measure (for a stage) -> identify -> reduce -> design -> verify -> open- and "
                                   "closed-loop scans -> noise -> report.html and metrics.json (docs/pipeline.md).")
    q.add_argument("stage", nargs="?", metavar="STAGE", help="stage preset name or stage TOML file")
    q.add_argument("--frf", metavar="FRF.csv", help="a measured 2x2 FRF instead of a stage (docs/frf-format.md)")
    q.add_argument("--settings", metavar="S.toml",
                   help="converter, sensor and actuator settings of the stage rebuilt from --frf (docs/stage-format.md)")
    q.add_argument("--weights", choices=("auto", "paper"), default="auto", help="design weights (default auto)")
    q.add_argument("--rates", default="1%,2%,4%",
                   help="scan rates in Hz or as %% of the first resonance, comma-separated (default 1%%,2%%,4%%)")
    q.add_argument("--range", type=float, default=None, metavar="M",
                   help="scan range in metres (default: the paper's 10e-6 where the travel allows it, else 80 %% of "
                        "the largest centred raster); checked against the travel before any work")
    q.add_argument("--tolerance", default=DEFAULT_TOLERANCE, metavar="BOX",
                   help=f"the drift from the model the design must tolerate, NAME=LOW%%:HIGH%% items (names of "
                        f"design --robust: f1, gain, gain_x, gain_y, damping) or none for the nominal design "
                        f"(default {DEFAULT_TOLERANCE.replace('%', '%%')}; docs/pipeline.md)")
    q.add_argument("--out", required=True, help="output directory (replaced as a whole; nothing written on failure)")
    q.add_argument("--fast", action="store_true", help="shorter FRF and noise records")
    q.add_argument("--seed", type=int, default=0, help="seed of every random source (default 0)")
    q.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="no progress display (the steps, on stderr when it is a terminal)")
    q.set_defaults(func=_pipeline)
