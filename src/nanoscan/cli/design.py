"""``nanoscan design MODEL.json|STAGE [--weights paper|auto] [--wu VALUE] [--method ...] --out controller.json``."""
from __future__ import annotations

import argparse
import sys
from nanoscan.errors import ArgumentError


#: ``--wu``'s range. Large values within it reach the design, which says why no loop results (e.g.
#: W_u 1e6: no loop bandwidth); above it the synthesis's W_u^2 terms (> 1e18) swamp every other entry
#: of its Riccati equations, and the value is refused as out of range (exit 2).
WU_MAX = 1e9


def _positive(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--wu must be a number in (0, {WU_MAX:g}]; got {text!r}") from None
    return v


def register(subparsers) -> None:
    """Add the ``design`` subcommand."""
    p = subparsers.add_parser(
        "design", help="design and verify the H-infinity (or baseline) controllers of both axes",
        description="Design both axes on the design models of MODEL.json (nanoscan.lti/1 with meta.design_models) "
                    "or of a STAGE (preset name or TOML), verify them (closed-loop norm = gamma, stability with ZOH "
                    "and the computation delay on the design, identified and true models), and write "
                    "nanoscan.controller/1.")
    p.add_argument("source", metavar="MODEL.json|STAGE")
    p.add_argument("--weights", choices=["paper", "auto"], default="paper",
                   help="paper: Eq. (4)-(6) verbatim; auto: band-pass placed on the coupling resonances (Fig. 12) and "
                        "the highest W_p crossover that meets --gm-db, --pm-deg and --s-peak-db")
    p.add_argument("--gm-db", type=float, default=None, help="--weights auto: gain margin target [dB] (default 6)")
    p.add_argument("--pm-deg", type=float, default=None, help="--weights auto: phase margin target [deg] (default 45)")
    p.add_argument("--s-peak-db", type=float, default=None, help="--weights auto: |S| peak target [dB] (default 6)")
    p.add_argument("--wu", type=_positive, default=None,
                   help="constant control-effort weight W_u (> 0); default: chosen by the documented W_u rule")
    p.add_argument("--method", choices=["hinf", "pi", "notch-pi", "hinf-mimo", "dk"], default="hinf",
                   help="dk: D-G-K iteration over the 2x2 loop for the --robust box (docs/robustness.md)")
    p.add_argument("--d-order", type=int, default=None,
                   help="--method dk: order of each D scaling (default 2; at most the grid's limit)")
    p.add_argument("--dk-iterations", type=int, default=None, help="--method dk: K steps at most (default 4)")
    p.add_argument("--stage", default=None, help="true stage (preset or TOML) to verify a MODEL.json design on")
    p.add_argument("--integrator-route", choices=["shift", "disturbance"], default="shift")
    p.add_argument("--discretization", choices=["tustin", "zoh"], default="tustin",
                   help="tustin (pre-warped at the first resonance) or zoh")
    p.add_argument("--order", type=int, default=None, help="reduce each axis controller to this order (hinf)")
    p.add_argument("--frf", default=None, help="measured FRF CSV for --weights auto (default: the model's FRF)")
    p.add_argument("--figures", default=None, metavar="DIR",
                   help="also write design_weights.png, design_controllers.png, design_closed_loop.png (Fig. 12-14)")
    p.add_argument("--robust", default=None, metavar="BOX",
                   help="robust design over a box of stage variations, e.g. f1=0.7:1.3,gain=0.9:1.1 (names: f1, "
                        "damping, gain, gain_x, gain_y, delay; with --method dk also unmodelled=RHO, disk=DB): uncertainty "
                        "weights (or D-K iteration with --method dk), verified stable with a 3 dB disk margin at "
                        "every vertex and by bisection (docs/design.md, docs/robustness.md); needs a STAGE (or --stage)")
    p.add_argument("--out", required=True, help="controller file to write (nanoscan.controller/1 JSON)")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run ``nanoscan design``; return the exit code."""
    # Imported here, not at module level: the CLI registers every subcommand at start-up, and
    # `nanoscan --help` should not pay for python-control and the design package.
    from nanoscan.formats import controller_json as ctl
    from nanoscan.design.auto import MarginTargets
    from nanoscan.design.stage_design import design_stage
    from nanoscan.formats import check_outputs
    from nanoscan.stage import load as load_stage

    if args.wu is not None and not (args.wu > 0 and args.wu <= WU_MAX):
        raise ArgumentError(f"--wu must be a finite number in (0, {WU_MAX:g}]; got {args.wu!r}")
    if args.order is not None and args.order < 1:
        raise ArgumentError(f"--order must be an integer >= 1; got {args.order}")
    # Everything the run will write is checked before the design work (issue 15, item 3).
    check_outputs({"--out": args.out}, inputs=[args.source, args.stage, args.frf],
                  dirs={"--figures": args.figures} if args.figures is not None else ())
    _refuse_ignored_options(args)
    if args.robust is not None:
        return _run_robust(args)
    defaults = MarginTargets()
    targets = MarginTargets(
        gain_margin_db=defaults.gain_margin_db if args.gm_db is None else args.gm_db,
        phase_margin_deg=defaults.phase_margin_deg if args.pm_deg is None else args.pm_deg,
        s_peak_db=defaults.s_peak_db if args.s_peak_db is None else args.s_peak_db)
    stage = load_stage(args.stage) if args.stage else None
    from nanoscan import progress
    from nanoscan.cli.scan import earlier_files, replaced_line

    import warnings

    earlier = earlier_files([args.out])
    # the design's warnings are kept in res.warnings too: each is said once, as one line
    with progress.task(f"design ({args.method}, weights {args.weights})"), \
            warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = design_stage(args.source, weights=args.weights, wu=args.wu, method=args.method, stage=stage,
                           integrator_route=args.integrator_route, controller_order=args.order, frf=args.frf,
                           discretization=args.discretization, margin_targets=targets)
    ctl.save(res.controller, args.out)
    for line in res.summary_lines:
        print(line)
    said = list(res.warnings)
    said += [text for text in (" ".join(str(w.message).split()) for w in caught) if text not in said]
    for w in dict.fromkeys(said):
        print(f"nanoscan design: warning: {w}", file=sys.stderr)
    print(f"wrote {args.out}")
    if earlier:
        print(replaced_line(earlier).strip())
    if args.figures:
        from pathlib import Path

        from nanoscan.design import plots

        d = Path(args.figures)
        for name, fn in (("design_weights.png", plots.plot_weights), ("design_controllers.png", plots.plot_controllers),
                         ("design_closed_loop.png", plots.plot_closed_loop)):
            print(f"wrote {fn(res, d / name)}")
    return 0


#: Options that only one route reads: given where that route does not run, they would be ignored.
_AUTO_ONLY = (("gm_db", "--gm-db"), ("pm_deg", "--pm-deg"), ("s_peak_db", "--s-peak-db"), ("frf", "--frf"))


def _refuse_ignored_options(args) -> None:
    """Refuse an option the chosen route would ignore, naming it (issue 21 item 6): never silent."""
    from nanoscan.errors import ConfigError

    if args.weights != "auto":
        given = [flag for attr, flag in _AUTO_ONLY if getattr(args, attr) is not None]
        if given:
            raise ConfigError(f"{given[0]} applies to --weights auto only; got it with --weights {args.weights}")
    if args.method in ("pi", "notch-pi"):
        for attr, flag in (("wu", "--wu"), ("order", "--order"), ("robust", "--robust")):
            if getattr(args, attr) is not None:
                raise ConfigError(f"{flag} applies to the H-infinity methods only; got it with --method {args.method} "
                                  "(a PI design has no W_u, no order to reduce and no uncertainty weights)")
    if args.method != "dk":
        for attr, flag in (("d_order", "--d-order"), ("dk_iterations", "--dk-iterations")):
            if getattr(args, attr) is not None:
                raise ConfigError(f"{flag} applies to --method dk only; got it with --method {args.method}")
    elif args.robust is None:
        raise ConfigError("--method dk needs --robust BOX (the box the D-K iteration designs for)")
    if args.dk_iterations is not None and not 1 <= args.dk_iterations <= 20:
        raise ConfigError(f"--dk-iterations must be an integer in [1, 20]; got {args.dk_iterations}")
    if args.robust is not None:
        for attr, flag in (("wu", "--wu"), ("order", "--order"), ("figures", "--figures")):
            if getattr(args, attr) is not None:
                raise ConfigError(f"{flag} is not used by --robust (it chooses W_u itself and writes no figures); "
                                  f"drop {flag} or --robust")


def _run_robust(args) -> int:
    """``design --robust BOX``: a controller verified over the box (nanoscan.robust.design)."""
    # imported lazily, as above: the robustness package loads the design and the simulator
    from nanoscan.formats import controller_json as ctl
    from nanoscan.robust.design import parse_box, robust_design, tradeoff_table
    from nanoscan.stage import load as load_stage

    if args.method == "dk":
        return _run_dk(args)
    box = parse_box(args.robust)
    source = args.stage or args.source
    if str(source).endswith(".json"):
        raise ArgumentError("--robust varies the exact stage: give a STAGE (preset or TOML) as the source or --stage")
    stage = load_stage(source)
    print(f"robust design of {stage.name} over " + ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in box.items()),
          file=sys.stderr)
    from nanoscan import progress

    with progress.task(f"robust design of {stage.name}"):
        res = robust_design(stage, box, weights=args.weights, method=args.method,
                            integrator_route=args.integrator_route, discretization=args.discretization)
    ctl.save(res.controller, args.out)
    print(tradeoff_table(res))
    print(f"|S| bandwidth {res.bandwidth_hz:.0f} Hz against {res.nominal_bandwidth_hz:.0f} Hz nominal "
          f"({100 * res.bandwidth_hz / res.nominal_bandwidth_hz:.0f} %); W_u {res.wu:.3g}, design-model damping "
          f"x {res.design_damping_scale:.3g}; {res.time_s:.0f} s")
    print(f"wrote {args.out}")
    return 0


def _robust_stage(args):
    """Return the exact stage ``--robust`` varies (a STAGE source or --stage); a model JSON alone is refused."""
    from nanoscan.stage import load as load_stage

    source = args.stage or args.source
    if str(source).endswith(".json"):
        raise ArgumentError("--robust varies the exact stage: give a STAGE (preset or TOML) as the source or --stage")
    return load_stage(source)


def _run_dk(args) -> int:
    """``design --robust BOX --method dk``: D-G-K iteration over the 2x2 loop (nanoscan.robust.dk)."""
    from nanoscan import progress
    from nanoscan.formats import controller_json as ctl
    from nanoscan.robust.dk import DEFAULT_D_ORDER, check_d_order, dk_design, dk_grid, history_table, parse_dk_box

    box = parse_dk_box(args.robust)
    stage = _robust_stage(args)
    order = check_d_order(DEFAULT_D_ORDER if args.d_order is None else args.d_order, dk_grid(stage, box).size)
    print(f"D-K design of {stage.name} over " + ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in box.items()),
          file=sys.stderr)
    with progress.task(f"D-K design of {stage.name}"):
        res = dk_design(stage, box, weights=args.weights, d_order=order,
                        max_iterations=4 if args.dk_iterations is None else args.dk_iterations)
    ctl.save(res.controller, args.out)
    print(history_table(res))
    mu = (f"mu {res.mu.peak:.3g} over the box ({'stability guaranteed' if res.mu.peak < 1 else 'not a guarantee: >= 1'})"
          if res.mu is not None else "no mu (no f1/gain term)")
    worst = min(v["disk_margin_db"] for v in res.vertices) if res.vertices else float("nan")
    print(f"|S| bandwidth {res.bandwidth_hz:.0f} Hz against {res.nominal_bandwidth_hz:.0f} Hz of the nominal 2x2 "
          f"design ({100 * res.bandwidth_hz / res.nominal_bandwidth_hz:.0f} %); {mu}; worst-vertex disk margin "
          f"{worst:.2f} dB; {res.random_points['n']} interior points (seed {res.random_points['seed']}) stable; "
          f"{res.cpu_s:.0f} s CPU")
    print(f"wrote {args.out}")
    return 0
