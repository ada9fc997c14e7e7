"""``nanoscan stage ...``: show a stage, write its exact FRF, dump a preset to edit."""
from __future__ import annotations

import json
import math
import sys
import warnings

import numpy as np

from nanoscan import progress
from nanoscan.formats import AXES
from nanoscan.formats.files import check_outputs, write_text_atomic
from nanoscan.formats.frf_csv import FRF, write_frf_csv
from nanoscan.stage.loader import TEMPLATE_NAME, dumps, dumps_sourced, dumps_template, load, presets
from nanoscan.stage.model import Stage
from nanoscan.stage.summary import stage_summary  # noqa: F401  (nanoscan.cli.stage.stage_summary stays importable)
from nanoscan.errors import ArgumentError


def _show(args) -> int:
    stage = load(args.stage)
    s = stage_summary(stage)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"stage {s['name']}: {s['description']}")
    print(f"  source: {s['source']}")
    c = s["converters"]
    print(f"  converters: {c['bits']} bit, +-{c['range_v']:g} V, {c['sample_rate_hz'] / 1e3:g} kHz, "
          f"{c['computation_delay_samples']} sample computation delay")
    for ax in AXES:
        a = s["axes"][ax]
        modes = ", ".join(f"{f / 1e3:.3f} kHz (zeta {z:.4f})" for f, z in zip(s["modes_hz"][ax], s["damping"][ax]))
        print(f"  axis {ax}: {a['drive']} drive, gain {a['amplifier_gain']:g}, bias {a['bias_v']:g} V, "
              f"actuator {a['v_range'][0]:g}..{a['v_range'][1]:g} V (u in {a['u_range_v'][0]:.2f}..{a['u_range_v'][1]:.2f} V), "
              f"travel {a['travel_m'] * 1e6:g} um")
        print(f"    modes excited by u_{ax}: {modes}")
        print(f"    DC gain v_{ax}/u_{ax} = {s['dc_gain'][ax + ax]:.4f} V/V")
        print(f"    sensor: {a['sensor_gain_m_per_v'] * 1e6:g} um/V, low-pass {a['sensor_lowpass_hz'] / 1e3:g} kHz, "
              f"delay {a['sensor_delay_s'] * 1e6:g} us, noise {a['noise_m_per_rthz'] * 1e12:.1f} pm/rtHz "
              f"({a['noise_sigma_m'] * 1e9:.2f} nm RMS at fs/2)")
        print(f"    hysteresis {a['hysteresis_loop_width'] * 100:g} % of span, creep {a['creep_per_decade'] * 100:g} %/decade, "
              f"drift {a['drift_rate_m_per_s'] * 1e9:g} nm/s")
    cc = {k: "none (no coupling)" if v is None else f"{v:.1f} dB" for k, v in s["cross_coupling_db_100hz"].items()}
    print(f"  cross-coupling at 100 Hz: |G_yx/G_xx| = {cc['yx']}, |G_xy/G_yy| = {cc['xy']}")
    return 0


def _positive(name):
    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise ArgumentError(f"--{name} must be a number; got {text!r}") from None
        if not math.isfinite(v) or v <= 0:
            raise ArgumentError(f"--{name} must be a finite number > 0; got {text}")
        return v
    return conv


def _frf(args) -> int:
    fmin, fmax = _positive("fmin")(args.fmin), _positive("fmax")(args.fmax)
    if not fmin < fmax:
        raise ArgumentError(f"--fmax must exceed --fmin = {fmin:g}; got {fmax:g}")
    if not 2 <= args.points <= 1_000_000:
        raise ArgumentError(f"--points must be in [2, 1000000]; got {args.points}")
    check_outputs({"--out": args.out}, inputs=[args.stage])
    stage = load(args.stage)
    f = np.geomspace(fmin, fmax, args.points)
    with progress.task(f"stage FRF of {stage.name} at {args.points} frequencies"):
        frf = FRF(freq_hz=f, G=stage.frf(f), meta={"stage": stage.name})
    write_frf_csv(args.out, frf, form=args.form, comments=[f"exact FRF of stage {stage.name} ({stage.source})"])
    print(f"wrote {args.out}: {args.points} points, {fmin:g}..{fmax:g} Hz")
    return 0


def _dump(args) -> int:
    check_outputs({"--out": args.out}, inputs=[args.stage])
    stage = load(args.stage)
    if args.plain:
        text = dumps(stage)
    else:
        from_preset = str(args.stage) in presets()
        name = args.name or (TEMPLATE_NAME if from_preset else stage.name)
        text = dumps_template(stage, name=name)
        if not from_preset and not args.name:
            text = text.replace(f'description = "describe your stage here (values from {stage.name})"',
                                f"description = {json.dumps(stage.description)}", 1)
    if args.out:
        write_text_atomic(args.out, text, what="--out")
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


def _from_model(args) -> int:
    check_outputs({"--out": args.out}, inputs=[args.model, args.settings])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        stage = Stage.from_model(args.model, args.settings)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    write_text_atomic(args.out, dumps_sourced(stage), what="--out")
    fit = stage.provenance["fit"]
    err = max(fit["rel_error"].values())
    print(f"wrote {args.out}: {len(stage.modes)} modes ({', '.join(f'{f:.1f}' for f in fit['modes_hz'])} Hz), "
          f"delay x {fit['delay_s']['x'] * 1e6:.2f} us, y {fit['delay_s']['y'] * 1e6:.2f} us, "
          f"worst misfit {100 * err:.2f} % of a channel's peak")
    return 0


def register(sub) -> None:
    """Add the ``stage`` command group to the CLI."""
    p = sub.add_parser("stage", help="show a stage, write its exact FRF, dump a preset",
                       description=f"Stage descriptions: built-in presets ({', '.join(presets())}) or TOML files (docs/stage-format.md).")
    ssub = p.add_subparsers(dest="stage_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    show = ssub.add_parser("show", help="modes, gains, cross-coupling, drive and sensor settings")
    show.add_argument("stage", metavar="PRESET|FILE")
    show.add_argument("--json", action="store_true", help="print JSON")
    show.set_defaults(func=_show)

    frf = ssub.add_parser("frf", help="write the exact 2x2 FRF as CSV (docs/frf-format.md)")
    frf.add_argument("stage", metavar="PRESET|FILE")
    frf.add_argument("--out", required=True, help="output CSV")
    frf.add_argument("--fmin", default="10", help="lowest frequency [Hz] (default 10)")
    frf.add_argument("--fmax", default="10000", help="highest frequency [Hz] (default 10000)")
    frf.add_argument("--points", type=int, default=2000, help="log-spaced points (default 2000)")
    frf.add_argument("--form", choices=("reim", "dbdeg"), default="reim", help="column form (default reim)")
    frf.set_defaults(func=_frf)

    dump = ssub.add_parser("dump", help="print a stage (e.g. a preset) as a commented TOML template, to start your own",
                           description="Write a stage as TOML with every key's unit, range and meaning in a comment. "
                                       f"A preset gets the placeholder name {TEMPLATE_NAME!r}; the file loads as it is.")
    dump.add_argument("stage", metavar="PRESET|FILE")
    dump.add_argument("--out", help="write to this file instead of stdout")
    dump.add_argument("--name", help=f"name to write (default {TEMPLATE_NAME!r} for a preset, the stage's own for a file)")
    dump.add_argument("--plain", action="store_true", help="plain TOML without comments, name kept (the former output)")
    dump.set_defaults(func=_dump)

    fm = ssub.add_parser("from-model", help="build a stage TOML from an identified model.json and settings",
                         description="Stage.from_model: the identified 2x2 model (nanoscan identify --out model.json) "
                                     "plus converter, actuator and sensor settings (a small TOML; absent keys take "
                                     "stated defaults) -> a stage description with the source of every value "
                                     "(docs/stage-format.md).")
    fm.add_argument("model", metavar="MODEL.json")
    fm.add_argument("--settings", metavar="S.toml", help="settings TOML (default: all defaults)")
    fm.add_argument("--out", required=True, help="stage TOML to write")
    fm.set_defaults(func=_from_model)
