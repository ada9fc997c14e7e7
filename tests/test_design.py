"""Per-axis H-infinity design on the paper's Eq. (2)/(3) models with the paper's weights."""
import numpy as np
import pytest
import control as ct

from nanoscan import paper
from nanoscan.design import hinf_axis, paper_weights, Weights
from nanoscan.design.verification import siso_loop
from nanoscan.errors import DesignError


@pytest.fixture(scope="module")
def design_x():
    return hinf_axis(paper.gxx(), "paper", axis="x", wu=1e-3)


def test_x_design_achieves_its_gamma_within_one_percent(design_x):
    d = design_x
    assert abs(d.achieved_norm / d.gamma - 1) < 0.01
    # Independent recomputation from the returned objects: the closed loop by python-control's
    # interconnect (not our lft_lower), its peak gain by a dense numpy sweep (not our hinf_norm).
    P, K = d.plant.P, d.k_hinf
    nw, nz = P.ninputs - 1, P.noutputs - 1
    Pn = ct.ss(P.A, P.B, P.C, P.D, inputs=[f"w{i}" for i in range(nw)] + ["u"],
               outputs=[f"z{i}" for i in range(nz)] + ["y"])
    Kn = ct.ss(K.A, K.B, K.C, K.D, inputs=["y"], outputs=["u"])
    cl = ct.interconnect([Pn, Kn], inplist=[f"w{i}" for i in range(nw)], outlist=[f"z{i}" for i in range(nz)])
    A, B, C, D = (np.asarray(M, dtype=float) for M in (cl.A, cl.B, cl.C, cl.D))
    assert np.all(np.linalg.eigvals(A).real < 0)
    f = np.logspace(-1, 5, 20000)
    peak = max(np.linalg.svd(C @ np.linalg.solve(2j * np.pi * fk * np.eye(A.shape[0]) - A, B) + D,
                             compute_uv=False)[0] for fk in f)
    # The sweep can only undershoot the peak: within 0.5 % below, never above (1e-6).
    assert d.achieved_norm * 0.995 <= peak <= d.achieved_norm * (1 + 1e-6)
    # Issue #5: with W_u = 1e-3 the paper's weights give gamma about 2.5.
    assert 2.0 < d.gamma < 3.2


def test_x_digital_loop_is_stable_with_delay_and_fast_enough(design_x):
    fig = design_x.verification.loops["design model, digital"]
    assert fig.stable
    assert fig.s_bandwidth_hz >= 250.0
    assert fig.phase_margin_deg > 30.0
    assert fig.gain_margin_db > 6.0
    # Re-derived outside the design: ZOH plant, one-sample delay, the discrete controller.
    again = siso_loop(paper.gxx(), design_x.controller_d, fs_hz=40e3, delay_samples=1, name="again")
    assert again.s_bandwidth_hz == pytest.approx(fig.s_bandwidth_hz, rel=1e-9)


def test_controller_contains_exact_integrator(design_x):
    Kd = design_x.controller_d
    assert np.min(np.abs(Kd.poles() - 1.0)) < 1e-12
    assert Kd.dt == pytest.approx(1 / 40e3)


def _step_error_after(Kd, G, t_s):
    from nanoscan.design.verification import digital_plant

    S = ct.feedback(1, ct.series(Kd, digital_plant(G, 40e3, 1)))
    n = int(round(t_s * 40e3))
    _, y = ct.step_response(S, np.arange(n + 1) / 40e3)
    return float(np.abs(np.squeeze(y)[-1]))


@pytest.mark.parametrize("axis,G", [("x", paper.gxx()), ("y", paper.gyy())])
def test_both_integrator_routes_give_integral_action_and_similar_loops(axis, G):
    a = hinf_axis(G, "paper", axis=axis, integrator_route="shift", wu=3e-4)
    b = hinf_axis(G, "paper", axis=axis, integrator_route="disturbance", wu=3e-4)
    assert a.plant.integrator == "shift" and a.plant.eps_rad_s == pytest.approx(19.87)
    assert b.plant.integrator == "disturbance" and b.plant.w_di > 0
    # Different problems (shifted pole vs disturbance channel), nearly the same loop.
    assert b.gamma == pytest.approx(a.gamma, rel=0.05)
    fa, fb = a.verification.loops["design model, digital"], b.verification.loops["design model, digital"]
    assert fb.s_bandwidth_hz == pytest.approx(fa.s_bandwidth_hz, rel=0.05)
    # Both implement the exact integrator: a step is tracked with no slow tail.
    for d in (a, b):
        assert _step_error_after(d.controller_d, G, 0.05) < 1e-4


def test_small_integrator_shift_leaves_a_slow_tail():
    # The reason eps defaults to W_p's pole: eps = 1 rad/s leaves a closed-loop pole near -1 rad/s
    # with a visible residue (about 0.5 % of a step after 50 ms on Eq. 2).
    slow = hinf_axis(paper.gxx(), "paper", axis="x", wu=3e-4, eps=1.0)
    good = hinf_axis(paper.gxx(), "paper", axis="x", wu=3e-4)
    assert _step_error_after(slow.controller_d, paper.gxx(), 0.05) > 1e-3
    assert _step_error_after(good.controller_d, paper.gxx(), 0.05) < 1e-4


def test_delay_in_design_makes_the_digital_loop_keep_the_designed_sensitivity():
    # With the computation delay + ZOH in the design model (Pade), the |S| peak the continuous design
    # predicts is what the digital loop gets; designed without it, the digital loop is worse than promised.
    from nanoscan.design.plant import pade_ss

    mismatch = {}
    for with_delay in (True, False):
        d = hinf_axis(paper.gxx(), "paper", axis="x", delay_samples=1 if with_delay else 0, zoh_in_design=with_delay)
        Gc = ct.series(pade_ss(d.plant.delay_s, 2), paper.gxx()) if with_delay else paper.gxx()
        predicted = siso_loop(Gc, d.controller, name="continuous design loop")
        digital = siso_loop(paper.gxx(), d.controller_d, fs_hz=40e3, delay_samples=1, name="digital")
        mismatch[with_delay] = digital.s_peak_db - predicted.s_peak_db
    assert abs(mismatch[True]) < 0.5
    assert mismatch[False] > mismatch[True] + 0.3


def test_rejects_zero_wu():
    with pytest.raises(ValueError, match="wu must be a finite constant > 0"):
        hinf_axis(paper.gxx(), "paper", wu=0.0)
    with pytest.raises(ValueError, match="w_u must be a finite constant > 0"):
        paper_weights("x", 0.0)


def test_rejects_wrong_model_shape():
    G2 = ct.ss(np.diag([-1.0, -2.0]), np.eye(2), np.eye(2), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="SISO"):
        hinf_axis(G2, "paper")


def test_rejects_improper_weight():
    with pytest.raises(ValueError, match="improper"):
        Weights(w_p=ct.tf([1.0, 0.0, 1.0], [1.0, 1.0]), w_bp=paper.w_bpx(), w_u=1e-3)


def test_infeasible_weights_raise_design_error():
    # A performance weight demanding |S| < 1e-2 up to 10 kHz cannot be met with a 37.5 us loop delay
    # at any gamma below 10: the bisection range holds no feasible gamma.
    W = Weights(w_p=ct.tf([100.0, 100.0 * 6e4], [1.0, 6e4 * 0.01]), w_bp=paper.w_bpx(), w_u=1e-3)
    with pytest.raises(DesignError, match="no feasible gamma up to gamma_max = 10"):
        hinf_axis(paper.gxx(), W, axis="x", gamma_max=10.0)


def test_design_refuses_a_loop_it_destabilizes():
    # The stage's gain three times the design model's: the digital loop on it must be checked and refused.
    with pytest.raises(DesignError, match="closed-loop stability on plant with 3x gain"):
        hinf_axis(paper.gxx(), "paper", axis="x", wu=3e-4, verify_models={"plant with 3x gain": 3.0 * paper.gxx()})


def test_without_integrator_and_a_flat_wu_the_unimplementable_controller_is_refused():
    # No integrator: W_u weights u itself and does not roll the controller off; its fastest poles
    # land above Nyquist and the digital loop (verified, not assumed) is unstable.
    with pytest.raises(DesignError, match="above Nyquist"):
        hinf_axis(paper.gxx(), "paper", axis="x", integrator=False, wu=1.0)
