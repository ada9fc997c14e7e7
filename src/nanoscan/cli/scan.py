"""``nanoscan scan STAGE --controller controller.json|none ...``: simulate a raster scan.

Prints the scan metrics (nm; JSON with ``--json``), saves the time series as NPZ at
``--out`` (default ``scan.npz`` in the current directory) and, next to it, the XY raster
(``<stem>_raster.png``, paper Fig. 8 / 16) and the time traces (``<stem>_traces.png``, Fig. 7 / 15).
Files of an earlier scan at those paths are replaced, and the summary says so in one line.
"""
from __future__ import annotations

import json
from pathlib import Path

from nanoscan.scan.trajectory import SHAPES
from nanoscan.errors import ArgumentError

#: Where ``scan`` writes without ``--out`` (its --help names it).
DEFAULT_OUT = "scan.npz"

# The library is imported lazily, inside the commands: `nanoscan --help` loads every CLI module
# and must start without the simulator, scipy and python-control.


def load_controller_arg(value: str):
    """Return None for ``none`` (open loop), else the controller loaded from the path ``value``."""
    if value.strip().lower() in ("none", "open", "open-loop"):
        return None
    from nanoscan.formats import controller_json as controller

    return controller.load(value)


def parse_effects(disabled: list[str] | None):
    """Return the ``effects`` argument for the simulator with the named effects switched off."""
    if not disabled:
        return None
    from nanoscan.sim import EFFECTS

    names = [n.strip() for item in disabled for n in item.split(",") if n.strip()]
    unknown = [n for n in names if n not in EFFECTS]
    if unknown:
        raise ArgumentError(f"--disable: unknown effect {unknown[0]!r}; allowed: {', '.join(EFFECTS)}")
    return {name: name not in names for name in EFFECTS}


def figure_paths(out: Path) -> tuple[Path, Path]:
    """Return the raster and traces figure paths that go next to the NPZ file ``out``."""
    return out.with_name(out.stem + "_raster.png"), out.with_name(out.stem + "_traces.png")


def _beside(recorded, anchor):
    """Return the file a record names (``meta.source``): as recorded (a path relative to where the
    record was written from), else the file of that name beside ``anchor`` (a run directory moved or
    used from elsewhere), else the recorded path unchanged (for the message)."""
    if not recorded or Path(recorded).is_file() or not anchor:
        return recorded
    near = Path(anchor).parent / Path(recorded).name
    return str(near) if near.is_file() else recorded


def _model_and_frf(args, ctrl):
    """Return (model, frf) for a feedforward scan: --model/--frf, else the files the controller was designed from."""
    from nanoscan.formats import lti_json as lti
    from nanoscan.errors import ConfigError
    from nanoscan.formats.files import display
    from nanoscan.formats.frf_csv import check_sample_rate, read_frf_csv

    path = args.model or _beside(ctrl.meta.get("source") if ctrl is not None else None, args.controller)
    if not path or not Path(path).is_file():
        raise ConfigError(f"--feedforward {args.feedforward} needs --model model.json (the identified model); "
                          f"got {path or 'none'} (the controller's meta.source)")
    model = lti.load(path)
    fs_hz = (model.nanoscan_meta or {}).get("fs_hz")
    if fs_hz is not None:                       # a model's rate is checked as the stage loader checks a stage's
        check_sample_rate(fs_hz, display(path), "meta.fs_hz")
    if args.frf:                                # given: read it (a missing one was refused up front)
        return model, read_frf_csv(args.frf)
    frf_path = _beside(model.nanoscan_meta.get("source"), path)   # recorded: used when it is still there
    frf = read_frf_csv(frf_path) if frf_path and Path(frf_path).is_file() else None
    return model, frf


def _run_tracked(args, stage, ctrl, effects):
    """Return the TrackResult of the scan the arguments ask for (feedforward none, inversion or ilc)."""
    from nanoscan import track
    from nanoscan.errors import ConfigError

    if args.feedforward == "none":
        if args.learned or args.iterations is not None:
            raise ConfigError("--learned and --iterations need --feedforward ilc; got --feedforward none")
        return track.track_scan(stage, ctrl, feedforward="none", rate_hz=args.rate, lines=args.lines,
                                range_m=args.range, shape=args.shape, seed=args.seed, effects=effects,
                                lead_in_s=args.lead_in, u_ff=_dither(args, stage, ctrl))
    if ctrl is None:
        raise ConfigError(f"--feedforward {args.feedforward} needs a --controller (closed loop); got none (open loop)")
    model, frf = _model_and_frf(args, ctrl)
    learned = None
    if args.learned and Path(args.learned).exists():
        learned = track.load_learned(args.learned)
    return track.track_scan(stage, ctrl, model, feedforward=args.feedforward, rate_hz=args.rate, lines=args.lines,
                            range_m=args.range, shape=args.shape, seed=args.seed, effects=effects,
                            lead_in_s=args.lead_in, iterations=args.iterations, learned=learned, frf=frf,
                            injection=args.injection, learned_source=str(args.learned))


#: ``--dither-mv``'s range [mV rms per axis], the reference RT loop's (csrc/rt/ns_rt_loop.c)
DITHER_MV_MAX = 1000.0


def _check_dither(args) -> None:
    """Refuse, before the work, a ``--dither-mv`` out of range or without a closed loop (one line)."""
    from nanoscan.errors import ConfigError

    mv = args.dither_mv
    if mv is None:
        return
    if not (mv > 0 and mv <= DITHER_MV_MAX):
        raise ConfigError(f"--dither-mv must be in (0, {DITHER_MV_MAX:g}] mV rms; got {mv!r}")
    if args.controller == "none" or args.feedforward != "none":
        raise ConfigError("--dither-mv adds the drift monitor's dither to a feedback loop's drive: it needs a "
                          f"--controller and --feedforward none; got --controller {args.controller}, "
                          f"--feedforward {args.feedforward}")


def _dither(args, stage, ctrl):
    """Return ``u_ff(n)``: the drift monitor's dither at ``--dither-mv`` (None without it), centred on the
    controller's design f1 of X (``meta.x.first_resonance_hz``; else the stage's), as the RT loop's."""
    if args.dither_mv is None:
        return None
    from nanoscan.robust import drift

    f1 = (ctrl.meta or {}).get("x", {}).get("first_resonance_hz") or stage.modes_of("x")[0].freq_hz
    return lambda n: drift.dither(n, stage.fs_hz, float(f1), rms_v=args.dither_mv / 1000.0)


def _inputs_exist(args) -> None:
    """Refuse, before the work, a ``--model`` or ``--frf`` file given for a feedforward that does not exist."""
    from nanoscan.errors import InputNotFoundError
    from nanoscan.formats.files import display

    if getattr(args, "feedforward", "none") == "none":
        return
    for opt, path in (("--model", getattr(args, "model", None)), ("--frf", getattr(args, "frf", None))):
        if path and not Path(path).exists():
            raise InputNotFoundError(f"{opt}: file not found: {display(path)}")


def _scan(args) -> int:
    from nanoscan.formats import check_outputs
    from nanoscan.scan.raster_scan import save_scan
    from nanoscan.stage import load

    out = Path(args.out)
    outputs = {"--out": out}
    if not args.no_plots:
        outputs.update(zip(("raster figure", "traces figure"), figure_paths(out)))
    learned_in = args.learned if args.learned and Path(args.learned).exists() else None
    if args.learned and learned_in is None:
        outputs["--learned"] = args.learned
    # before the work: an output that cannot be written, or that is an input, is refused now
    check_outputs(outputs, inputs=[args.stage, args.controller, getattr(args, "model", None),
                                   getattr(args, "frf", None), learned_in])
    _inputs_exist(args)
    _check_dither(args)
    earlier = earlier_files(outputs.values())
    stage = load(args.stage)
    ctrl = load_controller_arg(args.controller)
    effects = parse_effects(args.disable)
    from nanoscan import progress
    from nanoscan.sim import guard

    check = loop_check(args, stage, ctrl)
    what = {"none": "scan", "inversion": "scan with the model inverse",
            "ilc": "scan, learning over repeated scans (ILC)"}[args.feedforward]
    with progress.task(what), guard.options(allow_unstable=True), _controller_arith(args, stage, ctrl):
        tr = _run_tracked(args, stage, ctrl, effects)                  # (the loop was checked once, above)
    res = tr.scan
    save_scan(res, out)
    if args.learned and tr.learned is not None and tr.ilc is not None:
        from nanoscan.track import save_learned

        save_learned(tr.learned, args.learned)
    figs = []
    if not args.no_plots:
        from nanoscan.scan import plots

        fr, ft = figure_paths(out)
        figs = [str(plots.plot_raster(res, fr)), str(plots.plot_traces(res, ft))]
    doc = _scan_doc(args, stage, tr, out, figs)
    doc.update(loop_fields(check))
    doc["replaced"] = earlier
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    _print_scan(args, stage, tr, doc)
    return 0


def _controller_arith(args, stage, ctrl):
    """Return the context in which the scan's controller runs as ``--controller-arith`` asks: float64
    (the controller itself), or the exact integer step of ``export-c --arith q31|q15`` in the loop."""
    import contextlib

    if args.controller_arith == "float64":
        return contextlib.nullcontext()
    from nanoscan.errors import ConfigError
    if ctrl is None:
        raise ConfigError(f"--controller-arith {args.controller_arith} needs a --controller; got none (open loop)")
    from nanoscan.export.fixed import fixed_realization
    from nanoscan.export.fixed_loop import integer_loop

    return integer_loop(fixed_realization(ctrl, stage, arith=args.controller_arith, strict=False))


def loop_check(args, stage, ctrl, rate_hz: float | None = None):
    """Check the closed loop of ``ctrl`` on ``stage`` before anything is simulated (issue 22).

    Returns the ``LoopCheck`` (None in open loop). An unstable loop raises ``UnstableLoopError``
    (exit 1, one line naming the stage, the controller, the spectral radius, its growth per line
    and the f1 interval the controller keeps) unless ``--allow-unstable``; the simulator's own
    supervision then still stops a run that diverges, and says where.
    """
    if ctrl is None:
        return None
    from nanoscan.robust.drift import tolerance_text
    from nanoscan.sim import guard

    with guard.options(controller_name=Path(args.controller).name, tolerance=tolerance_text):
        return guard.require_stable(stage, ctrl, allow_unstable=args.allow_unstable,
                                    rate_hz=rate_hz if rate_hz is not None else getattr(args, "rate", None))


def loop_fields(check) -> dict:
    """Return the JSON fields of a loop check: ``loop_stable``, ``loop_spectral_radius``, ``loop_growth_per_line``
    (None in open loop). ``loop`` itself stays the string "open"/"closed" it always was."""
    if check is None:
        return {"loop_stable": None, "loop_spectral_radius": None, "loop_growth_per_line": None}
    return {"loop_stable": bool(check.stable), "loop_spectral_radius": float(check.spectral_radius),
            "loop_growth_per_line": float(check.growth_per_line)}


def add_allow_unstable(p) -> None:
    """Add ``--allow-unstable`` to a command that closes a loop on a stage."""
    p.add_argument("--allow-unstable", action="store_true",
                   help="run even when the closed loop is unstable on the stage (for studies; a run that "
                        "diverges is still stopped by the simulator and said)")


def earlier_files(paths) -> list:
    """Return those of ``paths`` that exist now (before a run replaces them), as strings."""
    return [str(p) for p in paths if p is not None and Path(p).exists()]


def replaced_line(earlier) -> str:
    """Return the one line that says which earlier results a run replaced ('' for none)."""
    if not earlier:
        return ""
    return f"  replaced earlier {', '.join(str(p) for p in earlier)}"


def sensor_lag_s(stage, axis: str = "x") -> float:
    """Return the low-frequency lag [s] of the sensor chain of ``axis``: the Butterworth
    low-pass's group delay at DC, 1 / (2 pi f_c sin(pi / 2n)), plus the transport delay."""
    import math

    sen = stage.axes[axis].sensor
    return 1.0 / (2 * math.pi * sen.lowpass_hz * math.sin(math.pi / (2 * sen.lowpass_order))) + sen.delay_s


def sensor_gap_line(stage, raster) -> str:
    """Return the two lines that explain a feedforward scan's sensor-vs-true X gap: the sensor chain's lag."""
    sen = stage.axes["x"].sensor
    lag = sensor_lag_s(stage, "x")
    speed = 2 * raster.range_m * raster.rate_hz         # the triangle's line speed [m/s]
    order = {1: "1st", 2: "2nd", 3: "3rd"}.get(sen.lowpass_order, f"{sen.lowpass_order}th")
    return (f"  X sensor vs true: the sensor reads {lag * 1e6:.0f} us behind the motion ({sen.lowpass_hz / 1e3:g} kHz "
            f"{order}-order low-pass + {sen.delay_s * 1e6:g} us delay),\n"
            f"    {lag * speed * 1e9:.0f} nm at this {speed * 1e3:g} mm/s line speed; the feedforward aims the reading "
            f"at that lag, so 'true' is the tracking error")


def _scan_doc(args, stage, tr, out, figs) -> dict:
    """Return the --json document of a scan (today's keys, plus feedforward and ilc)."""
    res = tr.scan
    doc = {"stage": stage.name, "loop": res.loop, "rate_hz": args.rate, "lines": args.lines, "range_m": args.range,
           "shape": args.shape, "seed": args.seed, "samples": res.raster.n_samples,
           "saturated_samples": [int(v) for v in res.saturated_samples], "metrics_nm": res.metrics.to_dict_nm(),
           "out": str(out), "figures": figs, "feedforward": args.feedforward,
           "controller_arith": args.controller_arith}
    if tr.setup is not None:
        b = tr.setup.band
        doc["band_hz"] = {"pass": b.pass_hz, "stop": b.stop_hz, "reason": b.reason}
        doc["samples_per_line"] = res.raster.samples_per_line
    if args.feedforward == "ilc":
        doc["ilc"] = tr.ilc_dict()
        doc["ilc"]["learned"] = str(args.learned) if args.learned else None
        doc["ilc"]["replayed"] = tr.ilc is None
    return doc


def _print_scan(args, stage, tr, doc) -> None:
    """Print the human-readable summary of a scan."""
    res, m = tr.scan, doc["metrics_nm"]
    r = res.raster
    ff = "" if args.feedforward == "none" else f", feedforward {args.feedforward}"
    print(f"{res.loop}-loop raster on {stage.name}: {r.lines} lines x {r.range_m * 1e6:g} um at {r.rate_hz:g} Hz "
          f"({r.n_samples} samples, lines {r.pitch_m * 1e9:.1f} nm apart, {args.shape}{ff})")
    if doc.get("loop_stable") is False:
        print(f"  the loop is UNSTABLE on this stage (spectral radius {doc['loop_spectral_radius']:.5g}, "
              f"x{doc['loop_growth_per_line']:.3g} per line): run with --allow-unstable")
    print(f"  window: X reference in the central {r.central_fraction * 100:g} % ({m['samples_used']} samples)")
    if tr.setup is not None:
        spl = r.samples_per_line
        whole = "a whole number" if abs(spl - round(spl)) < 1e-9 else "not a whole number: learned per phase bin"
        print(f"  band of the inverse: flat to {doc['band_hz']['pass']:.0f} Hz, 0 at {doc['band_hz']['stop']:.0f} Hz "
              f"({doc['band_hz']['reason']}); {spl:.2f} samples per line ({whole})")
    if "ilc" in doc:
        _print_ilc(doc["ilc"])
    print(f"  {'[nm]':28s} {'sensor':>9s} {'true':>9s}")
    rows = [("Y line RMS (Table 1)", "y_line_rms"), ("Y line peak", "y_peak"),
            ("Y vs reference RMS", "y_ref_rms"), ("Y vs reference peak", "y_ref_peak"),
            ("X tracking RMS", "x_rms"), ("X tracking peak", "x_peak")]
    for label, key in rows:
        print(f"  {label:28s} {m[key + '_measured_nm']:9.2f} {m[key + '_true_nm']:9.2f}")
    if args.feedforward != "none":
        print(sensor_gap_line(stage, r))
    sat = res.saturated_samples
    if sat.sum():
        print(f"  actuator saturated: {int(sat[0])} samples on X, {int(sat[1])} on Y")
    figs = doc["figures"]
    print(f"  wrote {doc['out']}" + (f", {figs[0]}, {figs[1]}" if figs else "")
          + (f", {doc['ilc']['learned']}" if doc.get("ilc", {}).get("learned") and not doc["ilc"]["replayed"] else ""))
    if doc["replaced"]:
        print(replaced_line(doc["replaced"]))


def _print_ilc(rec: dict) -> None:
    """Print the learning record: the convergence check, the error per iteration, the stop reason."""
    if rec.get("replayed"):
        print(f"  ILC: replayed the learned signal {rec['learned']} ({rec.get('iterations', '?')} iterations learned)")
        return
    c = rec["convergence"]
    print(f"  ILC convergence check ||Q (I - beta L P)||: {c['nominal']:.2f} on the model, {c['worst']:.2f} worst "
          f"on the +-10 % spread (at {c['worst_hz']:.0f} Hz): {'monotone' if c['monotone'] else 'NOT monotone'}")
    for i, h in enumerate(rec["error_history_nm"]):
        print(f"    iteration {i}: measured X vs aim {h['x']:.2f} nm, Y line {h['y']:.2f} nm "
              f"(repeatable {h['x_repeatable']:.2f} / {h['y_repeatable']:.2f} nm)")
    print(f"  ILC: {rec['stop_reason']}")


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
    p.add_argument("--shape", choices=SHAPES, default="triangle",
                   help="X waveform: triangle, smoothed, rounded (turnarounds as wide as the feedforward's band), sine")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--lead-in", type=float, default=0.05, metavar="S",
                   help="approach from rest to the start corner and hold, in s, before the raster (default 0.05)")
    p.add_argument("--disable", action="append", metavar="EFFECT",
                   help="switch a simulator effect off (repeatable or comma-separated: hysteresis, creep, ...)")
    add_allow_unstable(p)
    p.add_argument("--controller-arith", default="float64", choices=["float64", "q31", "q15"],
                   help="run the controller in the loop as float64 (default) or as the exact integer step of "
                        "export-c --arith q31|q15 (16-bit converter codes in and out)")
    p.add_argument("--dither-mv", type=float, default=None, metavar="RMS",
                   help="add the drift monitor's drive dither (RMS mV per axis, as the RT loop's --dither-mv) so "
                        "that `nanoscan check` can read the scan's .npz (closed loop, --feedforward none)")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="FILE.npz",
                   help=f"NPZ file of the time series, figures <stem>_raster.png and <stem>_traces.png beside it "
                        f"(default {DEFAULT_OUT} in the current directory; an earlier scan there is replaced, and said)")
    p.add_argument("--no-plots", action="store_true", help="do not write the figures")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--feedforward", choices=("none", "inversion", "ilc"), default="none",
                   help="none (feedback only, default), inversion (model inverse), ilc (learned over repeated scans)")
    p.add_argument("--iterations", type=int, default=None, metavar="N",
                   help="ILC iteration cap (default 10; 0 with --learned FILE: replay it)")
    p.add_argument("--learned", default=None, metavar="FILE",
                   help="learned-signal NPZ: reused if it exists (refused for another scan), written after learning")
    p.add_argument("--model", default=None, metavar="MODEL.json",
                   help="identified model for the feedforward (default: the controller's meta.source)")
    p.add_argument("--frf", default=None, metavar="FRF.csv",
                   help="FRF data whose fit error and coherence limit the band (default: the model's meta.source)")
    p.add_argument("--injection", choices=("plant", "reference"), default="plant",
                   help="feedforward at the plant input (default) or at the loop reference")
    p.set_defaults(func=_scan)
