"""``nanoscan measure-frf``, ``nanoscan frf-from-logs`` and ``nanoscan identify`` (docs/identification.md).

The commands only parse, check their outputs before the work, call the library and print.
The FRF experiment, the estimator, the simulator and the stage loader are imported lazily, in
the commands that use them: they bring scipy.signal and python-control with matplotlib (about
1 s of start-up), which ``identify`` on a measured FRF does not need (issue 11 item 6;
tests/test_ident_startup.py checks it).
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from nanoscan import progress
from nanoscan.errors import ArgumentError, ConfigError
from nanoscan.formats import FRF, check_outputs, write_frf_csv
from nanoscan.formats.files import display
from nanoscan.formats.frf_csv import SAMPLE_RATE_RANGE_TEXT, check_sample_rate, is_sample_rate
from nanoscan.ident.identification import design_model_arrays, identify, max_order_for, state_arrays
from nanoscan.ident.logs import LOG_COLUMNS, read_log_csv  # noqa: F401  (old import path of the log reader)
from nanoscan.ident.matfiles import FRF_MAT_NAMES, LOG_MAT_NAMES
from nanoscan.ident.meta import result_meta, save_model
from nanoscan.ident.options import EXCITE, SIGNALS
from nanoscan.ident.plots import plot_frf_fit, plot_singular_values
from nanoscan.ident.readers import is_mat, read_frf, read_log


def _pos_float(name):
    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number; got {text!r}") from None
        if not math.isfinite(v) or v <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0; got {text!r}")
        return v
    return conv


def _sample_rate(text):
    """argparse type of ``--fs-hz``: a sample rate in the stage loader's range (``SAMPLE_RATE_RANGE_TEXT``)."""
    try:
        v = float(text)
    except ValueError:
        v = None
    if v is None or not is_sample_rate(v):
        raise argparse.ArgumentTypeError(f"--fs-hz must be a number in {SAMPLE_RATE_RANGE_TEXT} (the stage loader's "
                                         f"range of sample_rate_hz); got {text!r}")
    return v


def _mat_only(path, options: dict) -> None:
    """Refuse ``--mat-*`` options given with an input that is not a ``.mat`` file (they would be ignored)."""
    given = [opt for opt, value in options.items() if value is not None]
    if given and not is_mat(path):
        raise ArgumentError(f"{given[0]} applies to .mat inputs only; got the CSV input {path} (drop "
                            f"{' '.join(given)}, or give a .mat file)")


def _order(text):
    if text == "auto":
        return "auto"
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"order must be a positive integer or 'auto'; got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"order must be a positive integer or 'auto'; got {text!r}")
    return n


def register(sub) -> None:
    """Add the identification subcommands (measure-frf, frf-from-logs, identify) to the CLI."""
    _register_measure(sub)
    _register_logs(sub)
    _register_identify(sub)


def _register_measure(sub) -> None:
    m = sub.add_parser("measure-frf", help="run the paper's FRF experiment on a simulated stage",
                       description="Band-limited random noise (or a multisine) into the amplifier inputs of a "
                                   "simulated stage, sensor noise and converters on; H1 estimate of the 2x2 FRF "
                                   "with coherence, written as FRF CSV (docs/frf-format.md).")
    m.add_argument("stage", metavar="PRESET|FILE")
    m.add_argument("--out", required=True, help="output FRF CSV")
    m.add_argument("--seconds", type=_pos_float("seconds"), default=20.0, help="total measurement time [s] (default 20)")
    m.add_argument("--amplitude", type=_pos_float("amplitude"), default=0.03, help="peak excitation [V] (default 0.03)")
    m.add_argument("--band", type=_pos_float("band"), nargs=2, default=[10.0, 10000.0], metavar=("LOW", "HIGH"),
                   help="excited band [Hz] (default 10 10000)")
    m.add_argument("--excite", choices=EXCITE, default="one-at-a-time", help="default one-at-a-time")
    m.add_argument("--signal", choices=SIGNALS, default="random", help="default random")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--nperseg", type=int, default=None, help="Welch segment / multisine period [samples]")
    m.add_argument("--zoh", choices=("compensate", "keep"), default="compensate",
                   help="divide out the DAC's zero-order hold (default compensate, as an analyzer measures)")
    m.add_argument("--without", nargs="+", default=[], metavar="EFFECT",
                   help="simulator effects to switch off (hysteresis creep drift noise quantization saturation)")
    m.add_argument("--form", choices=("reim", "dbdeg"), default="reim")
    m.set_defaults(func=_measure)


def _register_logs(sub) -> None:
    lg = sub.add_parser("frf-from-logs", help="H1 FRF estimate from a time-domain log (t,u_x,u_y,v_x,v_y)",
                        description="Estimate the 2x2 FRF from a CSV log with columns t,u_x,u_y,v_x,v_y "
                                    "(seconds, volts), or a MATLAB .mat file (variables named by --mat-t, "
                                    "--mat-u, --mat-v; docs/frf-format.md). One-at-a-time or simultaneous "
                                    "excitation is detected per segment (--mode auto).")
    lg.add_argument("log", metavar="LOG.csv|LOG.mat")
    lg.add_argument("--out", required=True, help="output FRF CSV")
    lg.add_argument("--nperseg", type=int, default=None, help="segment length [samples] (default: power of 2 <= N/32)")
    lg.add_argument("--mode", choices=("auto", "siso", "mimo"), default="auto")
    lg.add_argument("--band", type=_pos_float("band"), nargs=2, default=None, metavar=("LOW", "HIGH"),
                    help="keep only this band [Hz]")
    lg.add_argument("--zoh", choices=("compensate", "keep"), default="keep",
                    help="divide out a zero-order hold at the log's sample rate (default keep)")
    lg.add_argument("--form", choices=("reim", "dbdeg"), default="reim")
    lg.add_argument("--mat-t", default=None, metavar="NAME",
                    help=f".mat log: variable of the sample times [s] (default {LOG_MAT_NAMES['t']})")
    lg.add_argument("--mat-u", default=None, metavar="NAME",
                    help=f".mat log: variable of the inputs u_x, u_y [V], N x 2 (default {LOG_MAT_NAMES['u']})")
    lg.add_argument("--mat-v", default=None, metavar="NAME",
                    help=f".mat log: variable of the outputs v_x, v_y [V], N x 2 (default {LOG_MAT_NAMES['v']})")
    lg.set_defaults(func=_from_logs)


def _register_identify(sub) -> None:
    i = sub.add_parser("identify", help="subspace fit + LM refinement of a 2x2 FRF; 2nd-order design models",
                       description="Frequency-domain subspace identification (McKelvey, Akcay & Ljung 1996) of "
                                   "an FRF CSV, refined by weighted Levenberg-Marquardt in modal form; writes "
                                   "nanoscan.lti/1 JSON with meta.design_models (docs/identification.md).")
    i.add_argument("frf", metavar="FRF.csv|FRF.mat")
    i.add_argument("--order", type=_order, default="auto", help="number of states, or auto (default)")
    i.add_argument("--out", required=True, help="output model JSON (figures are written next to it)")
    i.add_argument("--fmin", type=float, default=None, help="fit band low edge [Hz]")
    i.add_argument("--fmax", type=float, default=None, help="fit band high edge [Hz]")
    i.add_argument("--weight", choices=("none", "coherence"), default="none")
    i.add_argument("--max-order", type=int, default=None, help="largest order tried by auto (default 32)")
    i.add_argument("--block-rows", type=int, default=None,
                   help="subspace block rows q (default n + max(5, n/2); auto: max-order + 1)")
    i.add_argument("--reduce", type=int, choices=(0, 2), default=2,
                   help="2: add the per-axis 2nd-order design models (default); 0: none")
    i.add_argument("--no-refine", action="store_true", help="subspace fit only")
    i.add_argument("--no-plots", action="store_true", help="do not write the figures")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    i.add_argument("--fs-hz", type=_sample_rate, default=None,
                   help="sample rate [Hz] of the loop; the first resonance must be <= fs/4 "
                        "(default: the FRF's own, from its fs_hz comment, if any)")
    i.add_argument("--mat-freq", default=None, metavar="NAME",
                   help=f".mat FRF: variable of the frequencies [Hz] (default {FRF_MAT_NAMES['freq']})")
    i.add_argument("--mat-frf", default=None, metavar="NAME",
                   help=f".mat FRF: variable of the complex K x 2 x 2 (or 2 x 2 x K) response (default "
                        f"{FRF_MAT_NAMES['frf']})")
    i.add_argument("--mat-coherence", default=None, metavar="NAME",
                   help=f".mat FRF: variable of the coherence (default {FRF_MAT_NAMES['coherence']}, "
                        "used if present; a name given here must exist)")
    i.set_defaults(func=_identify)


def _measure(args) -> int:
    # imported lazily (module docstring): the simulator and the stage, for this command only
    from nanoscan.ident.experiment import frf_experiment
    from nanoscan.sim import EFFECTS
    from nanoscan.stage import load as load_stage

    check_outputs({"--out": args.out}, inputs=[args.stage])
    if not 0 <= args.seed <= 2**63 - 1:            # as reproduce and pipeline: numpy's own message names no option
        raise ConfigError(f"--seed must be an integer in [0, 2**63 - 1]; got {args.seed}")
    bad = [e for e in args.without if e not in EFFECTS or e == "delay"]
    if bad:
        raise ArgumentError(f"--without: unknown effect {bad[0]!r}; allowed: "
                         f"{', '.join(e for e in EFFECTS if e != 'delay')}")
    effects = {e: False for e in args.without} or None
    earlier = _earlier([args.out])
    stage = load_stage(args.stage)
    with progress.task(f"FRF experiment on {stage.name} ({args.seconds:g} s of {args.signal} per input)"):
        frf = frf_experiment(stage, seconds=args.seconds, amplitude=args.amplitude, band=tuple(args.band),
                             excite=args.excite, signal=args.signal, seed=args.seed, nperseg=args.nperseg,
                             effects=effects, zoh=args.zoh)
    comments = [f"{k}: {json.dumps(v)}" for k, v in frf.meta.items()]
    write_frf_csv(args.out, frf, form=args.form, comments=comments)
    _print_frf_summary(frf, args.out, earlier)
    return 0


def _earlier(paths) -> list:
    from nanoscan.cli.scan import earlier_files

    return earlier_files(paths)


def _print_frf_summary(frf, out, earlier=()):
    from nanoscan.cli.scan import replaced_line

    f = frf.freq_hz
    print(f"wrote {out}: {f.size} points, {f[0]:.4g}-{f[-1]:.6g} Hz, H1 ({frf.meta.get('mode')}), "
          f"averages {frf.meta.get('averages')}")
    if frf.coherence is not None:
        med = np.median(frf.coherence, axis=0)
        print("median coherence: " + "  ".join(f"{ab} {med[a, b]:.3f}" for ab, (a, b) in
                                               zip(("xx", "xy", "yx", "yy"), ((0, 0), (0, 1), (1, 0), (1, 1)))))
    if earlier:
        print(replaced_line(earlier).strip())


def _from_logs(args) -> int:
    # imported lazily (module docstring): the estimator (scipy.signal), for this command only
    from nanoscan.ident.estimate import estimate_frf
    from nanoscan.ident.experiment import zoh_response

    check_outputs({"--out": args.out}, inputs=[args.log])
    _mat_only(args.log, {"--mat-t": args.mat_t, "--mat-u": args.mat_u, "--mat-v": args.mat_v})
    if args.band is not None and args.band[1] <= args.band[0]:
        raise ConfigError(f"--band must satisfy LOW < HIGH; got {args.band[0]:g} {args.band[1]:g}")
    earlier = _earlier([args.out])
    t, u, v = read_log(args.log, mat_names={"t": args.mat_t, "u": args.mat_u, "v": args.mat_v})
    with progress.task(f"H1 estimate from {len(t)} samples"):
        try:
            frf = estimate_frf(t, u, v, nperseg=args.nperseg, mode=args.mode)
        except ConfigError as exc:    # the record's content (times, length, excitation): name the file
            raise ConfigError(f"{display(args.log)}: {exc}") from None
    # the rate goes into the FRF's '# fs_hz:' header, which every reader holds to the one range
    check_sample_rate(frf.meta["fs_hz"], display(args.log), "the sample rate of t [Hz]", error=ConfigError)
    f, G, coh = frf.freq_hz, frf.G, frf.coherence
    if args.band is not None:
        lo, hi = args.band
        keep = (f >= lo) & (f <= hi)
        if not np.any(keep):
            raise ConfigError(f"--band {lo:g} {hi:g} Hz holds no frequency point (resolution {f[0]:.4g} Hz, "
                             f"up to {f[-1]:.6g} Hz)")
        f, G, coh = f[keep], G[keep], coh[keep]
    meta = dict(frf.meta, source=str(args.log), zoh=args.zoh)
    if args.zoh == "compensate":
        G = G / zoh_response(f, frf.meta["fs_hz"])[:, None, None]
    out = FRF(f, G, coh, meta)
    write_frf_csv(args.out, out, form=args.form, comments=[f"{k}: {json.dumps(v)}" for k, v in meta.items()])
    _print_frf_summary(out, args.out, earlier)
    return 0


def _identify(args) -> int:
    out = Path(args.out)
    stem = out.with_suffix("")
    outputs = {"--out": out}
    if not args.no_plots:
        outputs |= {"--out (fit figure)": Path(f"{stem}_fit.png"), "--out (singular-value figure)": Path(f"{stem}_sv.png")}
    check_outputs(outputs, inputs=[args.frf])
    _mat_only(args.frf, {"--mat-freq": args.mat_freq, "--mat-frf": args.mat_frf,
                         "--mat-coherence": args.mat_coherence})
    if args.block_rows is not None and args.block_rows < 2:
        raise ConfigError(f"--block-rows must be an integer >= 2; got {args.block_rows}")
    frf = read_frf(args.frf, mat_names={"freq": args.mat_freq, "frf": args.mat_frf, "coherence": args.mat_coherence})
    top = max_order_for(frf.freq_hz.size)      # beyond it the fit would cap --max-order without a word
    if args.max_order is not None and args.max_order > top:
        raise ConfigError(f"--max-order must be <= {top}, the largest order the subspace fit supports with the "
                          f"{frf.freq_hz.size} frequency points of {display(args.frf)}; got {args.max_order}")
    earlier = _earlier(outputs.values())
    with progress.task(f"identify (order {args.order})"):
        res = identify(frf, order=args.order, fmin_hz=args.fmin, fmax_hz=args.fmax, weight=args.weight,
                       refine=not args.no_refine, block_rows=args.block_rows, max_order=args.max_order,
                       fs_hz=args.fs_hz)
    # the model and its design models as arrays: no python-control objects on this path
    red = design_model_arrays(res) if args.reduce == 2 else None
    meta = result_meta(res, source=str(args.frf), design_models=red)
    save_model(state_arrays(res.modal), out, meta=meta)
    figs = []
    if not args.no_plots:
        figs.append(plot_frf_fit(res, frf, f"{stem}_fit.png", design_models=red))
        figs.append(plot_singular_values(res, f"{stem}_sv.png"))
    if args.json:
        print(json.dumps({k: meta[k] for k in meta if k != "design_models"} | {"out": str(out), "replaced": earlier},
                         indent=2))
        return 0
    _print_identify_summary(res, red, out, figs)
    if earlier:
        from nanoscan.cli.scan import replaced_line

        print(replaced_line(earlier).strip())
    return 0


def _print_identify_summary(res, red, out, figs):
    sv = res.singular_values / res.singular_values[0]
    print(f"singular values / sigma_1 (first {min(sv.size, 30)}): " + " ".join(f"{v:.3g}" for v in sv[:30]))
    print(f"order {res.order} (block rows {res.block_rows}), band {res.fmin_hz:.4g}-{res.fmax_hz:.6g} Hz, "
          f"weight {res.weight}{', refined' if res.refined else ''}")
    print("channel   fit % (subspace -> final)   rel. error (subspace -> final)")
    for ab in ("xx", "xy", "yx", "yy"):
        print(f"  {ab}      {res.subspace_fit_percent[ab]:7.2f} -> {res.fit_percent[ab]:7.2f}"
              f"            {res.subspace_rel_error[ab]:.4f} -> {res.rel_error[ab]:.4f}")
    print("resonances (zeta < 0.3): f [Hz], zeta   subspace -> final")
    ls = res.subspace_damping < 0.3
    lf = res.damping < 0.3
    fs_, zs_ = res.subspace_poles_hz[ls], res.subspace_damping[ls]
    for f, z in zip(res.poles_hz[lf], res.damping[lf]):
        if fs_.size:
            k = int(np.argmin(np.abs(fs_ - f)))
            print(f"  {fs_[k]:10.2f} {zs_[k]:.5f}  ->  {f:10.2f} {z:.5f}")
        else:
            print(f"  {'-':>10} {'-':>7}  ->  {f:10.2f} {z:.5f}")
    nother = int((~lf).sum())
    if nother:
        print(f"  + {nother} well-damped or real pole(s) (lag of the measurement chain)")
    if red is not None:
        for ax, sys in red.items():
            mt = sys.nanoscan_meta
            num, den = mt["num"], mt["den"]
            print(f"design model G_{ax}{ax}(s) = ({num[0]:.4g} s^2 + {num[1]:.4g} s + {num[2]:.4g}) / "
                  f"(s^2 + {den[1]:.4g} s + {den[2]:.4g})   [{mt['freq_hz']:.2f} Hz, zeta {mt['damping']:.4f}]")
    for w in res.warnings:
        print(f"warning: {w}")
    print(f"wrote {out}" + "".join(f", {p}" for p in figs))
