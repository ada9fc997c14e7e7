"""The report's imaging section: the paper's raster as images, open loop beside closed loop.

``report_section(stage, controller, out_dir)`` scans a calibration grating with the paper's
raster (10 um, 256 lines at 100 Hz, Sec. 6) in open and in closed loop, forms the trace and
retrace images (placed by the reference, as the instrument does) and writes one PNG of the
four images on one colour scale (two more per feedforward method when the identified model is
given), the ideal image, and a GSF file of each image.
"""
from __future__ import annotations

import math
from pathlib import Path

from nanoscan.image import plots
from nanoscan.image.acquire import acquire
from nanoscan.image.form import Image, raster_images
from nanoscan.image.gsf import write_gsf
from nanoscan.image.merit import figures_of_merit, trace_retrace_shift_m
from nanoscan.image.samples import MAP_MARGIN, MAP_NODES
from nanoscan.image.spec import parse_sample
from nanoscan.image.trajectories import raster_trajectory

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
    controller : nanoscan.controller.Controller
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
        Identified 2x2 model (``nanoscan.lti.load("model.json")``); when given, the closed loop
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
    traj = raster_trajectory(lines / rate_hz, lines, range_m, stage.fs)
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
