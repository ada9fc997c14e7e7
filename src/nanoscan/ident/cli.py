"""``nanoscan measure-frf``, ``nanoscan frf-from-logs`` and ``nanoscan identify`` (docs/identification.md)."""
from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np

from nanoscan.errors import FormatError

LOG_COLUMNS = ("t", "u_x", "u_y", "v_x", "v_y")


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
    """Add the identification subcommands to the CLI."""
    from nanoscan.ident.experiment import EXCITE, SIGNALS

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

    lg = sub.add_parser("frf-from-logs", help="H1 FRF estimate from a time-domain log (t,u_x,u_y,v_x,v_y)",
                        description="Estimate the 2x2 FRF from a CSV log with columns t,u_x,u_y,v_x,v_y "
                                    "(seconds, volts). One-at-a-time or simultaneous excitation is detected "
                                    "per segment (--mode auto).")
    lg.add_argument("log", metavar="LOG.csv")
    lg.add_argument("--out", required=True, help="output FRF CSV")
    lg.add_argument("--nperseg", type=int, default=None, help="segment length [samples] (default: power of 2 <= N/32)")
    lg.add_argument("--mode", choices=("auto", "siso", "mimo"), default="auto")
    lg.add_argument("--band", type=_pos_float("band"), nargs=2, default=None, metavar=("LOW", "HIGH"),
                    help="keep only this band [Hz]")
    lg.add_argument("--zoh", choices=("compensate", "keep"), default="keep",
                    help="divide out a zero-order hold at the log's sample rate (default keep)")
    lg.add_argument("--form", choices=("reim", "dbdeg"), default="reim")
    lg.set_defaults(func=_from_logs)

    i = sub.add_parser("identify", help="subspace fit + LM refinement of a 2x2 FRF; 2nd-order design models",
                       description="Frequency-domain subspace identification (McKelvey, Akcay & Ljung 1996) of "
                                   "an FRF CSV, refined by weighted Levenberg-Marquardt in modal form; writes "
                                   "nanoscan.lti/1 JSON with meta.design_models (docs/identification.md).")
    i.add_argument("frf", metavar="FRF.csv")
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
    i.set_defaults(func=_identify)


def _measure(args) -> int:
    from nanoscan.ident.experiment import frf_experiment
    from nanoscan.ident.frf_io import write_frf_csv
    from nanoscan.sim import EFFECTS
    from nanoscan.stage import load

    bad = [e for e in args.without if e not in EFFECTS or e == "delay"]
    if bad:
        raise ValueError(f"--without: unknown effect {bad[0]!r}; allowed: "
                         f"{', '.join(e for e in EFFECTS if e != 'delay')}")
    effects = {e: False for e in args.without} or None
    stage = load(args.stage)
    frf = frf_experiment(stage, seconds=args.seconds, amplitude=args.amplitude, band=tuple(args.band),
                         excite=args.excite, signal=args.signal, seed=args.seed, nperseg=args.nperseg,
                         effects=effects, zoh=args.zoh)
    comments = [f"{k}: {json.dumps(v)}" for k, v in frf.meta.items()]
    write_frf_csv(args.out, frf, form=args.form, comments=comments)
    _print_frf_summary(frf, args.out)
    return 0


def _print_frf_summary(frf, out):
    f = frf.freq_hz
    print(f"wrote {out}: {f.size} points, {f[0]:.4g}-{f[-1]:.6g} Hz, H1 ({frf.meta.get('mode')}), "
          f"averages {frf.meta.get('averages')}")
    if frf.coherence is not None:
        med = np.median(frf.coherence, axis=0)
        print("median coherence: " + "  ".join(f"{ab} {med[a, b]:.3f}" for ab, (a, b) in
                                               zip(("xx", "xy", "yx", "yy"), ((0, 0), (0, 1), (1, 0), (1, 1)))))


def read_log_csv(path):
    """Return (t, u, v) from a log CSV with columns t,u_x,u_y,v_x,v_y (any order, '#' comments)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"log file not found: {path}")
    header, rows, lines = None, [], []
    with path.open(encoding="utf-8") as fh:
        for lineno, raw in enumerate(fh, start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            cells = [c.strip() for c in next(csv.reader([line]))]
            if header is None:
                header = cells
                missing = [c for c in LOG_COLUMNS if c not in header]
                if missing:
                    raise FormatError(f"{path}:{lineno}: missing column {missing[0]!r}; need {','.join(LOG_COLUMNS)}")
                idx = [header.index(c) for c in LOG_COLUMNS]
                continue
            if len(cells) != len(header):
                raise FormatError(f"{path}:{lineno}: expected {len(header)} values, got {len(cells)}")
            try:
                vals = [float(cells[k]) for k in idx]
            except ValueError:
                raise FormatError(f"{path}:{lineno}: not a number in columns {','.join(LOG_COLUMNS)}") from None
            if not all(math.isfinite(v) for v in vals):
                raise FormatError(f"{path}:{lineno}: NaN or inf is not allowed")
            rows.append(vals)
            lines.append(lineno)
    if header is None or not rows:
        raise FormatError(f"{path}: no data rows (need a header {','.join(LOG_COLUMNS)} and samples)")
    arr = np.array(rows)
    return arr[:, 0], arr[:, 1:3], arr[:, 3:5]


def _from_logs(args) -> int:
    from nanoscan.ident.estimate import estimate_frf
    from nanoscan.ident.experiment import zoh_response
    from nanoscan.ident.frf_io import FRF, write_frf_csv

    t, u, v = read_log_csv(args.log)
    frf = estimate_frf(t, u, v, nperseg=args.nperseg, mode=args.mode)
    f, G, coh = frf.freq_hz, frf.G, frf.coherence
    if args.band is not None:
        lo, hi = args.band
        if hi <= lo:
            raise ValueError(f"--band must satisfy LOW < HIGH; got {lo:g} {hi:g}")
        keep = (f >= lo) & (f <= hi)
        if not np.any(keep):
            raise ValueError(f"--band {lo:g} {hi:g} Hz holds no frequency point (resolution {f[0]:.4g} Hz, "
                             f"up to {f[-1]:.6g} Hz)")
        f, G, coh = f[keep], G[keep], coh[keep]
    meta = dict(frf.meta, source=str(args.log), zoh=args.zoh)
    if args.zoh == "compensate":
        G = G / zoh_response(f, frf.meta["fs_hz"])[:, None, None]
    out = FRF(f, G, coh, meta)
    write_frf_csv(args.out, out, form=args.form, comments=[f"{k}: {json.dumps(v)}" for k, v in meta.items()])
    _print_frf_summary(out, args.out)
    return 0


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def result_meta(result, *, source=None, design_models=None) -> dict:
    """Return the ``meta`` dict stored with an identified model (see docs/identification.md)."""
    from nanoscan import lti

    meta = {
        "kind": "identified stage model",
        "method": "frequency-domain subspace (McKelvey, Akcay & Ljung 1996), bilinear map"
                  + (", weighted Levenberg-Marquardt refinement in modal form" if result.refined else ""),
        "source": source, "order": result.order, "block_rows": result.block_rows,
        "fmin_hz": result.fmin_hz, "fmax_hz": result.fmax_hz, "weight": result.weight, "refined": result.refined,
        "poles_hz": result.poles_hz, "damping": result.damping,
        "subspace_poles_hz": result.subspace_poles_hz, "subspace_damping": result.subspace_damping,
        "fit_percent": result.fit_percent, "rel_error": result.rel_error,
        "subspace_fit_percent": result.subspace_fit_percent, "subspace_rel_error": result.subspace_rel_error,
        "singular_values": result.singular_values, "warnings": list(result.warnings),
    }
    if design_models is not None:
        meta["design_models"] = {ax: lti.to_dict(sys, meta=getattr(sys, "nanoscan_meta", {}))
                                 for ax, sys in design_models.items()}
    return _jsonable(meta)


def _identify(args) -> int:
    from nanoscan import lti
    from nanoscan.ident.frf_io import read_frf_csv
    from nanoscan.ident.identify import identify, reduce_to_design

    frf = read_frf_csv(args.frf)
    if args.block_rows is not None and args.block_rows < 2:
        raise ValueError(f"--block-rows must be an integer >= 2; got {args.block_rows}")
    res = identify(frf, order=args.order, fmin=args.fmin, fmax=args.fmax, weight=args.weight,
                   refine=not args.no_refine, block_rows=args.block_rows, max_order=args.max_order)
    red = reduce_to_design(res) if args.reduce == 2 else None
    meta = result_meta(res, source=str(args.frf), design_models=red)
    out = Path(args.out)
    lti.save(res.model, out, meta=meta)
    figs = []
    if not args.no_plots:
        from nanoscan.ident.plots import plot_frf_fit, plot_singular_values

        stem = out.with_suffix("")
        figs.append(plot_frf_fit(res, frf, f"{stem}_fit.png", design_models=red))
        figs.append(plot_singular_values(res, f"{stem}_sv.png"))
    if args.json:
        print(json.dumps({k: meta[k] for k in meta if k != "design_models"} | {"out": str(out)}, indent=2))
        return 0
    _print_identify_summary(res, red, out, figs)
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
