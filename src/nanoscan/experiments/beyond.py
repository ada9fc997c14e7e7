"""The report sections beyond the paper that ``nanoscan reproduce`` adds after Table 1 and the noise.

Each is built by its own package's function, on the run's stage, controller and identified
model: images of a calibration grating (``nanoscan.image.report.report_section``, and the raster beside
the spiral and the Lissajous scan, ranked by NCC: ``scans_section``), feedforward
and iterative learning control (``nanoscan.track.methods.beyond_table``), robustness
(``nanoscan.robust.report.report_section``). Their metrics go under ``images``, ``beyond`` and
``robust`` in metrics.json (the scan comparison under ``images.scans``).

These sections do not change the paper's figures before them (they run after, with their own
simulations). A failing section is reported as failed (in the report, in metrics.json's
``sections_failed`` and on stderr) and the run goes on: the paper's results stay whole.
"""
from __future__ import annotations

import traceback

from nanoscan.formats import jsonable
from nanoscan.image.report import report_section as image_section, scans_section
from nanoscan.robust.report import report_section as robust_section
from nanoscan.track.methods import BEYOND_RATES_HZ, beyond_runs, beyond_table, raster_shapes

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
    scans = scans_section(st.data["stage"], st.data["design"].controller, out, seed=st.settings.seed)
    st.metrics["images"]["scans"] = jsonable({k: scans[k] for k in ("metrics", "ranking", "pitch", "settings")})
    _scans_tables(st.report.section("Raster, spiral and Lissajous images, ranked (beyond the paper)"), scans)
    return f"{len(rows)} raster images; {len(scans['ranking'])} scan images ranked by NCC"


def _scans_tables(sec, scans: dict) -> None:
    """Write the raster / spiral / Lissajous comparison (``nanoscan.image.report.scans_section``) into ``sec``."""
    cfg = scans["settings"]
    sec.text(f"The same grating scanned in closed loop by a raster, a constant-angular-velocity spiral and a "
             f"Lissajous figure, each in {cfg['frame_time_s']:g} s with {cfg['pixels']} x {cfg['pixels']} pixels, "
             f"placed by the reference (where the scan was told to go) and by the position sensor, its lag "
             f"compensated (docs/imaging.md). Pixels with no sample within one pixel are invalid (grey-blue). "
             f"Ranked by the normalized cross-correlation of the registered image with the sample (NCC: the "
             f"picture a microscopist sees; lateral error is in the distortion, which includes the global shift).")
    rows = []
    for n, key in enumerate(scans["ranking"], 1):
        kind, pl = key.split("/")
        m = scans["metrics"][kind][pl]
        rows.append([str(n), kind, pl, f"{m['ncc_registered']:.3f}", f"{m['rms_height_error_nm']:.2f}",
                     f"{m['distortion_nm']:.1f}", f"{100 * m['valid_fraction']:.1f}"])
    sec.table(["rank", "scan", "placement", "NCC", "height error RMS [nm]", "distortion [nm]", "valid pixels [%]"],
              rows)
    sec.figure(scans["figure"], "Raster, spiral and Lissajous images (columns), reference and sensor placement "
                                "(rows), one colour scale; # is the rank by NCC.")
    prow = [[kind, pl, f"{p['error_percent']:+.3f}", f"{p['sigma_percent']:.3f}", str(p["edges"])]
            for kind, per in scans["pitch"].items() for pl, p in per.items() if p is not None]
    sec.table(["scan", "placement", "pitch error [%]", "uncertainty, 1 sigma [%]", "edges"], prow,
              caption=f"Pitch of a line grating ({cfg['pitch_sample']}), {cfg['pitch_pixels']} x "
                      f"{cfg['pitch_pixels']} px in {cfg['pitch_pixels'] / cfg['rate_hz']:g} s, closed loop: sub-pixel "
                      f"edges and a least-squares periodic fit (nanoscan.image.pitch), against the nominal pitch.")


def step_tracking(st) -> str:
    """Feedforward (stable inversion) and ILC beside feedback alone and the open loop, at BEYOND_RATES_HZ,
    on the paper's raster (``smoothed``: linear over the central 90 %, pixels evenly spaced) first, then on
    the ``rounded`` raster (turnarounds as wide as the feedforward's band: the curved central lines make
    tracking easier, so its figures are not figures of the paper's raster)."""
    args = (st.data["stage"], st.data["design"].controller, st.data["ident"].model, BEYOND_RATES_HZ)
    tables, shapes = {}, {}
    for shape in ("smoothed", "rounded"):                           # one shape's scans in memory at a time
        runs = beyond_runs(*args, shape=shape, seed=st.settings.seed, frf=st.data.get("frf"))
        tables[shape], shapes[shape] = beyond_table(*args, runs=runs), raster_shapes(runs)
        del runs
    st.metrics["beyond"] = jsonable(tables["rounded"])              # the key's meaning since issue 12
    st.metrics["beyond_smoothed"] = jsonable(tables["smoothed"])
    st.metrics["beyond_raster"] = jsonable(shapes)                  # the shape beside every tracking figure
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
        sec.text(_shape_line(shape, shapes[shape]))
    return f"{len(tables['smoothed'])} methods x {len(BEYOND_RATES_HZ)} rates x 2 rasters"


def _shape_line(shape: str, by_rate: dict) -> str:
    """Return one line naming the raster's linear span at each rate beside its central window."""
    spans = "/".join(f"{v['linear_m'] * 1e6:.2f}" for v in by_rate.values())
    window = next(iter(by_rate.values()))["window_m"] * 1e6
    curved = [r for r, v in by_rate.items() if not v["linear_over_window"]]
    verdict = (f"curved inside the window at {', '.join(curved)} Hz" if curved else "linear over the whole window")
    return (f"The {shape} raster is linear over {spans} um of X at {'/'.join(by_rate)} Hz; the central window is "
            f"{window:.2f} um: {verdict}.")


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
