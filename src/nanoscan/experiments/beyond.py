"""The report sections beyond the paper that ``nanoscan reproduce`` adds after Table 1 and the noise.

Each is built by its own package's function, on the run's stage, controller and identified
model: images of a calibration grating (``nanoscan.image.report.report_section``), feedforward
and iterative learning control (``nanoscan.track.methods.beyond_table``), robustness
(``nanoscan.robust.report.report_section``). Their metrics go under ``images``, ``beyond`` and
``robust`` in metrics.json.

These sections do not change the paper's figures before them (they run after, with their own
simulations). A failing section is reported as failed (in the report, in metrics.json's
``sections_failed`` and on stderr) and the run goes on: the paper's results stay whole.
"""
from __future__ import annotations

import traceback

from nanoscan.formats import jsonable
from nanoscan.image.report import report_section as image_section
from nanoscan.robust.report import report_section as robust_section
from nanoscan.track.methods import BEYOND_RATES_HZ, beyond_table

#: Monte Carlo stages of the robustness section (``--fast``: fewer).
ROBUST_POINTS, ROBUST_POINTS_FAST = 200, 50


def optional(title: str, fn):
    """Return a step running ``fn`` that records a failure instead of stopping the run."""
    def step(st):
        try:
            return fn(st)
        except Exception as exc:  # a beyond-the-paper section must not cost the paper's results
            sec = st.report.section(title, status="failed")
            sec.text(f"{type(exc).__name__}: {exc}")
            sec.pre(traceback.format_exc(limit=6))
            st.metrics.setdefault("sections_failed", {})[title] = f"{type(exc).__name__}: {exc}"
            return f"FAILED ({type(exc).__name__}: {exc}); the run goes on"
    step.__name__ = getattr(fn, "__name__", "step")
    return step


def step_images(st) -> str:
    """Images of a grating scanned with the paper's raster, open vs closed loop (and ILC)."""
    out = st.figdir / "images"
    sec_doc = image_section(st.data["stage"], st.data["design"].controller, out, model=st.data["ident"].model,
                            seed=st.settings.seed)
    st.metrics["images"] = jsonable({"metrics": sec_doc["metrics"], "settings": sec_doc["settings"]})
    sec = st.report.section(sec_doc["title"] + " (beyond the paper)")
    sec.text(sec_doc["caption"] + f" Gwyddion files: figures/images/*.gsf ({len(sec_doc['files'])}).")
    rows = []
    for loop, per in sec_doc["metrics"].items():
        for name in ("trace", "retrace"):
            m = per[name]
            rows.append([f"{loop} {name}", f"{m['rms_height_error_nm']:.2f}", f"{m['distortion_nm']:.1f}"])
    sec.table(["image", "height error RMS [nm]", "distortion [nm]"], rows)
    sec.figure(sec_doc["figures"]["images"], "Trace and retrace images, open and closed loop, one colour scale.")
    sec.figure(sec_doc["figures"]["ideal"], "The sample itself (ideal image).")
    return f"{len(rows)} images"


def step_tracking(st) -> str:
    """Feedforward (stable inversion) and ILC beside feedback alone and the open loop, at BEYOND_RATES_HZ,
    on the paper's raster (``smoothed``: linear over the central 90 %, pixels evenly spaced) first, then on
    the ``rounded`` raster (turnarounds as wide as the feedforward's band: the curved central lines make
    tracking easier, so its figures are not figures of the paper's raster)."""
    args = (st.data["stage"], st.data["design"].controller, st.data["ident"].model, BEYOND_RATES_HZ)
    tables = {shape: beyond_table(*args, shape=shape, seed=st.settings.seed, frf=st.data.get("frf"))
              for shape in ("smoothed", "rounded")}
    st.metrics["beyond"] = jsonable(tables["rounded"])              # the key's meaning since issue 12
    st.metrics["beyond_smoothed"] = jsonable(tables["smoothed"])
    sec = st.report.section("Feedforward and learning control (beyond the paper)")
    sec.text("The same raster with the H-infinity loop alone, with a stable-inversion feedforward of the "
             "identified model, and with iterative learning control (nanoscan.track, docs/tracking.md), beside "
             "the open loop. True motion (only simulation knows it); Table 1's reading for Y. First the paper's "
             "raster (smoothed: linear over the central 90 %, its pixels evenly spaced), then the rounded raster, "
             "whose turnarounds curve part of each central line.")
    for shape, what in (("smoothed", "smoothed raster: the paper's, pixels evenly spaced"),
                        ("rounded", "rounded raster: curved turnarounds")):
        table = tables[shape]
        rates = list(next(iter(table.values())))
        for key, title in (("x_rms_true_nm", "X tracking RMS, true [nm]"), ("y_line_rms_true_nm", "Y line RMS, true [nm]")):
            rows = [[method] + [f"{table[method][r][key]:.1f}" for r in rates] for method in table]
            sec.table([f"{title} ({what})"] + [f"{r} Hz" for r in rates], rows)
    return f"{len(tables['smoothed'])} methods x {len(BEYOND_RATES_HZ)} rates x 2 rasters"


def step_robust(st) -> str:
    """Disk margins, stability boundaries and a Monte Carlo of Table 1 over the stage's spread."""
    points = ROBUST_POINTS_FAST if st.settings.fast else ROBUST_POINTS
    doc = robust_section(st.data["stage"], st.data["design"].controller, points=points, seed=st.settings.seed)
    st.metrics["robust"] = {k: v for k, v in doc.items() if k != "text"}
    sec = st.report.section("Robustness (beyond the paper)")
    sec.text("The controller on stages that differ from the one it was designed for (nanoscan.robust, "
             "docs/robustness.md):")
    for line in doc["text"]:
        sec.text(line)
    return doc["text"][0]


STEPS = (
    ("images of a calibration grating (beyond the paper)", optional("images", step_images)),
    ("feedforward and learning control (beyond the paper)", optional("feedforward and ILC", step_tracking)),
    ("robustness (beyond the paper)", optional("robustness", step_robust)),
)
