"""One imaging run: trajectory -> acquisition -> images -> figures of merit, and its files.

``run_image`` does the work and returns an :class:`ImageRun`; ``save_run`` writes, per image,
``<name>.gsf``, ``<name>.png`` (scale bar, colour bar), ``<name>.npz``, plus ``ideal.*`` and
``image.json`` with the figures of merit, into a directory, all or nothing (the files are
written into a staging directory and swapped in as a set: ``nanoscan.formats.run_set``).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nanoscan import progress
from nanoscan.formats import atomic_path, jsonable, run_set, write_json_atomic
from nanoscan.image import plots as image_plots
from nanoscan.image.acquire import Acquisition, acquire, ideal_acquisition
from nanoscan.image.form import VALID_RADIUS_PX, Image, form_images, ideal_image
from nanoscan.errors import ConfigError
from nanoscan.image.gsf import write_gsf
from nanoscan.image.merit import FiguresOfMerit, figures_of_merit, rank, trace_retrace_shift_m
from nanoscan.image.pitch import image_pitch
from nanoscan.image.samples import Sample
from nanoscan.image.trajectories import Trajectory
from nanoscan.sim.guard import options as guard_options, require_stable

IMAGE_FORMAT = "nanoscan.image/1"
#: Names a run directory of ``nanoscan image`` owns (replaced by the next run).
OWNED = ("*.gsf", "*.png", "*.npz", "image.json")
#: An image whose samples cover less than this fraction of its pixels is refused (our choice: half;
#: a spiral's disc covers pi / 4 = 79 % of its square).
MIN_VALID_FRACTION = 0.5


@dataclass(frozen=True, eq=False)
class ImageRun:
    """The result of :func:`run_image`.

    Attributes
    ----------
    trajectory : Trajectory
    acquisition : Acquisition
    sample : Sample
    images : dict of Image
        {"trace", "retrace"} (raster) or {"image"}.
    ideal : Image
        The sample at the pixel centres.
    merits : dict of FiguresOfMerit
        One per image.
    trace_retrace_shift_m : float
        NaN where there is no retrace.
    pitches : dict
        Image name -> :class:`nanoscan.image.pitch.Pitch` on a line grating (else None).
    """

    trajectory: Trajectory
    acquisition: Acquisition
    sample: Sample
    images: dict
    ideal: Image
    merits: dict
    trace_retrace_shift_m: float
    stability: object = None       # nanoscan.sim.guard.LoopCheck of the closed loop (None: open loop or ideal)
    pitches: dict | None = None    # image name -> nanoscan.image.pitch.Pitch on a line grating (else None)

    @property
    def main(self) -> str:
        """Return the name of the image the top-level figures describe ("trace" or "image")."""
        return "trace" if "trace" in self.images else "image"

    def summary_nm(self) -> dict:
        """Return the figures of merit in nm, as ``image.json`` holds them."""
        m = self.merits[self.main].to_dict_nm()
        t = self.trajectory
        trs = self.trace_retrace_shift_m
        return {"rms_height_error_nm": m["rms_height_error_nm"], "distortion_nm": m["distortion_nm"],
                "trace_retrace_shift_nm": trs * 1e9 if math.isfinite(trs) else None, "pixels": t.pixels,
                "frame_time_s": t.frame_time_s, "scan": t.kind, "loop": self.acquisition.loop,
                "range_m": t.range_m, "window_nm": m["window_nm"], "samples_per_pixel": t.samples_per_pixel,
                "images": {name: f.to_dict_nm() for name, f in self.merits.items()},
                "valid_fraction": m["valid_fraction"], "ncc_registered": m["ncc_registered"],
                "ranking": rank(self.merits), **self._pitch_keys()}

    def _pitch_keys(self) -> dict:
        """Return ``pitch_m`` and ``pitch_sigma_m`` of the main image (None off a line grating)."""
        p = (self.pitches or {}).get(self.main)
        return {"pitch_m": p.pitch_m if p else None, "pitch_sigma_m": p.sigma_m if p else None,
                "pitches_m": {k: (v.to_dict() if v else None) for k, v in (self.pitches or {}).items()}}


def run_image(stage, controller, traj: Trajectory, sample: Sample, *, placement: str = "reference",
              seed: int = 0, effects=None, z_noise_m: float = 0.0, ideal: bool = False, feedforward: str = "none",
              model=None, allow_unstable: bool | None = None) -> ImageRun:
    """Return the :class:`ImageRun` of scanning ``sample`` along ``traj``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage or None
        None only with ``ideal=True``.
    controller : None or nanoscan.formats.Controller
    traj : Trajectory
    sample : Sample
    placement : {"reference", "sensor"}
        Where the samples are put in the image.
    seed : int
    effects : dict, optional
        Simulator effects.
    z_noise_m : float
        RMS Z noise [m].
    ideal : bool
        Perfect stage (position = reference) instead of the simulation.
    feedforward : {"none", "inversion", "ilc"}
        Feedforward of a raster (``nanoscan.track``); needs ``model``.
    model : control.StateSpace, optional
        Identified 2x2 model for the feedforward.
    allow_unstable : bool, optional
        Scan even when the closed loop is unstable on ``stage`` (``nanoscan.sim.guard``;
        default: as ``guard.options`` sets, else False).

    Returns
    -------
    ImageRun

    Raises
    ------
    UnstableLoopError
        The loop is unstable on ``stage``, checked before anything is simulated.
    """
    with progress.task(f"acquire a {traj.kind} frame of {traj.pixels} x {traj.pixels} pixels"):
        check = None
        if ideal:
            acq = ideal_acquisition(traj, sample, z_noise_m=z_noise_m, seed=seed)
        else:
            check = require_stable(stage, controller, allow_unstable=allow_unstable)
            with guard_options(allow_unstable=True):      # checked once, here
                acq = acquire(stage, controller, traj, sample, seed=seed, effects=effects, z_noise_m=z_noise_m,
                              feedforward=feedforward, model=model)
    with progress.task("form the images and their figures of merit"):
        images = form_images(acq, placement)
        check_coverage(images, traj)
        merits = {name: figures_of_merit(im, sample, traj.window_m) for name, im in images.items()}
        pitches = {name: image_pitch(im, sample, traj.window_m) for name, im in images.items()}
    trs = trace_retrace_shift_m(merits["trace"], merits["retrace"]) if "retrace" in merits else math.nan
    return ImageRun(traj, acq, sample, images, ideal_image(sample, traj.range_m, traj.pixels), merits, trs, check,
                    pitches)


def check_coverage(images: dict, traj: Trajectory, minimum: float = MIN_VALID_FRACTION) -> None:
    """Raise a one-line ConfigError when an image's samples cover less than ``minimum`` of its pixels."""
    for name, im in images.items():
        if im.valid_fraction < minimum:
            what = "image" if name == "image" else f"{name} image"
            raise ConfigError(f"the {traj.kind} scan's samples cover {im.valid_fraction:.1%} of the {what}'s "
                              f"{im.valid.size} pixels (a sample within {VALID_RADIUS_PX:g} pixel of the centre), "
                              f"below the {minimum:.0%} an image needs; use fewer --pixels or a longer --frame-time")


def save_image_npz(image: Image, path) -> Path:
    """Write ``image`` (heights, pixel centres, validity) to ``path`` as NPZ, atomically; return the path.

    Parameters
    ----------
    image : Image
    path : str or Path

    Returns
    -------
    Path
        Arrays ``height_m``, ``x_m``, ``y_m``, ``valid`` and ``meta`` (JSON text).
    """
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, height_m=image.height_m, x_m=image.x_m, y_m=image.y_m, valid=image.valid,
                                meta=np.array(json.dumps({"format": IMAGE_FORMAT, "title": image.title,
                                                          "placement": image.placement})))
    return Path(path)


def _write_one(image: Image, folder: Path, name: str, caption: str, plots) -> list:
    wx, wy = image.size_m
    files = [write_gsf(folder / f"{name}.gsf", image.height_m, wx, wy, title=caption,
                       x_offset_m=float(image.x_m[0] - image.pixel_m[0] / 2),
                       y_offset_m=float(image.y_m[0] - image.pixel_m[1] / 2)),
             save_image_npz(image, folder / f"{name}.npz")]
    if plots is not None:
        files.append(plots.plot_image(image, folder / f"{name}.png", title=caption))
    return files


def save_run(run: ImageRun, out_dir, *, header: dict | None = None, with_plots: bool = True) -> dict:
    """Write the files of ``run`` into ``out_dir`` (all or nothing); return the image.json document.

    Parameters
    ----------
    run : ImageRun
    out_dir : str or Path
    header : dict, optional
        Extra keys for ``image.json`` (stage, controller, sample spec, ...).
    with_plots : bool
        Write the PNG files (matplotlib).

    Returns
    -------
    dict
        The ``image.json`` content; ``files`` lists the names written.
    """
    plots = image_plots if with_plots else None
    doc = {"format": IMAGE_FORMAT, **(header or {}), **run.summary_nm()}
    loop = run.acquisition.loop
    names = []
    with run_set(out_dir, owned=OWNED) as tmp, progress.task("write the images", total=len(run.images) + 1,
                                                             unit="images") as t:
        for name, im in run.images.items():
            cap = f"{run.trajectory.kind} {name}, {loop} loop, {run.images[name].placement} placement"
            names += [p.name for p in _write_one(im, tmp, name, cap, plots)]
            t.advance()
        names += [p.name for p in _write_one(run.ideal, tmp, "ideal", "ideal image (the sample)", plots)]
        doc["files"] = sorted(names + ["image.json"])
        write_json_atomic(tmp / "image.json", jsonable(doc))
    return doc
