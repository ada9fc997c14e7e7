"""The report's imaging section: the paper's raster as images, open loop beside closed loop.

``report_section(stage, controller, out_dir)`` scans a calibration grating with the paper's
raster (10 um, 256 lines at 100 Hz, Sec. 6) in open and in closed loop, forms the trace and
retrace images (placed by the reference, as the instrument does) and writes one PNG of the
four images on one colour scale (two more per feedforward method when the identified model is
given), the ideal image, and a GSF file of each image.

``scans_section(stage, controller, out_dir)`` puts the raster beside the spiral and the
Lissajous scan of the same grating in the same frame time, closed loop, each placed by the
reference and by the lag-compensated sensor (small images: 64 px), with their scores
(normalized cross-correlation with the sample, height error, distortion, valid fraction),
ranked by the NCC (:func:`nanoscan.image.merit.rank`); and the pitch of a line grating
scanned the same three ways at 128 px with sensor placement (``nanoscan.image.pitch``).
"""
from __future__ import annotations

import math
from pathlib import Path

from nanoscan.image import plots
from nanoscan.image.acquire import acquire
from nanoscan.image.form import Image, form_images, raster_images
from nanoscan.image.gsf import write_gsf
from nanoscan.image.merit import figures_of_merit, rank, trace_retrace_shift_m
from nanoscan.image.pitch import image_pitch
from nanoscan.image.samples import MAP_MARGIN, MAP_NODES
from nanoscan.image.spec import parse_sample
from nanoscan.image.trajectories import make_trajectory, raster_trajectory

#: The report's sample: a 2 um-pitch, 20 nm grating with square pillars (both axes register).
REPORT_SAMPLE = "grating:pitch=2e-6,height=20e-9,axis=xy"


def _ideal_like(sample, image: Image) -> Image:
    h = sample.height_at(image.x_m[None, :], image.y_m[:, None])
    return Image(h, image.x_m, image.y_m, "ideal", image.valid | True, "ideal")


def _loop_images(stage, controller, traj, sample, pixels_x: int, seed: int, feedforward: str = "none",
                 model=None) -> tuple[dict, dict]:
    acq = acquire(stage, controller, traj, sample, seed=seed, feedforward=feedforward, model=model)
    images = raster_images(acq, "reference", pixels_x)
    merits = {k: figures_of_merit(im, sample, traj.window_m) for k, im in images.items()}
    doc = {k: m.to_dict_nm() for k, m in merits.items()}
    trs = trace_retrace_shift_m(merits["trace"], merits["retrace"])
    doc["trace_retrace_shift_nm"] = trs * 1e9 if math.isfinite(trs) else None
    return images, doc


def _scan_all(stage, runs, traj, sample, pixels_x, seed, model, out: Path):
    """Return (panels, metrics, gsf paths) of the runs [(name, controller, feedforward)]."""
    panels, metrics, files = [], {}, []
    for loop, ctrl, ff in runs:
        images, metrics[loop] = _loop_images(stage, ctrl, traj, sample, pixels_x, seed, ff, model)
        label = f"{loop.split('+')[0]} loop" + (f" + {ff}" if ff != "none" else "")
        for name, im in images.items():
            m = metrics[loop][name]
            panels.append((im, f"{label}, {name}\nheight error {m['rms_height_error_nm']:.1f} nm RMS, "
                               f"distortion {m['distortion_nm']:.0f} nm"))
            files.append(str(write_gsf(out / f"{loop.replace('+', '_')}_{name}.gsf", im.height_m, *im.size_m,
                                       title=f"{label} {name}")))
    return panels, metrics, files


def report_section(stage, controller, out_dir, *, sample_spec: str = REPORT_SAMPLE, rate_hz: float = 100.0,
                   lines: int = 256, range_m: float = 10e-6, pixels_x: int = 128, seed: int = 0, model=None,
                   feedforward: tuple = ("ilc",)) -> dict:
    """Return the imaging section of the report after writing its figures into ``out_dir``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.formats.Controller
        The closed-loop controller (the open loop is scanned too).
    out_dir : str or Path
        Directory for ``images.png`` (open/closed x trace/retrace), ``ideal.png`` and the
        ``{open,closed,closed_ilc,...}_{trace,retrace}.gsf`` files.
    sample_spec : str
        Sample SPEC (default a 2 um, 20 nm pillar grating).
    rate_hz, lines, range_m : float, int, float
        The raster (default the paper's: 100 Hz, 256 lines, 10 um).
    pixels_x : int
        Pixels per line (128: 1.56 samples per pixel at 100 Hz and 40 kHz).
    seed : int
        Simulator noise seed.
    model : control.StateSpace, optional
        Identified 2x2 model (``nanoscan.formats.lti_json.load("model.json")``); when given, the closed loop
        with each ``feedforward`` method (``nanoscan.track``) is shown beside the others.
    feedforward : tuple of str
        Feedforward methods shown when ``model`` is given ("inversion", "ilc").

    Returns
    -------
    dict
        ``{"title", "caption", "figures": {"images": path, "ideal": path}, "files": [gsf paths],
        "metrics": {"open": {...}, "closed": {...}, ["closed+ilc": {...}]}, "settings": {...}}``;
        metrics per loop:
        ``trace`` and ``retrace`` (``rms_height_error_nm``, ``distortion_nm``, ``shift_x_nm``,
        ``shift_y_nm``, ``window_nm``) and ``trace_retrace_shift_nm``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    traj = raster_trajectory(lines / rate_hz, lines, range_m, stage.fs_hz)
    sample = parse_sample(sample_spec, MAP_MARGIN * range_m, range_m / MAP_NODES)
    runs = [("open", None, "none"), ("closed", controller, "none")]
    runs += [(f"closed+{ff}", controller, ff) for ff in (feedforward if model is not None else ())]
    panels, metrics, files = _scan_all(stage, runs, traj, sample, pixels_x, seed, model, out)
    ideal = _ideal_like(sample, panels[0][0])
    figs = {"images": str(plots.plot_panels(panels, out / "images.png",
                                            suptitle=f"{range_m * 1e6:g} um, {lines} lines at {rate_hz:g} Hz")),
            "ideal": str(plots.plot_image(ideal, out / "ideal.png", title="the sample (ideal image)"))}
    caption = (f"A {sample_spec} sample scanned with the paper's raster ({range_m * 1e6:g} um, {lines} lines at "
               f"{rate_hz:g} Hz), pixels placed at the reference position. Open loop: hysteresis and creep bend and "
               f"offset the image; closed loop: the lag of the X loop shifts trace and retrace in opposite directions.")
    return {"title": "Images of a calibration grating", "caption": caption, "figures": figs, "files": files,
            "metrics": metrics, "settings": {"sample": sample_spec, "rate_hz": rate_hz, "lines": lines,
                                             "range_m": range_m, "pixels_x": pixels_x, "seed": seed,
                                             "placement": "reference", "frame_time_s": traj.frame_time_s}}


#: The scans compared in the report, and the pitch sample (a line grating: its lines cross X).
REPORT_SCANS = ("raster", "spiral-cav", "lissajous")
PITCH_SAMPLE = "grating:pitch=2e-6,height=20e-9,axis=x"
PLACEMENT_ORDER = ("reference", "sensor")


def _scan_images(stage, controller, kind: str, sample, frame_time_s: float, pixels: int, range_m: float, seed: int):
    """Return ({placement: Image}, {placement: FiguresOfMerit}, trajectory) of one closed-loop scan."""
    traj = make_trajectory(kind, frame_time_s, pixels, range_m, stage.fs_hz)
    acq = acquire(stage, controller, traj, sample, seed=seed)
    images = {pl: next(iter(form_images(acq, pl).values())) for pl in PLACEMENT_ORDER}
    return images, {pl: figures_of_merit(im, sample, traj.window_m) for pl, im in images.items()}, traj


def _pitches(stage, controller, range_m: float, pixels: int, seed: int, rate_hz: float) -> dict:
    """Return {scan: {placement: Pitch.to_dict() + error_percent}} of the line grating at ``pixels`` px."""
    sample = parse_sample(PITCH_SAMPLE, MAP_MARGIN * range_m, range_m / MAP_NODES)
    nominal = sample.period_m[0]
    out = {}
    for kind in REPORT_SCANS:
        images, _, traj = _scan_images(stage, controller, kind, sample, pixels / rate_hz, pixels, range_m, seed)
        out[kind] = {}
        for pl, im in images.items():
            p = image_pitch(im, sample, traj.window_m)
            out[kind][pl] = None if p is None else {**p.to_dict(), "error_percent": (p.pitch_m / nominal - 1) * 100,
                                                   "sigma_percent": p.sigma_m / nominal * 100}
    return out


def scans_section(stage, controller, out_dir, *, sample_spec: str = REPORT_SAMPLE, rate_hz: float = 100.0,
                  pixels: int = 64, pitch_pixels: int = 128, range_m: float = 10e-6, seed: int = 0) -> dict:
    """Return the raster / spiral / Lissajous comparison of the report after drawing its figure in ``out_dir``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.formats.Controller
        The closed loop every scan runs in.
    out_dir : str or Path
        Directory for ``scans.png`` (scans side by side, reference and sensor placement).
    sample_spec : str
        The imaged sample (default the report's pillar grating).
    rate_hz : float
        Line rate of the raster; every scan takes the raster's frame time, ``pixels / rate_hz``.
    pixels, pitch_pixels : int
        Image size of the comparison (64) and of the pitch scans (128: the issue's case).
    range_m : float
    seed : int

    Returns
    -------
    dict
        ``{"figure": path, "metrics": {scan: {placement: figures in nm}}, "ranking": ["scan/placement", ...]
        (best first, by NCC), "pitch": {scan: {placement: {pitch_m, sigma_m, edges, rows, error_percent,
        sigma_percent}}}, "settings": {...}}``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sample = parse_sample(sample_spec, MAP_MARGIN * range_m, range_m / MAP_NODES)
    frame_time_s = pixels / rate_hz
    images, merits = {}, {}
    for kind in REPORT_SCANS:
        ims, ms, _ = _scan_images(stage, controller, kind, sample, frame_time_s, pixels, range_m, seed)
        for pl in PLACEMENT_ORDER:
            images[f"{kind}/{pl}"], merits[f"{kind}/{pl}"] = ims[pl], ms[pl]
    order = rank(merits)
    panels = []
    for pl in PLACEMENT_ORDER:                      # one row a placement, one column a scan
        for kind in REPORT_SCANS:
            key = f"{kind}/{pl}"
            m = merits[key].to_dict_nm()
            panels.append((images[key], f"{kind}, {pl} placement: #{order.index(key) + 1}\nNCC {m['ncc_registered']:.3f}, "
                                        f"height {m['rms_height_error_nm']:.1f} nm, distortion {m['distortion_nm']:.0f} nm"))
    fig = plots.plot_panels(panels, out / "scans.png", columns=len(REPORT_SCANS),
                            suptitle=f"closed loop, {pixels} px, {frame_time_s:g} s a frame; # = rank by NCC")
    metrics = {kind: {pl: merits[f"{kind}/{pl}"].to_dict_nm() for pl in PLACEMENT_ORDER} for kind in REPORT_SCANS}
    return {"figure": str(fig), "metrics": metrics, "ranking": order,
            "pitch": _pitches(stage, controller, range_m, pitch_pixels, seed, rate_hz),
            "settings": {"sample": sample_spec, "pitch_sample": PITCH_SAMPLE, "pixels": pixels,
                         "pitch_pixels": pitch_pixels, "frame_time_s": frame_time_s, "rate_hz": rate_hz,
                         "range_m": range_m, "seed": seed, "loop": "closed"}}
