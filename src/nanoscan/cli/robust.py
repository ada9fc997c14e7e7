"""``nanoscan robust CONTROLLER --stage STAGE [--json]``: disk margins, stability boundaries, mu bound.

Prints the multiloop and loop-at-a-time disk margins at the plant input and output, the classical
loop-at-a-time margins, "stable for f1 x 0.75 .. 1.07" for every parameter (bisection on the
discrete closed loop's eigenvalues), the pair boundaries and the D-G mu upper bound (and, for a
``design --method dk`` controller, the bound over its design box); writes the
stability map (``--map``, default ``robust_map.png``) unless ``--no-plots``.
"""
from __future__ import annotations

import json
from pathlib import Path

from nanoscan.formats import controller_json as controller_file
from nanoscan import progress
from nanoscan.formats import check_outputs, write_json_atomic
from nanoscan.robust.analysis import robustness
from nanoscan.robust.plots import plot_stability_map
from nanoscan.robust.vary import PARAMETERS
from nanoscan.stage import load as load_stage
from nanoscan.errors import ArgumentError


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ArgumentError(f"must be a number in (0, 1); got {text!r}") from None
    if not 0 < v < 1:
        raise ArgumentError(f"must be a number in (0, 1); got {text!r}")
    return v


def _parameters(text: str | None) -> tuple:
    if text is None:
        return tuple(PARAMETERS)
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise ArgumentError(f"--parameters: give at least one of {', '.join(PARAMETERS)}; got {text!r} "
                         "(leave the option out for all of them)")
    bad = [n for n in names if n not in PARAMETERS]
    if bad:
        raise ArgumentError(f"--parameters: unknown parameter {bad[0]!r}; allowed: {', '.join(PARAMETERS)}")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ArgumentError(f"--parameters: {twice[0]} is given twice; give each parameter once")
    return names


def _run(args) -> int:
    if args.rays < 4 or args.rays > 360:
        raise ArgumentError(f"--rays must be an integer in [4, 360]; got {args.rays}")
    for opt, v in (("--mu-f1", args.mu_f1), ("--mu-gain", args.mu_gain)):
        try:
            _fraction(str(v))
        except ValueError as exc:
            raise ArgumentError(f"{opt} {exc}") from None
    params = _parameters(args.parameters)
    outs = {"--map": None if args.no_plots else args.map, "--out": args.out}
    check_outputs(outs, inputs=[args.controller, args.stage])
    stage = load_stage(args.stage)
    ctrl = controller_file.load(args.controller)
    with progress.task(f"robustness of {Path(args.controller).name} on {stage.name}"):
        rep = robustness(stage, ctrl, parameters=params, pairs=not args.no_pairs, rays=args.rays,
                         mu_f1_range=None if args.no_mu else args.mu_f1, mu_gain_range=args.mu_gain)
    doc = rep.to_dict()
    box_mu = None if args.no_mu else _dk_box_mu(stage, ctrl)
    if box_mu is not None:
        doc["dk_box_mu"] = box_mu
    if not args.no_plots:
        doc["figure"] = str(plot_stability_map(rep, Path(args.map)))
    if args.out:
        write_json_atomic(args.out, doc)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print(rep.text())
        if box_mu is not None:
            print(f"  mu upper bound (D-G) over the D-K design box (f1 +-{100 * box_mu['f1_range']:.0f} %, gains "
                  f"+-{100 * box_mu['gain_range']:.0f} %): {box_mu['peak']:.3f} at {box_mu['peak_hz']:.0f} Hz "
                  f"({'guaranteed' if box_mu['peak'] < 1 else 'not guaranteed'} over that box)")
        if doc.get("figure"):
            print(f"  wrote {doc['figure']}")
    return 0


def _dk_box_mu(stage, ctrl):
    """Return the mu bound over the box of a D-K controller (``meta.robust.method == "dk"``) as a dict, else None."""
    rec = (ctrl.meta or {}).get("robust") or {}
    if rec.get("method") != "dk":
        return None
    # imported here: only a D-K controller needs the D-K module (it loads the design package)
    from nanoscan.robust.dk import mu_ranges  # noqa: lazily, as above
    from nanoscan.robust.mu import mu_bound  # noqa: lazily, as above

    rf, rg = mu_ranges({k: tuple(v) for k, v in rec.get("box", {}).items()})
    if not (rf > 0 or rg > 0):
        return None
    mu = mu_bound(stage, ctrl, f1_range=rf, gain_range=rg)
    return {"box": rec["box"], "f1_range": rf, "gain_range": rg, **mu.to_dict()}


def register(subparsers) -> None:
    """Add the ``robust`` subcommand."""
    p = subparsers.add_parser("robust", help="disk margins, stability boundaries and mu bound of a controller",
                              description="Robustness of a controller on a stage: MIMO disk margins, the "
                                          "stability boundary against first-mode frequency, damping, gains and "
                                          "delay (bisection on the discrete loop's eigenvalues), and a mu bound.")
    p.add_argument("controller", metavar="CONTROLLER", help="controller.json (nanoscan.controller/1)")
    p.add_argument("--stage", required=True, metavar="STAGE", help="preset name (yong2009) or stage TOML path")
    p.add_argument("--parameters", metavar="P1,P2,...",
                   help=f"parameters to bound (default all: {', '.join(PARAMETERS)})")
    p.add_argument("--rays", type=int, default=12, help="ray directions per parameter pair (default 12)")
    p.add_argument("--no-pairs", action="store_true", help="skip the pair boundaries")
    p.add_argument("--mu-f1", type=float, default=0.1, help="relative first-mode range of the mu box (default 0.1)")
    p.add_argument("--mu-gain", type=float, default=0.1, help="relative gain range of the mu box (default 0.1)")
    p.add_argument("--no-mu", action="store_true", help="skip the mu bound")
    p.add_argument("--map", default="robust_map.png", help="stability map figure (default robust_map.png)")
    p.add_argument("--no-plots", action="store_true", help="do not write the figure")
    p.add_argument("--out", metavar="FILE", help="also write the JSON record to FILE")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_run)
