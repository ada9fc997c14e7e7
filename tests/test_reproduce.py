"""`nanoscan reproduce --fast` end to end, as `make run` does it (issue #6)."""
import json

import pytest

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
    assert "[6/6]" in proc.stderr  # the progress display reached the last step
    html = (out / "report.html").read_text()
    for fig in ("Fig. 6", "Fig. 11", "Fig. 12", "Fig. 13", "Fig. 14", "Fig. 15", "Fig. 16", "Fig. 17"):
        assert fig in html, fig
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
    # closed loop nearly flat: the 100 Hz figure within 50 % of the 40 Hz one (paper: 5.0 -> 5.4)
    assert cl["100"] < 1.5 * cl["40"]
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
