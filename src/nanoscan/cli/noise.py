"""``nanoscan noise STAGE --controller controller.json``: noise, resolution and supported lines.

The library is imported inside the command (as in every ``cli`` module) so that
``nanoscan --help`` does not load numpy, scipy and python-control.
"""
from __future__ import annotations

import json
from pathlib import Path

from nanoscan.cli.scan import add_allow_unstable
from nanoscan.formats import check_outputs, jsonable

# The commands' modules are imported lazily, inside each command: `nanoscan --help` must not load
# numpy, scipy, python-control and matplotlib.


def _noise(args) -> int:
    from nanoscan.formats import controller_json as controller
    from nanoscan.noise.analysis import noise_analysis
    from nanoscan.stage import load

    check_outputs({"--plot": args.plot}, inputs=[args.controller, args.stage])   # before the work
    stage = load(args.stage)
    ctrl = controller.load(args.controller)
    from nanoscan import progress
    from nanoscan.cli.scan import loop_check, loop_fields

    check = loop_check(args, stage, ctrl)
    with progress.task(f"noise: {args.seconds:g} s records at rest, open and closed loop"):
        res = noise_analysis(stage, ctrl, seconds=args.seconds, seed=args.seed, range_m=args.range, axis=args.axis)
    fig = None
    if args.plot:
        from nanoscan.noise.plots import plot_noise

        fig = str(plot_noise(res, Path(args.plot)))
    doc = res.to_dict_nm()
    doc["stage"] = stage.name
    doc["figure"] = fig
    doc.update(loop_fields(check))
    if args.json:
        # strict JSON: a non-finite figure is null, never the Infinity/NaN that json.dumps allows
        print(json.dumps(jsonable(doc), indent=2, allow_nan=False))
        return 0
    print(f"noise on {stage.name}, axis {res.axis.upper()}, {res.seconds:g} s records at rest (seed {res.seed}):")
    print(f"  open-loop sensor reading      sigma {doc['measured_sigma_nm']:7.3f} nm")
    print(f"  projected closed-loop motion  sigma {doc['projected_sigma_nm']:7.3f} nm  "
          f"(white-noise H2 model: {doc['projected_sigma_white_nm']:.3f} nm)")
    print(f"  simulated closed-loop motion  sigma {doc['true_sigma_nm']:7.3f} nm  "
          f"(its sensor reading: {doc['closed_loop_measured_sigma_nm']:.3f} nm)")
    print(f"  resolution (6 sigma, projected) {doc['resolution_nm']:.2f} nm "
          f"(sensor alone: {doc['measured_resolution_nm']:.2f} nm)")
    print(f"  supported lines over {res.range_m * 1e6:g} um: {res.supported_lines} "
          f"(power of two; {res.supported_lines_exact} exactly; from the {res.line_sigma_basis} sigma, the larger)")
    if fig:
        print(f"  wrote {fig}")
    return 0


def register(subparsers) -> None:
    """Add the ``noise`` subcommand."""
    p = subparsers.add_parser("noise", help="sensor noise, projected closed-loop noise, resolution",
                              description="Record the open-loop sensor noise at rest, project it through the "
                                          "closed loop (paper Sec. 7), report sigma, 6-sigma resolution and the "
                                          "line count it supports; compare with a closed-loop simulation at rest.")
    p.add_argument("stage", metavar="STAGE", help="preset name (yong2009) or stage TOML path")
    p.add_argument("--controller", required=True, metavar="FILE", help="controller.json (nanoscan.controller/1)")
    p.add_argument("--seconds", type=float, default=2.0, help="record length in s (default 2)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--range", type=float, default=10e-6, help="scan range for the line count, m, in (0, 1] (default 10e-6)")
    p.add_argument("--axis", choices=("x", "y"), default="y", help="axis of the headline figures (default y)")
    p.add_argument("--plot", metavar="PNG", help="write the Fig. 17 style figure here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_allow_unstable(p)
    p.set_defaults(func=_noise)
