"""Monte Carlo scans: the linear analysis predicts which scans of the C simulator lose the loop."""
import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.robust import boundary, report_section
from nanoscan.robust.montecarlo import Distribution, monte_carlo, parse_distribution


def test_f1_spread_loses_the_loop_where_the_boundary_says(yong2009, paper_design):
    ctrl = paper_design.controller
    iv = boundary(yong2009, ctrl, "f1_scale")
    mc = monte_carlo(yong2009, ctrl, [Distribution("f1_scale", 1.0, 0.1, "uniform")], 120, seed=3, lines=16)
    f = np.array([v["f1_scale"] for v in mc.values])
    rho = np.array([m["spectral_radius"] for m in mc.metrics])
    div = np.array([m["diverged"] for m in mc.metrics])
    outside = (f > iv.high) | (f < iv.low)
    assert np.array_equal(rho >= 1.0, outside)                  # eigenvalues vs the bisected edge
    near = np.abs(f - iv.high) < 0.005                          # slow growth right at the edge: not judged
    assert np.array_equal(div[~near], outside[~near])            # the C simulator's scans agree
    assert mc.summary["fraction_unstable"] == pytest.approx(np.mean(outside))
    assert 8.0 < mc.summary["y_line_rms_nm"]["median"] < 40.0


def test_distributions_validate_and_draw():
    with pytest.raises(ConfigError, match=r"spread: must be >= 0; got -0.1"):
        parse_distribution("f1_scale", {"nominal": 1.0, "spread": -0.1})
    with pytest.raises(ConfigError, match="unknown stage parameter"):
        parse_distribution("mass", {"nominal": 1.0, "spread": 0.1})
    rng = np.random.default_rng(0)
    d = Distribution("f1_scale", 1.0, 0.05, "lognormal")
    x = np.array([d.draw(rng) for _ in range(4000)])
    assert np.std(np.log(x)) == pytest.approx(0.05, rel=0.05) and x.min() > 0


@pytest.mark.slow
def test_report_section_keys(yong2009, paper_design):
    r = report_section(yong2009, paper_design.controller, points=20)
    assert set(r["disk_margin"]["input"]) >= {"gain_db", "phase_deg"}
    assert set(r["boundary"]) == {"f1_scale", "gain_x_scale", "gain_y_scale"}
    assert r["montecarlo"]["points"] == 20 and 0 <= r["montecarlo"]["fraction_diverged"] <= 1
