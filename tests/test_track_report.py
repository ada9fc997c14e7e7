"""The report's entry points: beyond_table's structure (metrics.json's beyond.<method>.<rate>.*) and
the two figures (valid PNG files)."""
import pytest

from nanoscan import track
from nanoscan.track import plots


@pytest.fixture(scope="module")
def runs(yong2009, paper_design):
    return track.beyond_runs(yong2009, paper_design.controller, yong2009.linear(pade_order=6), (270, 540), lines=16,
                             iterations=3)


def test_beyond_table_has_every_method_rate_and_metric(runs, yong2009, paper_design):
    table = track.beyond_table(yong2009, paper_design.controller, None, runs=runs)
    assert set(table) == {"open", "none", "inversion", "ilc"}
    for method in table:
        assert set(table[method]) == {"270", "540"}
        for rate in ("270", "540"):
            assert set(table[method][rate]) == set(track.methods.BEYOND_KEYS)
    # feedforward beats feedback alone on X at both rates (the whole point of the table)
    for rate in ("270", "540"):
        assert table["ilc"][rate]["x_rms_true_nm"] < 0.1 * table["none"][rate]["x_rms_true_nm"]


def test_figures_are_written_as_png(runs, tmp_path):
    a = plots.plot_ilc_convergence(runs["ilc"], tmp_path / "ilc.png")
    b = plots.plot_methods_xy({m: runs[m][270] for m in runs}, tmp_path / "xy270.png")
    for p in (a, b):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
