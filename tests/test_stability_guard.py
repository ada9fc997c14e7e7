"""The stability guard (issue 22, item 1) against two independent oracles.

1. python-control: the closed loop built by ``control.feedback`` of the discretized plant and the
   controller, its poles' largest modulus (not ``nanoscan.sim.loop.closed_loop_a``).
2. The simulator: the linear loop (every nonlinear effect off, supervision off) started from a
   small kick grows over 2000 samples exactly when the guard says it is unstable.
"""
import control as ct
import numpy as np
import pytest

from nanoscan.errors import UnstableLoopError
from nanoscan.robust.vary import vary_stage
from nanoscan.sim import guard
from nanoscan.sim.core import EFFECTS, simulate
from nanoscan.sim.loop import controller_ss, discrete_plant


@pytest.mark.parametrize("f1", [0.7, 0.9, 1.0, 1.05, 1.08, 1.2])
def test_spectral_radius_equals_python_control_feedback_poles(yong2009, paper_design, f1):
    paper_design = paper_design.controller
    st = vary_stage(yong2009, f1_scale=f1)
    dt = 1.0 / st.fs_hz
    P = ct.ss(*discrete_plant(st), dt)
    K = ct.ss(*controller_ss(paper_design), dt)
    rho = float(np.max(np.abs(ct.poles(ct.feedback(P * K, np.eye(2))))))
    chk = guard.check_loop(st, paper_design)
    assert chk.spectral_radius == pytest.approx(rho, rel=1e-9)
    assert chk.stable == (rho < 1.0)


@pytest.mark.parametrize("f1, unstable", [(1.0, False), (1.08, True), (0.7, True)])
def test_verdict_matches_the_simulators_growth(yong2009, paper_design, f1, unstable):
    paper_design = paper_design.controller
    st = vary_stage(yong2009, f1_scale=f1)
    ref = np.zeros((12000, 2))
    ref[:5] = 1e-9                                       # a 1 nm kick
    sim = simulate(st, ref, paper_design, effects={e: False for e in EFFECTS}, supervise=False)
    e = np.abs(sim.measured).max(axis=1)
    growth = e[-2000:].max() / e[4000:6000].max()
    assert guard.check_loop(st, paper_design).stable is (not unstable)
    assert bool(growth > 1.0) is unstable


def test_require_stable_raises_one_line_naming_radius_and_growth(yong2009, paper_design):
    paper_design = paper_design.controller
    st = vary_stage(yong2009, f1_scale=1.08)
    with pytest.raises(UnstableLoopError, match=r"^the loop is unstable on .* spectral radius 1\.\d+ \(x[\d.e+]+ per line\)[^\n]*$"):
        guard.require_stable(st, paper_design, controller_name="C.json")
    assert not guard.require_stable(st, paper_design, allow_unstable=True).stable
