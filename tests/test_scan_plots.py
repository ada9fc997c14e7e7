"""Figures of a raster scan (nanoscan.scan.plots): plain absolute axes, the open-loop offset stated.

The oracle of the offset is computed here from the scan's arrays alone: the samples of the
middle lines where the X reference lies within the central 90 % of its span, sensor Y minus
that line's level (``y_lines``), averaged.
"""
import re

import control as ct
import matplotlib
import numpy as np
import pytest

from nanoscan.formats.controller_json import Controller
from nanoscan.scan import plots, run_scan
from nanoscan.sim import EFFECTS
from nanoscan.stage import load
from nanoscan.stage.family import random_stage

matplotlib.use("Agg")

PLAIN_LABEL = re.compile(r"^(X|Y|time) \[(nm|µm|ms)\]$")


@pytest.fixture(scope="module")
def stage():
    return load("yong2009")


@pytest.fixture(scope="module")
def open_scan(stage):
    return run_scan(stage, None, rate_hz=100, lines=16)


def integral_controller(stage, crossover_hz=50.0):
    dt = 1.0 / stage.fs_hz
    dc = stage.dc_gain()

    def integ(k):
        return ct.ss([[1.0]], [[dt]], [[k]], [[0.0]], dt)

    return Controller(fs_hz=stage.fs_hz, x=integ(2 * np.pi * crossover_hz / dc[0, 0]),
                      y=integ(2 * np.pi * crossover_hz / dc[1, 1]))


def oracle_offset_nm(res, count):
    """Mean (sensor Y - the line's level) over the central 90 % of X of the ``count`` middle lines [nm]."""
    r = res.raster
    n = r.lines
    middle = list(range(n // 2 - count // 2, n // 2 - count // 2 + count))
    half = 0.9 * r.range_m / 2
    diffs = []
    for k in middle:
        on = (r.line == k) & (np.abs(r.reference[:, 0]) <= half * (1 + 1e-9))
        diffs.append(res.measured[on, 1] - r.y_lines[k])
    return float(np.mean(np.concatenate(diffs))) * 1e9


def figure_texts(fig):
    return [t.get_text() for t in fig.texts] + [t.get_text() for ax in fig.axes for t in ax.texts]


def axis_labels(fig):
    return [lab for ax in fig.axes for lab in (ax.get_xlabel(), ax.get_ylabel()) if lab]


@pytest.mark.parametrize("make", [plots.raster_figure, plots.traces_figure])
def test_axes_are_plainly_labelled_in_absolute_position(open_scan, make):
    fig = make(open_scan)
    try:
        labels = axis_labels(fig)
        assert labels and all(PLAIN_LABEL.match(lab) for lab in labels), labels
        assert not any("Y - " in lab or " - " in lab for lab in labels)
        # absolute Y: the dashed reference strokes on the Y axes are the raster's Y reference, nothing subtracted
        r = open_scan.raster
        y_axes = fig.axes if make is plots.raster_figure else [ax for ax in fig.axes if ax.get_ylabel() == "Y [nm]"]
        ref_nm = r.reference[:, 1] * 1e9
        for ax in y_axes:
            dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
            assert dashed
            for ln in dashed:
                y = np.asarray(ln.get_ydata(), dtype=float)
                assert np.all(np.isin(np.round(y, 6), np.round(ref_nm, 6)))
            assert ax.get_ylim()[0] < ref_nm[r.x_central & (r.line == r.lines // 2)].mean() < ax.get_ylim()[1]
    finally:
        matplotlib.pyplot.close(fig)


def test_open_loop_raster_states_its_offset_and_its_cause(open_scan):
    expect = oracle_offset_nm(open_scan, 6)
    assert expect < -100  # the paper's stage in open loop: lines well below their references
    fig = plots.raster_figure(open_scan, lines_shown=6)
    try:
        text = " ".join(" ".join(figure_texts(fig)).split())
    finally:
        matplotlib.pyplot.close(fig)
    assert f"open loop: the lines sit {abs(expect):.0f} nm below their references" in text
    assert "hysteresis and creep of the piezo, which open loop does not correct" in text
    assert f"{expect:+.0f} nm" in text      # the arrow's label on the plot
    assert plots.offset_note(open_scan, 6).startswith(f"open loop: the lines sit {abs(expect):.0f} nm below")


def test_open_loop_traces_state_their_offset(open_scan):
    expect = oracle_offset_nm(open_scan, 3)
    fig = plots.traces_figure(open_scan, periods=3)
    try:
        text = " ".join(" ".join(figure_texts(fig)).split())
    finally:
        matplotlib.pyplot.close(fig)
    assert f"the lines sit {abs(expect):.0f} nm below their references" in text


def test_without_hysteresis_and_creep_the_note_names_no_cause(stage):
    effects = {name: name not in ("hysteresis", "creep") for name in EFFECTS}
    res = run_scan(stage, None, rate_hz=100, lines=16, effects=effects)
    expect = oracle_offset_nm(res, 6)
    note = plots.offset_note(res, 6)
    assert f"{abs(expect):.0f} nm {'below' if expect < 0 else 'above'}" in note
    assert note.endswith("hysteresis and creep are off in this run.")
    assert "does not correct" not in note


def test_closed_loop_states_the_small_offset_only(stage):
    res = run_scan(stage, integral_controller(stage, crossover_hz=300.0), rate_hz=40, lines=16)
    expect = oracle_offset_nm(res, 6)
    assert abs(expect) < 0.05 * abs(oracle_offset_nm(run_scan(stage, None, rate_hz=40, lines=16), 6))
    fig = plots.raster_figure(res)
    try:
        text = " ".join(" ".join(figure_texts(fig)).split())
    finally:
        matplotlib.pyplot.close(fig)
    assert f"closed loop: the lines sit on their references, mean offset {round(expect, 1) + 0.0:+.1f} nm" in text
    assert "hysteresis" not in text and "open loop" not in text


@pytest.mark.parametrize("seed", [3, 11, 27])
def test_open_loop_offset_on_random_stages(seed):
    res = run_scan(random_stage(seed), None, rate_hz=40, lines=16, range_m=5e-6)
    expect = oracle_offset_nm(res, 6)
    where = "below" if expect < 0 else "above"
    assert plots.offset_note(res, 6).startswith(f"open loop: the lines sit {abs(expect):.0f} nm {where}")


def test_plot_functions_write_the_files(open_scan, tmp_path):
    for fn, name in ((plots.plot_raster, "raster.png"), (plots.plot_traces, "traces.png")):
        out = fn(open_scan, tmp_path / name)
        assert out == tmp_path / name
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
