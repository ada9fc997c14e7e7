"""Our H-infinity synthesis: closed-form optimum, pre-flight checks, and the verifier refusing bad results."""
import numpy as np
import pytest
import control as ct

from nanoscan import paper
from nanoscan.design import Weights, hinfsyn, lft_lower, hinf_norm, verify, paper_weights
from nanoscan.design.plant import axis_plant
from nanoscan.design.synth import preflight
from nanoscan.errors import DesignError


def _sensitivity_plant(G, W, rho):
    """z1 = W (r - G u), z2 = rho u, y = r - G u: weighted-sensitivity problem."""
    G = ct.ss(G, inputs=["u"], outputs=["v"])
    W = ct.ss(W, inputs=["e"], outputs=["z1"])
    Wu = ct.ss([], [], [], [[rho]], inputs=["u"], outputs=["z2"])
    sm = ct.summing_junction(inputs=["r", "-v"], output="e")
    P = ct.interconnect([G, W, Wu, sm], inplist=["r", "u"], outlist=["z1", "z2", "e"])
    return ct.ss(P.A, P.B, P.C, P.D)


def test_gamma_matches_interpolation_bound_of_rhp_zero():
    # A plant with a right-half-plane zero at s = zr forces S(zr) = 1, so inf ||W S|| = |W(zr)|
    # (closed form, Zames/Francis); a small control weight rho only raises it slightly.
    zr = 3.0
    G = ct.tf([-1.0, zr], [1.0, 2.0, 1.0])
    W = ct.tf([0.5, 2.0], [1.0, 0.02])
    P = _sensitivity_plant(G, W, 1e-4)
    res = hinfsyn(P, 1, 1, gamma_tol=1e-4)
    bound = abs(float(np.real(ct.evalfr(W, zr))))
    assert bound <= res.gamma_opt <= bound * 1.01
    cl = lft_lower(P, res.controller)
    assert hinf_norm(cl)[0] <= res.gamma * (1 + 1e-6)


def test_gamma_matches_closed_loop_norm_on_paper_axis():
    gp = axis_plant(paper.gxx(), paper_weights("x", 1e-3), integrator="shift", eps_rad_s=1.0, delay_s=37.5e-6)
    res = hinfsyn(gp.P, 1, 1, backoff=1.005)
    achieved = hinf_norm(lft_lower(gp.P, res.controller))[0]
    assert achieved <= res.gamma * (1 + 1e-6)
    assert achieved >= res.gamma_infeasible
    assert abs(achieved / res.gamma - 1) < 0.01
    assert res.gamma_infeasible < res.gamma_opt <= res.gamma_infeasible * (1 + 2e-3)


def test_gamma_is_invariant_to_time_units():
    # The same problem in milliseconds (s -> s/1000 rescaling of the realization) gives the same gamma.
    gp = axis_plant(paper.gxx(), paper_weights("x", 1e-3), integrator="shift", eps_rad_s=1.0, delay_s=37.5e-6)
    a = hinfsyn(gp.P, 1, 1).gamma_opt
    b = hinfsyn(gp.P, 1, 1, time_scale_rad_s=1.0).gamma_opt
    assert b == pytest.approx(a, rel=2e-3)


def test_matches_python_control_hinfsyn_where_slycot_checks_out():
    pytest.importorskip("slycot")
    zr = 3.0
    P = _sensitivity_plant(ct.tf([-1.0, zr], [1.0, 2.0, 1.0]), ct.tf([0.5, 2.0], [1.0, 0.02]), 1e-2)
    slycot = pytest.importorskip("slycot")
    K, CL, gam, _ = ct.hinfsyn(P, 1, 1)
    ours = hinfsyn(P, 1, 1, gamma_tol=1e-4)
    # SB10AD is an oracle here only if its own closed loop achieves its gamma (by SLICOT AB13DD, not
    # by our norm): required, so a bad SB10AD result fails the test instead of skipping the comparison.
    A, B, C, D = (np.asarray(m, float) for m in (CL.A, CL.B, CL.C, CL.D))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    sb_norm = slycot.ab13dd("C", "I", "S", "D", n, m, p, A, np.eye(n), B, C, D)[0]
    assert sb_norm == pytest.approx(gam, rel=0.01)
    assert ours.gamma_opt == pytest.approx(gam, rel=0.01)


def test_preflight_rejects_zero_control_weight():
    # Strictly proper plant and rho = 0: u reaches no performance output directly.
    P = _sensitivity_plant(ct.tf([3.0], [1.0, 2.0, 1.0]), ct.tf([0.5, 2.0], [1.0, 0.02]), 0.0)
    with pytest.raises(DesignError, match="rank D12"):
        preflight(P)


def test_preflight_rejects_plant_integrator_without_disturbance_channel():
    gp = axis_plant(paper.gxx(), paper_weights("x"), integrator="disturbance", delay_s=37.5e-6)
    P = gp.P
    # Drop the d_i input: the exact 1/s is then not excited from w.
    keep = [0, 1, 3]
    P2 = ct.ss(P.A, P.B[:, keep], P.C, P.D[:, keep])
    with pytest.raises(DesignError, match="imaginary-axis zeros of w -> y"):
        preflight(P2)
    preflight(P)      # with d_i it passes


def test_infeasible_range_raises_with_advice():
    gp = axis_plant(paper.gxx(), paper_weights("x"), integrator="shift", delay_s=37.5e-6)
    with pytest.raises(DesignError, match="no feasible gamma up to gamma_max = 1.5"):
        hinfsyn(gp.P, 1, 1, gamma_max=1.5)


def test_verifier_refuses_broken_controller():
    gp = axis_plant(paper.gxx(), paper_weights("x", 1e-3), integrator="shift", delay_s=37.5e-6)
    res = hinfsyn(gp.P, 1, 1, backoff=1.005)
    verify(gp.P, res.controller, res.gamma)          # the real one passes
    broken = ct.ss(res.controller.A, res.controller.B, res.controller.C * 3.0, res.controller.D * 3.0)
    with pytest.raises(DesignError, match="closed-loop stability|achieved norm"):
        verify(gp.P, broken, res.gamma)
    with pytest.raises(DesignError, match="below the claimed gamma"):
        verify(gp.P, res.controller, res.gamma * 1.5)
    flipped = ct.ss(res.controller.A, res.controller.B, -res.controller.C, -res.controller.D)
    with pytest.raises(DesignError, match="closed-loop stability"):
        verify(gp.P, flipped, res.gamma)


def test_verifier_refuses_unscaled_slycot_result(monkeypatch):
    # Issue #5's trap: SB10AD on the paper's weights in seconds and rad/s reports a gamma its
    # controller does not achieve. The verifier must refuse exactly those results.
    pytest.importorskip("slycot")
    # The models, weights and Pade delay realized by python-control's slycot path (TD04AD), as issue #5
    # had them; on the design's own realizations (scipy's canonical form) SB10AD fails outright instead.
    import nanoscan.design.plant as plant_mod

    monkeypatch.setattr(plant_mod, "tf2ss", lambda num, den: ct.tf2ss(ct.tf(num, den), method="slycot"))
    W = Weights(w_p=ct.tf2ss(paper.w_p(), method="slycot"), w_bp=ct.tf2ss(paper.w_bpx(), method="slycot"),
                w_u=1e-2, name="paper")
    gp = axis_plant(ct.tf2ss(paper.gxx(), method="slycot"), W, integrator="shift", eps_rad_s=1.0, delay_s=37.5e-6)
    K, CL, gam, _ = ct.hinfsyn(gp.P, 1, 1)
    true = hinf_norm(lft_lower(gp.P, K))[0]
    assert true > 10 * gam          # the reported gamma is far from what the controller does
    with pytest.raises(DesignError, match="above the claimed gamma|closed-loop stability"):
        verify(gp.P, K, gam)
    ours = hinfsyn(gp.P, 1, 1)
    verify(gp.P, ours.controller, ours.gamma)


def test_closed_loop_norm_matches_slycot_ab13dd_when_installed():
    slycot = pytest.importorskip("slycot")
    gp = axis_plant(paper.gxx(), paper_weights("x", 3e-4), integrator="shift", eps_rad_s=19.87, delay_s=37.5e-6)
    res = hinfsyn(gp.P, 1, 1)
    cl = lft_lower(gp.P, res.controller)
    A, B, C, D = (np.asarray(m, float) for m in (cl.A, cl.B, cl.C, cl.D))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    ref = slycot.ab13dd("C", "I", "S", "D", n, m, p, A, np.eye(n), B, C, D)[0]
    assert hinf_norm(cl)[0] == pytest.approx(ref, rel=1e-4)
    assert ref <= res.gamma * 1.01


def _random_plant(rng):
    n = int(rng.integers(2, 7))
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(-0.5, 0.5)) * np.eye(n)   # some open-loop unstable
    B, C = rng.standard_normal((n, 3)), rng.standard_normal((3, n))
    D = np.zeros((3, 3))
    D[:2, :2] = 0.3 * rng.standard_normal((2, 2))     # general D11
    D[0, 2] = 0.2 * rng.standard_normal()              # D12 not orthogonal to D11's rows
    D[1, 2] = 1.0
    D[2, 1] = 1.0
    return ct.ss(A, B, C, D)


@pytest.mark.slow   # SB10AD (started at gamma = 1e100 by python-control) takes ~1 s per plant
def test_random_plants_achieve_gamma_and_match_sb10ad_where_it_checks_out():
    pytest.importorskip("slycot")
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(20):
        P = _random_plant(rng)
        ours = hinfsyn(P, 1, 1, gamma_tol=1e-4)
        assert abs(hinf_norm(lft_lower(P, ours.controller))[0] / ours.gamma - 1) < 0.01
        K, _, gam, _ = ct.hinfsyn(P, 1, 1)
        if abs(hinf_norm(lft_lower(P, K))[0] / gam - 1) < 0.01:     # SB10AD's own result checks out
            checked += 1
            assert ours.gamma_opt == pytest.approx(gam, rel=0.01)
    assert checked >= 10


@pytest.mark.parametrize("hint", [(0.5, 0.8), (10.0, 20.0), (2.0, 3.0), (2.55, 2.6)])
def test_gamma_hint_never_changes_the_answer(hint):
    gp = axis_plant(paper.gxx(), paper_weights("x", 1e-3), integrator="shift", eps_rad_s=19.87, delay_s=37.5e-6)
    ref = hinfsyn(gp.P, 1, 1)
    got = hinfsyn(gp.P, 1, 1, gamma_hint=hint)
    assert got.gamma_opt == pytest.approx(ref.gamma_opt, rel=2e-3)
    assert hinf_norm(lft_lower(gp.P, got.controller))[0] <= got.gamma * (1 + 1e-6)


def test_preflight_names_an_unstabilizable_and_an_undetectable_mode():
    # x1' = x1 + w (unstable, u does not reach it), x2' = -x2 + u; z = [x1 + x2; u]; y = x2 + w.
    A = np.diag([1.0, -1.0])
    B = np.array([[1.0, 0.0], [0.0, 1.0]])
    C = np.array([[1.0, 1.0], [0.0, 0.0], [0.0, 1.0]])
    D = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    with pytest.raises(DesignError, match="stabilizability.*1\\+0j rad/s"):
        preflight(ct.ss(A, B, C, D))
    # Now u reaches x1 but y does not see it.
    B2 = np.array([[1.0, 1.0], [0.0, 1.0]])
    with pytest.raises(DesignError, match="detectability.*1\\+0j rad/s"):
        preflight(ct.ss(A, B2, C, D))
