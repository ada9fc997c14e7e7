"""The report's imaging section (nanoscan.image.report_section)."""
import gsffile
import pytest
from PIL import Image as PILImage

from nanoscan.image import report_section


def test_report_section_shows_open_beside_closed_loop_with_figures_of_merit(tmp_path, yong2009, paper_design):
    sec = report_section(yong2009, paper_design.controller, tmp_path, rate_hz=100.0, lines=256)
    with PILImage.open(sec["figures"]["images"]) as im:
        assert im.format == "PNG" and im.size[0] > im.size[1] * 0.8
    assert set(sec["metrics"]) == {"open", "closed"}
    for loop in ("open", "closed"):
        m = sec["metrics"][loop]
        assert m["trace"]["rms_height_error_nm"] > 0 and m["trace_retrace_shift_nm"] >= 0
        data, meta = gsffile.read_gsf(tmp_path / f"{loop}_trace.gsf")
        assert data.shape == (256, 128) and meta["XReal"] == pytest.approx(10e-6)
    # open loop: hysteresis stretches the scan (true Y span about 13 um for a 10 um raster)
    assert sec["metrics"]["open"]["trace"]["distortion_nm"] > sec["metrics"]["closed"]["trace"]["distortion_nm"]
    assert sec["settings"]["frame_time_s"] == pytest.approx(2.56)


def test_scans_section_ranks_raster_spiral_and_lissajous_by_ncc(tmp_path, yong2009, paper_design):
    """Issue 25 item 5: the three scans side by side, reference and sensor placement, ranked by NCC.
    Reference placement makes the Lissajous image a checkerboard: it ranks last, below its own
    lag-compensated sensor placement; the pitch of the sensor-placed images is within 0.3 %."""
    from nanoscan.image.report import scans_section

    sec = scans_section(yong2009, paper_design.controller, tmp_path, pixels=48, pitch_pixels=128)
    with PILImage.open(sec["figure"]) as im:
        assert im.format == "PNG" and im.size[0] > im.size[1]
    order = sec["ranking"]
    assert sorted(order) == sorted(f"{k}/{p}" for k in ("raster", "spiral-cav", "lissajous")
                                   for p in ("reference", "sensor"))
    nccs = [sec["metrics"][k][p]["ncc_registered"] for k, p in (key.split("/") for key in order)]
    assert nccs == sorted(nccs, reverse=True)
    assert order[-1] == "lissajous/reference" and order.index("lissajous/sensor") < order.index("lissajous/reference")
    assert sec["metrics"]["spiral-cav"]["sensor"]["valid_fraction"] < 0.8        # the disc in its square
    for kind, per in sec["pitch"].items():
        assert abs(per["sensor"]["error_percent"]) <= 0.3, kind
