"""A quick guard of Table 1 (Y line RMS as the sensor sees it) at 100 Hz, through ``reproduce``'s scan step.

The slow tests (tests/test_experiments_reproduce.py) check all of Table 1 after a whole
``reproduce --fast``; this one runs only the scan step of the same pipeline
(``nanoscan.experiments.reproduce.step_scans``, which scans, scores and fills ``metrics["table1"]``)
on the paper's design of the yong2009 preset, so the quick suite sees what Table 1 is scored on.

- 32 lines at 100 Hz (10 um, seed 0): compared with the figures this step printed when the test was
  written (``100 Hz OL 18.7 / CL 26.1 nm``; 18.709 / 26.104 nm). With 32 lines the Y pitch is 8x
  the paper's, so the Y steps' transients dominate; seeds 0-2 spread the closed-loop figure by 0.5 %.
- 256 lines at 100 Hz (the paper's raster; 1 s of run time): compared with the paper's Table 1 within
  the 15 % of the slow test (today -3 % open loop, +13 % closed loop) and with the calibration record
  of docs/calibration.md (27.1 / 6.1 nm) to its printed digit.

Issue 20 item 7: doubling the sensor-noise density, or scoring Table 1 on the true instead of the
measured position, was caught only by the slow tests.
"""
import pytest

from nanoscan import paper
from nanoscan.experiments import reproduce
from nanoscan.report import Report

RATE_HZ = 100
# Recorded: step_scans on design_stage(yong2009, weights="paper"), 32 lines, seed 0.
RECORDED_32_NM = {"open_loop": 18.709, "closed_loop": 26.104}
RECORDED_32_REL = 0.01
# docs/calibration.md, "Result" table (256 lines, seed 0), printed to 0.1 nm.
CALIBRATION_256_NM = {"open_loop": 27.1, "closed_loop": 6.1}
PAPER_REL = 0.15


def _table1(stage, design, tmp_path, lines):
    """Return ``metrics["table1"]`` of ``reproduce.step_scans`` at 100 Hz with ``lines`` lines."""
    settings = reproduce.Settings(out=tmp_path, lines=lines, rates_hz=(RATE_HZ,), seed=0)
    st = reproduce.State(settings=settings, figdir=tmp_path, report=Report("table 1 guard"), dir=tmp_path)
    st.data["stage"], st.data["design"] = stage, design
    reproduce.step_scans(st)
    return st.metrics["table1"], st.metrics["scan_details_nm"]


@pytest.fixture(scope="module")
def table1_32(yong2009, paper_design, tmp_path_factory):
    return _table1(yong2009, paper_design, tmp_path_factory.mktemp("t1_32"), 32)


@pytest.fixture(scope="module")
def table1_256(yong2009, paper_design, tmp_path_factory):
    return _table1(yong2009, paper_design, tmp_path_factory.mktemp("t1_256"), 256)


@pytest.mark.parametrize("loop", ["open_loop", "closed_loop"])
def test_32_lines_at_100_hz_match_the_recorded_figures(table1_32, loop):
    t1, _ = table1_32
    ours = t1[f"{loop}_nm"][str(RATE_HZ)]
    assert ours == pytest.approx(RECORDED_32_NM[loop], rel=RECORDED_32_REL), f"{loop}: {ours:.3f} nm"


def test_32_lines_table1_is_the_sensors_figure_not_the_true_motions(table1_32):
    # The sensor's 4.5 nm of noise, its low-pass and its 50 us delay are in the measured figure:
    # in closed loop it is well above the true motion's (26.1 against 16.4 nm when recorded).
    t1, details = table1_32
    cl = details["closed_loop"][str(RATE_HZ)]
    assert t1["closed_loop_nm"][str(RATE_HZ)] == cl["y_line_rms_measured_nm"]
    assert cl["y_line_rms_measured_nm"] > 1.3 * cl["y_line_rms_true_nm"]


@pytest.mark.parametrize("loop", ["open_loop", "closed_loop"])
def test_256_lines_at_100_hz_match_the_paper_and_the_calibration_record(table1_256, loop):
    t1, _ = table1_256
    ours = t1[f"{loop}_nm"][str(RATE_HZ)]
    ref = (paper.TABLE1_OPEN_LOOP_NM if loop == "open_loop" else paper.TABLE1_CLOSED_LOOP_NM)[RATE_HZ]
    assert t1["paper"][f"{loop}_nm"][str(RATE_HZ)] == ref
    assert abs(ours / ref - 1) <= PAPER_REL, f"{loop}: ours {ours:.2f} nm, paper {ref} nm"
    assert abs(ours - CALIBRATION_256_NM[loop]) <= 0.06, f"{loop}: ours {ours:.3f} nm, docs/calibration.md"
