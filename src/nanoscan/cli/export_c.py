"""``nanoscan export-c``: a controller file in, allocation-free C99 out."""
from __future__ import annotations

from pathlib import Path

from nanoscan.formats import check_outputs
from nanoscan.errors import ArgumentError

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
    _add_safety_args(p)
    p.set_defaults(func=_run, single=False)


def _add_safety_args(p) -> None:
    """Add ``--watchdog`` / ``--no-watchdog``, ``--safe-state``, ``--watchdog-e-max``, ``--allow-unstable``."""
    wd = p.add_mutually_exclusive_group()
    wd.add_argument("--watchdog", dest="watchdog", action="store_true", default=None,
                    help="supervise the step (default for float builds): trip to a safe state on held saturation "
                         "or an error beyond its envelope; P_fault / P_clear_fault (docs/safety.md)")
    wd.add_argument("--no-watchdog", dest="watchdog", action="store_false",
                    help="omit the watchdog: the code is exactly the unsupervised controller")
    p.add_argument("--safe-state", default="ramp", choices=["ramp", "hold"],
                   help="the watchdog's safe state: ramp the outputs to 0 V in 5 ms (default), or hold: a bumpless "
                        "switch to the low-gain integral holding loop")
    p.add_argument("--watchdog-e-max", default=None, metavar="V[,V]",
                   help="the error envelope [sensor V] of x (and y) instead of the derived one (2 x the nominal "
                        "peak |e| + 6 sigma noise); refused when the nominal loop already reaches it")
    p.add_argument("--allow-unstable", action="store_true",
                   help="export even when the closed loop is unstable on --stage (warned; needs --no-watchdog)")


def _run(args) -> int:
    from nanoscan.formats import controller_json as ctl
    from nanoscan import stage as st
    from nanoscan.formats.c_names import check_c_prefix
    from nanoscan.export.exporter import check_sample_rate

    check_c_prefix(args.prefix)
    arith = _arith(args)
    e_max = _e_max(args.watchdog_e_max)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ArgumentError(f"--out must be a directory; got the existing file {out}")
    check_outputs((), inputs=[args.controller, args.stage], dirs={"--out": out})   # writable, not an input's folder
    ctrl = ctl.load(args.controller)
    stage = st.load(args.stage)
    if arith in ("q31", "q15") and args.watchdog:
        raise ArgumentError(f"--watchdog needs a float build (the watchdog is float C); got --arith {arith}: "
                         f"give --no-watchdog")
    check_sample_rate(ctrl, stage)
    loop = _loop_verdict(args, stage, ctrl)
    if arith in ("q31", "q15"):
        print(f"watchdog: not generated for --arith {arith} (float builds only; supervise the loop on the host)")
        with _run_dir(out, args.prefix) as tmp:
            return _run_fixed(args, ctrl, stage, arith, tmp)
    args.single = arith == "float32"
    watchdog = args.watchdog is not False
    if watchdog and not loop.stable:
        raise ArgumentError("--watchdog: its thresholds come from the nominal loop on the stage, which is unstable "
                         f"(spectral radius {loop.spectral_radius:.5g}); give --no-watchdog to export it unsupervised")
    with _run_dir(out, args.prefix) as tmp:
        res = _export_float(args, ctrl, stage, tmp, watchdog, e_max)
    _print_float(args, res, ctrl, stage)
    return 0


def _export_float(args, ctrl, stage, tmp, watchdog: bool, e_max):
    """Return the ``ExportResult`` of the float build written into ``tmp`` (the run's staging directory)."""
    from nanoscan.export.exporter import export_c

    return export_c(ctrl, tmp, prefix=args.prefix, single=args.single, form=args.form, stage=stage,
                    antiwindup_hz=args.antiwindup_hz, vectors=args.vectors, sim_stage=args.sim_stage,
                    source_name=Path(args.controller).name, watchdog=watchdog, safe_state=args.safe_state,
                    watchdog_e_max_v=e_max, allow_unstable=True)


def _e_max(text):
    """Return ``--watchdog-e-max`` as None, a float or an (x, y) pair [V]; refuse anything else in one line."""
    if text is None:
        return None
    try:
        vals = [float(t) for t in str(text).split(",")]
    except ValueError:
        vals = []
    if len(vals) not in (1, 2) or not all(v > 0 and v < float("inf") for v in vals):
        raise ArgumentError(f"--watchdog-e-max must be one or two positive volts (x[,y]); got {text!r}")
    return vals[0] if len(vals) == 1 else tuple(vals)


def _loop_verdict(args, stage, ctrl):
    """Print the loop's verdict on ``stage``; refuse an unstable loop unless ``--allow-unstable`` (then warn)."""
    import warnings

    from nanoscan.robust.drift import tolerance_text
    from nanoscan.sim import guard

    name = Path(args.controller).name
    with guard.options(controller_name=name, tolerance=tolerance_text):
        loop = guard.require_stable(stage, ctrl, allow_unstable=args.allow_unstable)
    tol = tolerance_text(stage, ctrl)
    if loop.stable:
        print(f"loop: {loop.message(tol)}")
    else:
        warnings.warn(f"{loop.message(tol)}; exported anyway (--allow-unstable)", stacklevel=1)
    return loop


class _run_dir:
    """``with _run_dir(out, prefix) as tmp``: the export's files as one run (``nanoscan.formats.run_set``).

    The directory gets its ``.nanoscan-run.json`` manifest; files of other prefixes that an
    earlier export wrote (listed in the old manifest) are kept beside the new ones, files of
    this prefix that the new export does not write (old vectors beside new code) are dropped,
    and the user's own files are carried over.
    """

    def __init__(self, out: Path, prefix: str):
        from nanoscan.export.exporter import export_files
        from nanoscan.formats.files import RUN_MANIFEST, run_set

        self.out, self.mine = out, set(export_files(prefix).values()) | {f"{prefix}_rt_loop"}
        self.manifest = RUN_MANIFEST
        self.rs = run_set(out, owned=tuple(sorted(self.mine)))

    def __enter__(self) -> Path:
        import json
        import shutil

        tmp = self.rs.__enter__()
        try:
            old = json.loads((self.out / self.manifest).read_text(encoding="utf-8")).get("files", [])
        except (OSError, ValueError, AttributeError):
            old = []
        for name in old:                          # an earlier export's files of another prefix
            src = self.out / str(name)
            if "/" not in str(name) and name not in self.mine and src.is_file() and not src.is_symlink():
                shutil.copy2(src, tmp / name)
        return tmp

    def __exit__(self, *exc):
        return self.rs.__exit__(*exc)


def _print_float(args, res, ctrl, stage) -> None:
    """Print what the float export wrote, its figures and the watchdog's."""
    out = Path(args.out)
    kind = "float32" if res.single else "float64"
    print(f"wrote {out / res.header_path.name} and {out / res.source_path.name} ({kind}, form {res.form}, "
          f"{res.n_states} states, fs {ctrl.fs_hz:g} Hz)")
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
    _print_watchdog(res.watchdog, res.prefix)
    if res.vectors_path is not None:
        check = f"{res.prefix}_check.c"
        print(f"wrote {out / res.vectors_path.name} and {check} "
              f"(cc -std=c99 {res.prefix}.c {check} -lm && ./a.out < {res.vectors_path.name})")
    if res.stage_paths is not None:
        print(f"wrote {out / res.stage_paths[0].name} and {out / res.stage_paths[1].name} "
              f"(simulated stage {stage.name} for csrc/rt)")


def _print_watchdog(wd, prefix: str) -> None:
    """Print the watchdog's thresholds (or that there is none)."""
    if wd is None:
        print("watchdog: none (--no-watchdog): the step is not supervised")
        return
    ms = 1e3 / wd.fs_hz
    print(f"watchdog: error envelope x {wd.e_max_v[0]:.4g} V, y {wd.e_max_v[1]:.4g} V (2 x nominal peak |e| "
          f"{wd.nominal_peak_v[0]:.4g} / {wd.nominal_peak_v[1]:.4g} V + 6 sigma noise {6 * wd.noise_sigma_v[0]:.3g} / "
          f"{6 * wd.noise_sigma_v[1]:.3g} V); trips after {wd.env_trip} samples beyond it "
          f"({wd.env_trip * ms * 1e3:.0f} us) or {wd.sat_trip} samples held saturated ({wd.sat_trip * ms:g} ms)")
    safe = (f"ramp to 0 V within {wd.ramp_samples} samples ({wd.ramp_samples * ms:g} ms)" if wd.safe_state == "ramp"
            else "bumpless switch to the integral holding loop (40 Hz)")
    print(f"watchdog: safe state {safe}; fault latched: {prefix}_fault(), cleared by {prefix}_clear_fault()")


def _arith(args) -> str:
    """Return the arithmetic of ``--arith`` / ``--float32`` / ``--float64``; refuse a contradiction."""
    flag = "float32" if args.single else "float64"
    if args.arith is None:
        return flag
    if args.single and args.arith != "float32":
        raise ArgumentError(f"--arith {args.arith} contradicts --float32; give one of them")
    if args.arith in ("q31", "q15") and args.form != "ss":
        raise ArgumentError(f"--form must be ss with --arith {args.arith} (the fixed-point realization is the modal "
                         f"delta form); got {args.form}")
    if args.arith in ("q31", "q15") and args.sim_stage:
        raise ArgumentError(f"--sim-stage needs a float build (the simulated stage is float64 C); got --arith {args.arith}")
    return args.arith


def _run_fixed(args, ctrl, stage, arith: str, out_dir=None) -> int:
    """``export-c --arith q31|q15``: the integer controller, its figures and its vectors (into ``out_dir``)."""
    from nanoscan.export.qformat import export_fixed_c

    res = export_fixed_c(ctrl, out_dir if out_dir is not None else args.out, prefix=args.prefix, arith=arith, stage=stage,
                         antiwindup_hz=args.antiwindup_hz, vectors=args.vectors, source_name=Path(args.controller).name)
    fx, rep = res.fixed, res.report
    out = Path(args.out)
    print(f"wrote {out / res.header_path.name} and {out / res.source_path.name} ({arith}: {fx.arith.coef_bits}-bit coefficients, "
          f"{fx.arith.state_bits}-bit states, int64 accumulators; {fx.n} states, fs {ctrl.fs_hz:g} Hz)")
    print(f"codes in and out ({fx.lsb_in_v:.6g} V per code); output limits u_x in [{fx.u_min_code[0]}, "
          f"{fx.u_max_code[0]}], u_y in [{fx.u_min_code[1]}, {fx.u_max_code[1]}]")
    print(f"against the float controller: SQNR {rep.sqnr_db[0]:.1f} dB (x), {rep.sqnr_db[1]:.1f} dB (y); "
          f"frequency-response error {rep.fr_error:.2e} at {rep.fr_error_hz:.4g} Hz; least headroom "
          f"{min(h for h, i in zip(rep.headroom_bits, fx.integrator) if not i):.2f} bits (plain states)")
    if res.vectors_path is not None:
        print(f"wrote {out / res.vectors_path.name} and {res.check_path.name} "
              f"(cc -std=c99 {res.prefix}.c {res.check_path.name} && ./a.out < {res.vectors_path.name})")
    return 0
