"""``nanoscan export-c``: a controller file in, allocation-free C99 out."""
from __future__ import annotations

from pathlib import Path

from nanoscan.formats import check_outputs

# The commands' modules are imported lazily, inside each command: `nanoscan --help` must not load
# numpy, scipy, python-control and matplotlib.


def register(subparsers) -> None:
    """Add the ``export-c`` subcommand."""
    p = subparsers.add_parser(
        "export-c",
        help="generate allocation-free C99 (NAME.h, NAME.c) from a controller file",
        description="Write DIR/NAME.h and DIR/NAME.c: the controller as a modal delta-form state space "
                    "(or second-order sections), with output saturation and integrator anti-windup.",
    )
    p.add_argument("controller", help="controller file (nanoscan.controller/1 JSON)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--prefix", default="ns_ctrl", help="C identifier prefix of every name (default ns_ctrl)")
    prec = p.add_mutually_exclusive_group()
    prec.add_argument("--float32", dest="single", action="store_true", help="float32 arithmetic and API")
    prec.add_argument("--float64", dest="single", action="store_false", help="float64 arithmetic and API (default)")
    p.add_argument("--arith", default=None, choices=["float64", "float32", "q31", "q15"],
                   help="arithmetic: float64 (default), float32, or fixed point q31 / q15 (integers only: "
                        "int32/int64, 16-bit converter codes in and out; bit-exact integer test vectors)")
    p.add_argument("--form", default="ss", choices=["ss", "sos"],
                   help="ss: modal delta-form state space (default); sos: second-order sections, integrator separate")
    p.add_argument("--stage", default="yong2009",
                   help="stage preset or TOML file: sample-rate check and output limits (default yong2009)")
    p.add_argument("--antiwindup-hz", type=float, default=10.0,
                   help="the anti-windup holds the integrators and every real pole below this frequency "
                        "(default 10 Hz: slow lags wind up like integrators within a saturation)")
    p.add_argument("--vectors", nargs="?", type=int, const=20000, default=0, metavar="N",
                   help="also write NAME_vectors.csv: N samples (default 20000) of inputs and expected outputs")
    p.add_argument("--sim-stage", action="store_true",
                   help="also write NAME_stage.h/.c: the simulated stage for the real-time loop's sim backend (csrc/rt)")
    p.set_defaults(func=_run, single=False)


def _run(args) -> int:
    from nanoscan import controller as ctl
    from nanoscan import stage as st
    from nanoscan.export.codegen import check_prefix
    from nanoscan.export.exporter import export_c

    check_prefix(args.prefix)
    arith = _arith(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out must be a directory; got the existing file {out}")
    check_outputs((), dirs={"--out": out})             # writable, before the work
    ctrl = ctl.load(args.controller)
    stage = st.load(args.stage)
    if arith in ("q31", "q15"):
        return _run_fixed(args, ctrl, stage, arith)
    args.single = arith == "float32"
    res = export_c(ctrl, args.out, prefix=args.prefix, single=args.single, form=args.form, stage=stage,
                   antiwindup_hz=args.antiwindup_hz, vectors=args.vectors, sim_stage=args.sim_stage,
                   source_name=Path(args.controller).name)
    kind = "float32" if res.single else "float64"
    print(f"wrote {res.header_path} and {res.source_path} ({kind}, form {res.form}, {res.n_states} states, "
          f"fs {ctrl.fs_hz:g} Hz)")
    print(f"output limits: u_x in [{res.u_min[0]:g}, {res.u_max[0]:g}] V, u_y in [{res.u_min[1]:g}, {res.u_max[1]:g}] V")
    if res.form == "sos":
        sr = res.realization
        err = sr.tf_error32 if res.single else sr.tf_error64
        print(f"sections' response vs the design, 1 Hz .. {0.475 * ctrl.fs_hz / 1e3:g} kHz: max relative deviation "
              f"{err:.2e} ({'float32' if res.single else 'float64'} coefficients)")
        if err > (1e-4 if res.single else 1e-11):
            print("warning: second-order sections lose accuracy on this controller (poles near z = 1); "
                  "--form ss keeps it (see docs/deployment.md)")
    if res.error_bound is not None:
        b = res.error_bound
        print(f"float32 error bound ({b.scenario}): stable modes {max(b.stable_v):.3g} V = {b.stable_relative:.2e} of "
              f"the output range; integrators' open-loop worst case {max(b.integrator_v):.3g} V after {b.seconds:g} s")
    if res.vectors_path is not None:
        check = res.vectors_path.with_name(f"{res.prefix}_check.c")
        print(f"wrote {res.vectors_path} and {check.name} "
              f"(cc -std=c99 {res.prefix}.c {check.name} -lm && ./a.out < {res.vectors_path.name})")
    if res.stage_paths is not None:
        print(f"wrote {res.stage_paths[0]} and {res.stage_paths[1]} (simulated stage {stage.name} for csrc/rt)")
    return 0


def _arith(args) -> str:
    """Return the arithmetic of ``--arith`` / ``--float32`` / ``--float64``; refuse a contradiction."""
    flag = "float32" if args.single else "float64"
    if args.arith is None:
        return flag
    if args.single and args.arith != "float32":
        raise ValueError(f"--arith {args.arith} contradicts --float32; give one of them")
    if args.arith in ("q31", "q15") and args.form != "ss":
        raise ValueError(f"--form must be ss with --arith {args.arith} (the fixed-point realization is the modal "
                         f"delta form); got {args.form}")
    if args.arith in ("q31", "q15") and args.sim_stage:
        raise ValueError(f"--sim-stage needs a float build (the simulated stage is float64 C); got --arith {args.arith}")
    return args.arith


def _run_fixed(args, ctrl, stage, arith: str) -> int:
    """``export-c --arith q31|q15``: the integer controller, its figures and its vectors."""
    from nanoscan.export.qformat import export_fixed_c

    res = export_fixed_c(ctrl, args.out, prefix=args.prefix, arith=arith, stage=stage,
                         antiwindup_hz=args.antiwindup_hz, vectors=args.vectors, source_name=Path(args.controller).name)
    fx, rep = res.fixed, res.report
    print(f"wrote {res.header_path} and {res.source_path} ({arith}: {fx.arith.coef_bits}-bit coefficients, "
          f"{fx.arith.state_bits}-bit states, int64 accumulators; {fx.n} states, fs {ctrl.fs_hz:g} Hz)")
    print(f"codes in and out ({fx.lsb_in_v:.6g} V per code); output limits u_x in [{fx.u_min_code[0]}, "
          f"{fx.u_max_code[0]}], u_y in [{fx.u_min_code[1]}, {fx.u_max_code[1]}]")
    print(f"against the float controller: SQNR {rep.sqnr_db[0]:.1f} dB (x), {rep.sqnr_db[1]:.1f} dB (y); "
          f"frequency-response error {rep.fr_error:.2e} at {rep.fr_error_hz:.4g} Hz; least headroom "
          f"{min(h for h, i in zip(rep.headroom_bits, fx.integrator) if not i):.2f} bits (plain states)")
    if res.vectors_path is not None:
        print(f"wrote {res.vectors_path} and {res.check_path.name} "
              f"(cc -std=c99 {res.prefix}.c {res.check_path.name} && ./a.out < {res.vectors_path.name})")
    return 0
