"""The stability boundary's bisection ends within its tolerance of the edge (quick; issue 20 item 7).

``robust.boundary`` walks out in 2 % steps (0.1 sample for the delay) and bisects the last step to
``rel_tol`` (1e-4 by default). The slow ``test_bisection_agrees_with_dense_grid`` compares it with a
1401-point grid; here each reported edge is bracketed directly: the loop must be stable just inside
it and unstable just outside, at 1x the tolerance either side (the bisection leaves the edge within
half of it). The stability criterion (closed-loop spectral radius < 1) is itself checked against
the C simulator in tests/test_robust_boundary.py; this file checks only that the bisection converges.

A tolerance 300x too loose (no bisection step at all after the 2 % walk) misplaces the edges by up
to 1 %, far outside these brackets.
"""
import pytest

from nanoscan.robust import boundary, vary_stage
from nanoscan.sim.loop import controller_ss, spectral_radius

DEFAULT_REL_TOL = 1e-4


def _rho(stage, ctrl, name, value):
    return spectral_radius(vary_stage(stage, **{name: value}), ctrl)


def _bracket(name, edge, rel_tol):
    """Return (inside-ish, outside-ish) values one tolerance below and above ``edge``."""
    if name == "extra_delay_samples":
        tol = rel_tol * max(1.0, abs(edge))
        return edge - tol, edge + tol
    return edge * (1 - rel_tol), edge * (1 + rel_tol)


@pytest.fixture(scope="module")
def paper_ctrl(paper_design):
    return controller_ss(paper_design.controller)


@pytest.mark.parametrize("name", ["f1_scale", "extra_delay_samples"])
def test_default_bisection_brackets_both_edges_within_its_tolerance(yong2009, paper_design, paper_ctrl, name):
    iv = boundary(yong2009, paper_design.controller, name)
    assert not (iv.low_limited or iv.high_limited)
    # Walking away from the nominal: stable up to the edge, unstable past it (on both sides).
    lo_out, lo_in = _bracket(name, iv.low, DEFAULT_REL_TOL)
    hi_in, hi_out = _bracket(name, iv.high, DEFAULT_REL_TOL)
    assert _rho(yong2009, paper_ctrl, name, lo_in) < 1.0 <= _rho(yong2009, paper_ctrl, name, lo_out), iv
    assert _rho(yong2009, paper_ctrl, name, hi_in) < 1.0 <= _rho(yong2009, paper_ctrl, name, hi_out), iv


def test_the_paper_designs_f1_edges_are_the_recorded_ones(yong2009, paper_design):
    # Recorded when this test was written: 0.74935 / 1.06787 (docs/robustness.md prints "f1 x 0.749 .. 1.07").
    iv = boundary(yong2009, paper_design.controller, "f1_scale")
    assert iv.low == pytest.approx(0.74935, abs=2e-4)
    assert iv.high == pytest.approx(1.06787, abs=2e-4)


def test_a_tighter_tolerance_is_honoured(yong2009, paper_design, paper_ctrl):
    iv = boundary(yong2009, paper_design.controller, "f1_scale", rel_tol=1e-7)
    hi_in, hi_out = _bracket("f1_scale", iv.high, 1e-7)
    assert _rho(yong2009, paper_ctrl, "f1_scale", hi_in) < 1.0 <= _rho(yong2009, paper_ctrl, "f1_scale", hi_out)
