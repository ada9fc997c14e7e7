"""``nanoscan image STAGE --controller C|none --sample SPEC --scan raster|spiral|lissajous --out DIR``.

Simulates a scan of a sample and writes, per image (``trace``/``retrace`` of a raster, ``image``
of a spiral or Lissajous scan, and ``ideal``), a Gwyddion Simple Field file (``.gsf``), a PNG
with scale bar and colour bar and an ``.npz``, plus ``image.json`` with the figures of merit
(``rms_height_error_nm``, ``distortion_nm``, ``trace_retrace_shift_nm``, ``pixels``,
``frame_time_s``). Every input is checked before the work; bad input is one line, exit 2,
and nothing is written.

The library is imported lazily, inside the command: ``nanoscan --help`` loads every CLI module
and must start without scipy, the simulator and python-control.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

from nanoscan.errors import ConfigError
from nanoscan.cli.scan import add_allow_unstable
from nanoscan.scan.trajectory import SHAPES as RASTER_SHAPES

SCANS = ("raster", "spiral", "lissajous")
FEEDFORWARD = ("none", "inversion", "ilc")
#: Default line rate: the paper's 100 Hz raster (Sec. 6).
DEFAULT_RATE_HZ = 100.0


def frame_time_of(rate_hz, frame_time_s, pixels: int) -> float:
    """Return the frame time [s] from ``--frame-time`` or ``--rate`` (pixels lines at rate_hz).

    Parameters
    ----------
    rate_hz : float or None
        Line rate [Hz] (None: the default 100 Hz).
    frame_time_s : float or None
        Frame time [s]; wins over ``rate_hz``.
    pixels : int
        Lines per frame.

    Returns
    -------
    float

    Raises
    ------
    ConfigError
        A rate or frame time that is not a finite number > 0.
    """
    if frame_time_s is not None:
        if not (math.isfinite(frame_time_s) and frame_time_s > 0):
            raise ConfigError(f"--frame-time must be a time > 0 s; got {frame_time_s:g}")
        return float(frame_time_s)
    rate = DEFAULT_RATE_HZ if rate_hz is None else rate_hz
    if not (math.isfinite(rate) and rate > 0):
        raise ConfigError(f"--rate must be a line rate > 0 Hz; got {rate:g}")
    return pixels / rate


def scan_kind(scan: str, spiral_velocity: str) -> str:
    """Return the trajectory kind of ``--scan`` and ``--spiral-velocity``.

    Parameters
    ----------
    scan : {"raster", "spiral", "lissajous"}
    spiral_velocity : {"angular", "linear"}

    Returns
    -------
    str
        One of ``nanoscan.image.trajectories.KINDS``.
    """
    if scan == "spiral":
        return "spiral-cav" if spiral_velocity == "angular" else "spiral-clv"
    return scan


def load_feedforward_model(feedforward: str, model_path, scan: str, controller):
    """Return the identified model ``--feedforward inversion|ilc`` needs (None for ``none``).

    Parameters
    ----------
    feedforward : {"none", "inversion", "ilc"}
    model_path : str or None
        ``--model``.
    scan : str
        ``--scan``.
    controller : Controller or None
        The loaded ``--controller``.

    Returns
    -------
    control.StateSpace or None

    Raises
    ------
    ConfigError
        Feedforward without ``--model``, without a controller, or on a non-raster scan.
    """
    if feedforward == "none":
        return None
    if scan != "raster":
        raise ConfigError(f"--feedforward {feedforward} needs --scan raster (nanoscan.track learns rasters); "
                          f"got --scan {scan}")
    if controller is None:
        raise ConfigError(f"--feedforward {feedforward} needs a closed loop: give --controller FILE")
    if not model_path:
        raise ConfigError(f"--feedforward {feedforward} needs the identified model: --model model.json "
                          f"(from nanoscan identify)")
    from nanoscan.formats.lti_json import load as load_lti   # imported lazily (module docstring)

    return load_lti(model_path)


def _inputs(args) -> list:
    from nanoscan.image.spec import split_spec   # imported lazily (module docstring)

    paths = [args.stage, args.controller, args.model]
    kind, path, _ = split_spec(args.sample)
    if kind == "file":
        paths.append(path)
    return [p for p in paths if p and Path(p).exists()]


def _prepare(args):
    """Check every input and load what the run needs; raise before anything is written."""
    # imported lazily (module docstring)
    from nanoscan.formats import check_outputs
    from nanoscan.image.samples import MAP_MARGIN, MAP_NODES
    from nanoscan.image.spec import parse_sample
    from nanoscan.image.trajectories import make_trajectory
    from nanoscan.cli.scan import load_controller_arg, parse_effects
    from nanoscan.stage import load as load_stage

    T = frame_time_of(args.rate, args.frame_time, args.pixels)
    stage = load_stage(args.stage)
    traj = make_trajectory(scan_kind(args.scan, args.spiral_velocity), T, args.pixels, args.range, stage.fs_hz,
                           shape=args.shape)
    sample = parse_sample(args.sample, MAP_MARGIN * args.range, args.range / MAP_NODES,
                          map_min_extent_m=args.range)
    ctrl = load_controller_arg(args.controller)
    if args.ideal and args.feedforward != "none":
        raise ConfigError(f"--ideal scans a perfect stage; it takes no --feedforward (got {args.feedforward})")
    model = load_feedforward_model(args.feedforward, args.model, args.scan, ctrl)
    effects = parse_effects(args.disable)
    if not (math.isfinite(args.z_noise) and args.z_noise >= 0):
        raise ConfigError(f"--z-noise must be an RMS height >= 0 m; got {args.z_noise:g}")
    check_outputs({}, _inputs(args), dirs={"--out": args.out})
    return stage, ctrl, traj, sample, effects, model


def _image(args) -> int:
    from nanoscan.cli.scan import replaced_line
    from nanoscan.image.imaging_run import run_image, save_run   # imported lazily (module docstring)

    from nanoscan.cli.scan import loop_check, loop_fields
    from nanoscan.sim import guard

    stage, ctrl, traj, sample, effects, model = _prepare(args)
    out = Path(args.out)
    earlier = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    check = None if args.ideal else loop_check(args, stage, ctrl, rate_hz=getattr(traj, "line_rate_hz", None))
    with guard.options(allow_unstable=True):                       # checked once, above
        run = run_image(stage, ctrl, traj, sample, placement=args.placement, seed=args.seed, effects=effects,
                        z_noise_m=args.z_noise, ideal=args.ideal, feedforward=args.feedforward, model=model)
    header = {"stage": stage.name, "ideal_stage": bool(args.ideal), "controller": args.controller, "sample": args.sample,
              "placement": args.placement, "feedforward": args.feedforward, "seed": args.seed}
    header.update(loop_fields(check))
    doc = save_run(run, out, header=header, with_plots=not args.no_plots)
    replaced = [name for name in earlier if name in doc["files"]]
    doc["replaced"] = [str(out / name) for name in replaced]
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(f"{traj.kind} scan of {args.sample} on {header['stage']} ({run.acquisition.loop} loop, feedforward {args.feedforward}): {traj.pixels} x "
          f"{traj.pixels} pixels over {traj.range_m * 1e6:g} um in {traj.frame_time_s:g} s "
          f"({traj.samples_per_pixel:.2f} samples per pixel), {args.placement} placement")
    for name, m in doc["images"].items():
        print(f"  {name:8s} height error {m['rms_height_error_nm']:8.2f} nm RMS, distortion "
              f"{m['distortion_nm'] if m['distortion_nm'] is None else round(m['distortion_nm'], 1)} nm")
    if doc["trace_retrace_shift_nm"] is not None:
        print(f"  trace-retrace shift {doc['trace_retrace_shift_nm']:.1f} nm")
    print(f"  wrote {out}{os.sep} ({', '.join(doc['files'])})")
    if replaced:
        print(replaced_line([f"{out}{os.sep}{name}" for name in replaced] if len(replaced) < 3
                            else [f"images in {out}{os.sep} ({len(replaced)} files)"]))
    return 0


def register(subparsers) -> None:
    """Add the ``image`` subcommand.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's subcommands.

    Returns
    -------
    None
    """
    p = subparsers.add_parser("image", help="simulate an AFM image of a sample (raster, spiral, Lissajous)",
                              description="Scan a sample on a simulated stage and write its images (.gsf, .png, "
                                          ".npz) and image.json with the figures of merit.")
    p.add_argument("stage", metavar="STAGE", help="preset name (yong2009) or stage TOML path")
    p.add_argument("--controller", default="none", metavar="FILE|none", help="controller.json or 'none' (open loop)")
    p.add_argument("--sample", default="grating:pitch=2e-6,height=20e-9", metavar="SPEC",
                   help="grating:pitch=..,duty=..,height=..,axis=x|y|xy; steps:height=..,width=..; "
                        "rough:rms=..,corr=..,seed=..; or a .gsf/.npy/.png file[:pixel=..,zscale=..] (SI units)")
    p.add_argument("--scan", choices=SCANS, default="raster")
    p.add_argument("--spiral-velocity", choices=("angular", "linear"), default="angular",
                   help="spiral at constant angular (default) or linear velocity")
    timing = p.add_mutually_exclusive_group()
    timing.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="line rate in Hz: frame time = pixels / rate (default 100)")
    timing.add_argument("--frame-time", type=float, default=None, metavar="S", help="frame time in s")
    p.add_argument("--pixels", type=int, default=128, help="image size N (N x N pixels; a raster has N lines)")
    p.add_argument("--range", type=float, default=10e-6, metavar="M", help="scan size in metres (default 10e-6)")
    p.add_argument("--placement", choices=("reference", "sensor"), default="reference",
                   help="place pixels by the reference (default, as most instruments) or the sensor reading")
    p.add_argument("--feedforward", choices=FEEDFORWARD, default="none",
                   help="raster feedforward: model inversion or ILC (nanoscan.track; needs --model)")
    p.add_argument("--model", default=None, metavar="FILE", help="identified model.json, for --feedforward")
    p.add_argument("--z-noise", type=float, default=0.0, metavar="M", help="RMS Z noise in metres (default 0)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--disable", action="append", metavar="EFFECT", help="switch a simulator effect off")
    p.add_argument("--ideal", action="store_true", help="perfect stage: the tip follows the reference exactly")
    p.add_argument("--shape", choices=RASTER_SHAPES, default=None,
                   help="raster X waveform (raster scans only): triangle (default) or smoothed; a raster curved "
                        "inside its central window (rounded at high rates, sine) is refused")
    add_allow_unstable(p)
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the image files")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG files")
    p.add_argument("--json", action="store_true", help="print image.json")
    p.set_defaults(func=_image)
