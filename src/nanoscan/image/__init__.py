"""Simulated AFM images: samples, scans, image formation, figures of merit, Gwyddion files.

The data flow (``docs/imaging.md``)::

    sample = parse_sample("grating:pitch=2e-6,height=20e-9", extent_m, pixel_m)
    traj = make_trajectory("raster", frame_time_s, pixels, range_m, stage.fs_hz)   # or spiral-cav,
    acq = acquire(stage, controller, traj, sample)                              # spiral-clv, lissajous
    images = form_images(acq, placement="reference")        # {"trace", "retrace"} or {"image"}
    fom = figures_of_merit(images["trace"], sample, traj.window_m)
    write_gsf("trace.gsf", images["trace"].height_m, *images["trace"].size_m)

For the report (``nanoscan reproduce``)::

    section = nanoscan.image.report_section(stage, controller, out_dir)

runs the paper's 10 um, 256-line raster at 100 Hz over a calibration grating in open and
closed loop, and returns a dict with the figure paths (open beside closed, trace beside
retrace) and the figures of merit in nm (see :func:`nanoscan.image.report.report_section`).
Figures: ``nanoscan.image.plots`` (matplotlib is imported there only).
"""
# Not in __all__, imported here only for callers that still import them from the package
# (undocumented helpers: import them from their modules): tip_heights, grating_pitch_fft, trace_retrace_shift_m.
from nanoscan.image.acquire import Acquisition, acquire, ideal_acquisition, tip_heights
from nanoscan.image.form import Image, form_images, ideal_image, raster_images, scattered_image
from nanoscan.image.gsf import GsfField, read_gsf, write_gsf
from nanoscan.image.merit import FiguresOfMerit, figures_of_merit, grating_pitch_fft, trace_retrace_shift_m
from nanoscan.image.report import report_section
from nanoscan.image.samples import Sample, grating, rough, steps
from nanoscan.image.spec import load_map, parse_sample
from nanoscan.image.trajectories import Trajectory, make_trajectory

__all__ = [
    "Acquisition", "FiguresOfMerit", "GsfField", "Image", "Sample", "Trajectory", "acquire",
    "figures_of_merit", "form_images", "grating", "ideal_acquisition", "ideal_image", "load_map",
    "make_trajectory", "parse_sample", "raster_images", "read_gsf", "report_section", "rough",
    "scattered_image", "steps", "write_gsf",
]
