"""`nanoscan reproduce --fast` end to end, as `make run` does it (issue #6).

Whole-pipeline tests: marked slow (one ~20 s run shared by the module).
"""
import json
import re
from pathlib import Path

import pytest

from nanoscan import paper

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]

KEYS = (
    [f"table1.open_loop_nm.{r}" for r in (40, 60, 100)]
    + [f"table1.closed_loop_nm.{r}" for r in (40, 60, 100)]
    + [f"table1.paper.open_loop_nm.{r}" for r in (40, 60, 100)]
    + [f"table1.paper.closed_loop_nm.{r}" for r in (40, 60, 100)]
    + [f"x_tracking_rms_nm.closed_loop.{r}" for r in (40, 60, 100)]
    + [f"design.{a}.{k}" for a in "xy" for k in ("gamma", "achieved_norm")]
    + [f"identification.{a}.first_resonance_hz" for a in "xy"]
    + ["noise.measured_sigma_nm", "noise.projected_sigma_nm", "noise.supported_lines", "runtime_s"]
)


def _get(d, dotted):
    for k in dotted.split("."):
        d = d[k]
    return d


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory):
    import subprocess
    import sys
    out = tmp_path_factory.mktemp("paper")
    proc = subprocess.run([sys.executable, "-m", "nanoscan", "reproduce", "--fast", "--out", str(out)],
                          capture_output=True, text=True, timeout=900)
    return out, proc


def test_reproduce_fast_succeeds_and_writes_report(fast_run):
    out, proc = fast_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "report.html").exists() and (out / "metrics.json").exists()
    # stderr is a pipe here: no progress display (tests/test_experiments_cli.py checks it on a terminal)
    assert "[1/9]" not in proc.stderr and "[9/9]" not in proc.stderr
    html = (out / "report.html").read_text()
    for fig in ("Fig. 6", "Fig. 11", "Fig. 12", "Fig. 13", "Fig. 14", "Fig. 15", "Fig. 16", "Fig. 17"):
        assert fig in html, fig
    # the sections beyond the paper, built by their packages, ran (none recorded as failed)
    m = json.loads((out / "metrics.json").read_text())
    assert "sections_failed" not in m, m.get("sections_failed")
    assert {"images", "beyond", "robust"} <= set(m)
    for title in ("Images of a calibration grating", "Feedforward and learning control", "Robustness"):
        assert title in html, title
    # docs/DESIGN: feedback alone cannot track a 100 Hz raster in X (~590 nm); learning control can
    b = m["beyond"]
    assert b["ilc"]["100"]["x_rms_true_nm"] < 0.5 * b["none"]["100"]["x_rms_true_nm"]
    # every referenced figure exists on disk
    import re
    for src in re.findall(r"<img src='([^']+)'", html):
        assert (out / src).is_file(), src


def test_metrics_have_the_stable_keys(fast_run):
    out, proc = fast_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    for k in KEYS:
        v = _get(m, k)
        assert isinstance(v, (int, float)), k


def test_orderings_the_paper_claims(fast_run):
    out, proc = fast_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    ol, cl = m["table1"]["open_loop_nm"], m["table1"]["closed_loop_nm"]
    # open loop grows with the rate; closed loop beats open loop at every rate
    assert ol["40"] < ol["60"] < ol["100"]
    for r in ("40", "60", "100"):
        assert cl[r] < ol[r]
    # closed loop nearly flat: the paper's row grows 8 % from 40 to 100 Hz; ours 24 % (the Y
    # staircase tail docs/calibration.md explains); 30 % is the bound
    assert cl["100"] < 1.3 * cl["40"]
    # the controller achieves the gamma it reports
    for a in "xy":
        d = m["design"][a]
        assert d["achieved_norm"] <= d["gamma"] * 1.01
    # the projected actual position is less noisy than what the sensor shows (Sec. 7)
    assert m["noise"]["projected_sigma_nm"] < m["noise"]["measured_sigma_nm"]


def test_failing_step_is_named_and_earlier_results_kept(tmp_path, monkeypatch):
    from nanoscan.experiments import reproduce as pipeline

    def boom(st):
        raise RuntimeError("synthetic failure for the test")
    steps = list(pipeline.STEPS)
    steps[1] = (steps[1][0], boom)
    monkeypatch.setattr(pipeline, "STEPS", tuple(steps))
    with pytest.raises(pipeline.StepError, match="measure the FRF.*synthetic failure"):
        pipeline.reproduce(tmp_path, fast=True, progress=False)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["failed_step"].startswith("measure the FRF")
    assert (tmp_path / "figures" / "stage_frf.png").exists()  # step 1 finished and stayed
    assert "failed" in (tmp_path / "report.html").read_text()


def _calibration_table():
    """Return {(row, rate): nm} of the Result table in docs/calibration.md (the calibration record)."""
    text = (ROOT / "docs" / "calibration.md").read_text(encoding="utf-8")
    table = {}
    for m in re.finditer(r"^\| (paper|ours), (open|closed) loop \| (.+) \|$", text, re.M):
        cells = [c.strip() for c in m.group(3).split("|")]
        for rate, cell in zip(("40", "60", "100"), cells):
            table[(f"{m.group(1)}_{m.group(2)}_loop", rate)] = float(cell.split()[0])
    assert len(table) == 12, "docs/calibration.md: the Result table has changed shape"
    return table


def test_table1_matches_the_papers_table1_within_15_percent(fast_run):
    # Issue 15.9. Oracle: the paper's printed Table 1 (nanoscan.paper, Table 1). Today the
    # largest deviation is +13 % (closed loop, 100 Hz; docs/calibration.md); doubling the
    # sensor-noise density (closed loop 4.95 -> 6.94 nm at 40 Hz, +39 %) breaks it.
    out, proc = fast_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    for loop, ref in (("open_loop", paper.TABLE1_OPEN_LOOP_NM), ("closed_loop", paper.TABLE1_CLOSED_LOOP_NM)):
        for rate, p in ref.items():
            ours = m["table1"][f"{loop}_nm"][str(rate)]
            assert abs(ours / p - 1) <= 0.15, f"{loop} {rate} Hz: ours {ours:.2f} nm, paper {p} nm"


def test_table1_matches_the_calibration_record_to_its_printed_digit(fast_run):
    # Issue 15.9. Oracle: the calibrated values docs/calibration.md records (0.1 nm printed);
    # --fast identifies from a shorter FRF record, which moves the figures by < 0.01 nm.
    out, proc = fast_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    doc = _calibration_table()
    for loop in ("open_loop", "closed_loop"):
        for rate in ("40", "60", "100"):
            ours = m["table1"][f"{loop}_nm"][rate]
            assert abs(ours - doc[("ours_" + loop, rate)]) <= 0.06, \
                f"{loop} {rate} Hz: ours {ours:.3f} nm, docs/calibration.md {doc[('ours_' + loop, rate)]} nm"
            ref = (paper.TABLE1_OPEN_LOOP_NM if loop == "open_loop" else paper.TABLE1_CLOSED_LOOP_NM)[int(rate)]
            assert doc[("paper_" + loop, rate)] == ref            # the record quotes the paper correctly
    # the noise record: 4.5 nm sensor sigma at rest, >= 512 lines (the paper's "at least 512 x 512")
    assert abs(m["noise"]["measured_sigma_nm"] - 4.5) <= 0.06
    assert m["noise"]["supported_lines"] >= 512
