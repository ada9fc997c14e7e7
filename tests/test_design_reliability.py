"""Issue 15 in the design: a peer's zero-optimum test plant, slycot-independent designs, controllers
that do nothing, unstable controllers, and outputs checked before the work."""
import json
import os
import subprocess
import sys
import textwrap

import control as ct
import numpy as np
import pytest

from nanoscan import cli
from nanoscan.design import design_stage, hinfsyn, verify
from nanoscan.design import stage_design
from nanoscan.design.stage_design import controller_stability
from nanoscan.errors import DesignError
from nanoscan.stage import load as load_stage


def _frf_numpy(A, B, C, D, s):
    """C (sI - A)^-1 B + D at the points s, by dense solves (numpy only)."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, D))
    n = A.shape[0]
    out = []
    for sk in np.atleast_1d(s):
        out.append(C @ np.linalg.solve(sk * np.eye(n) - A, B) + D if n else D.astype(complex))
    return np.array(out)


def _closed_loop_peak(P, K, nz, nw):
    """Largest singular value of the closed loop w -> z over a dense grid: python-control's
    interconnect builds the loop (not our lft_lower), numpy evaluates it."""
    Pn = ct.ss(P.A, P.B, P.C, P.D, inputs=[f"w{i}" for i in range(nw)] + ["u"],
               outputs=[f"z{i}" for i in range(nz)] + ["y"])
    Kn = ct.ss(K.A, K.B, K.C, K.D, inputs=["y"], outputs=["u"])
    cl = ct.interconnect([Pn, Kn], inplist=[f"w{i}" for i in range(nw)], outlist=[f"z{i}" for i in range(nz)])
    w = np.concatenate([[0.0], np.logspace(-3, 4, 4000)])
    G = _frf_numpy(cl.A, cl.B, cl.C, cl.D, 1j * w)
    return float(np.max(np.linalg.svd(G, compute_uv=False)[:, 0])), cl


# ---- item 10: python-control's H-infinity test plant (optimal gamma 0) ------------------------

def test_zero_optimum_plant_gives_the_sb10ad_central_controller():
    # python-control's tests/robust_test.py (testHinfsyn): Octave and SLICOT SB10AD give the
    # central controller ss(-3, 1, -1, 0), i.e. K(s) = -1/(s + 3), with which z does not depend on w.
    P = ct.ss(-1, [[1, 1]], [[1], [1]], [[0, 1], [1, 0]])
    res = hinfsyn(P, 1, 1)
    s = 1j * np.array([0.0, 0.3, 1.0, 3.0, 10.0, 100.0])
    got = _frf_numpy(res.controller.A, res.controller.B, res.controller.C, res.controller.D, s)[:, 0, 0]
    np.testing.assert_allclose(got, -1.0 / (s + 3.0), rtol=1e-6, atol=1e-9)
    assert res.at_floor and res.gamma < 1e-3
    peak, cl = _closed_loop_peak(P, res.controller, 1, 1)
    assert peak <= res.gamma                                 # achieved norm verified <= gamma
    assert np.all(np.linalg.eigvals(cl.A).real < 0)
    verify(P, res.controller, res.gamma, at_floor=res.at_floor)


def test_skogestad_postlethwaite_example_2_11_keeps_gamma_1_366():
    # Skogestad & Postlethwaite, Multivariable Feedback Control, Example 2.11 (python-control's
    # mixsyn test): G = 200/((10s+1)(0.05s+1)^2), W_P = (s/M + wb)/(s + wb A), M = 1.5, wb = 10,
    # A = 1e-4, W_u = 1: gamma = 1.37 in the book, 1.366 from SB10AD.
    s = ct.tf([1, 0], [1])
    G = 200 / (10 * s + 1) / (0.05 * s + 1) ** 2
    Wp = (s / 1.5 + 10) / (s + 10 * 1e-4)
    Gs = ct.ss(ct.tf(G.num, G.den), inputs=["u"], outputs=["v"])
    Ws = ct.ss(ct.tf(Wp.num, Wp.den), inputs=["e"], outputs=["z1"])
    Wu = ct.ss([], [], [], [[1.0]], inputs=["u"], outputs=["z2"])
    sm = ct.summing_junction(inputs=["r", "-v"], output="e")
    P = ct.interconnect([Gs, Ws, Wu, sm], inplist=["r", "u"], outlist=["z1", "z2", "e"])
    P = ct.ss(P.A, P.B, P.C, P.D)
    res = hinfsyn(P, 1, 1, gamma_tol=1e-4)
    assert res.gamma_opt == pytest.approx(1.366, rel=2e-3)
    assert not res.at_floor
    peak, _ = _closed_loop_peak(P, res.controller, 2, 1)
    assert peak == pytest.approx(res.gamma, rel=0.01)


# ---- item 11: the same design with slycot blocked and allowed -------------------------------

_RUN = textwrap.dedent("""
    import json, sys
    if sys.argv[1] == "block":
        sys.modules["slycot"] = None
    else:
        import slycot  # noqa: F401  (ImportError: the caller skips)
    import numpy as np
    from nanoscan import paper
    from nanoscan.design import design_stage, hinf_axis
    r = design_stage("yong2009", weights="paper")
    d = hinf_axis(paper.gxx(), "paper", axis="x", wu=3e-4)
    out = {ax: {"gamma": r.axes[ax]["gamma"], "w_u": r.axes[ax]["w_u"], "pm": r.axes[ax]["phase_margin_deg"],
                "stable": r.axes[ax]["controller_stable"], "max_pole": r.axes[ax]["controller_max_pole_abs"],
                "poles": sorted(np.abs(r.designs[ax].controller_d.poles()).tolist())} for ax in "xy"}
    out["tf"] = {"gamma": d.gamma, "poles": sorted(np.abs(d.controller_d.poles()).tolist())}
    print(json.dumps(out))
""")


def _run_env(mode):
    p = subprocess.run([sys.executable, "-c", _RUN, mode], capture_output=True, text=True, env=dict(os.environ),
                       timeout=600)
    if p.returncode and "No module named 'slycot'" in p.stderr:
        pytest.skip("slycot is not installed (allowed-environment leg)")
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_design_is_the_same_with_slycot_blocked_and_allowed():
    blocked, allowed = _run_env("block"), _run_env("allow")
    for ax in ("x", "y"):
        a, b = blocked[ax], allowed[ax]
        assert b["gamma"] == pytest.approx(a["gamma"], rel=0.01)      # the verification tolerance
        assert b["w_u"] == pytest.approx(a["w_u"], rel=1e-9)
        assert b["pm"] == pytest.approx(a["pm"], abs=0.5)
        assert a["stable"] and b["stable"] and max(a["max_pole"], b["max_pole"]) < 1.0
        np.testing.assert_allclose(b["poles"], a["poles"], rtol=1e-3, atol=1e-6)
    # A transfer-function input (Eq. 2) realized by the design itself, not by tf2ss/TD04AD.
    assert allowed["tf"]["gamma"] == pytest.approx(blocked["tf"]["gamma"], rel=1e-6)
    np.testing.assert_allclose(allowed["tf"]["poles"], blocked["tf"]["poles"], rtol=1e-6)


def test_controller_stability_sets_the_integrator_aside():
    # K(z) = 1/(z - 1) * 1/(z - 1.007): the integrator is intended, the pole at 1.007 is not.
    Kd = ct.ss(np.array([[1.0, 1.0], [0.0, 1.007]]), [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]], 1 / 40e3)
    fig = controller_stability(Kd)
    assert fig["controller_max_pole_abs"] == pytest.approx(1.007, rel=1e-12)
    assert not fig["controller_stable"]
    Kd2 = ct.ss(np.array([[1.0, 1.0], [0.0, 0.5]]), [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]], 1 / 40e3)
    assert controller_stability(Kd2) == {"controller_stable": True, "controller_max_pole_abs": pytest.approx(0.5)}


@pytest.fixture(scope="module")
def paper_design():
    return design_stage("yong2009", weights="paper")


def test_design_reports_the_controllers_own_stability(paper_design):
    for ax in ("x", "y"):
        rec = paper_design.axes[ax]
        A = np.asarray(paper_design.designs[ax].controller_d.A)
        lam = np.linalg.eigvals(A)
        lam = np.delete(lam, np.argmin(np.abs(lam - 1.0)))         # the integrator
        assert rec["controller_max_pole_abs"] == pytest.approx(np.max(np.abs(lam)), rel=1e-9)
        assert rec["controller_stable"] is True
        assert paper_design.controller.meta[ax]["controller_stable"] is True
    assert any("controller stable" in line for line in paper_design.summary_lines)
    assert paper_design.warnings == []


def test_an_unstable_controller_is_warned_about(monkeypatch):
    monkeypatch.setattr(stage_design, "controller_stability",
                        lambda Kd, n_integrators=1: {"controller_stable": False, "controller_max_pole_abs": 1.007})
    res = design_stage("yong2009", weights="paper", wu=3e-4)
    assert len(res.warnings) == 2 and all("itself unstable" in w and "1.0070" in w for w in res.warnings)
    assert res.controller.meta["warnings"] == res.warnings
    assert any("UNSTABLE" in line for line in res.summary_lines)


# ---- item 6: a controller that does nothing --------------------------------------------------

def test_design_model_with_dc_gain_1e_9_is_refused():
    G2 = load_stage("yong2009").linear()
    tiny = ct.ss(G2.A, G2.B, np.asarray(G2.C) * 1e-9, np.asarray(G2.D) * 1e-9)
    with pytest.raises(DesignError, match=r"loop bandwidth.*does nothing.*DC gain 1\.\d+e-09"):
        design_stage(tiny, weights="paper", stage=None)


def test_cli_refuses_wu_1e6_in_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "c.json"
    assert cli.main(["design", "yong2009", "--wu", "1e6", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "loop bandwidth" in err[0] and "W_u 1e+06" in err[0]
    assert not out.exists()


# ---- item 3: outputs checked before the work -------------------------------------------------

def test_design_checks_its_outputs_before_designing(tmp_path, capsys, monkeypatch):
    def no_work(*a, **k):
        raise AssertionError("design_stage ran before the output check")

    monkeypatch.setattr(stage_design, "design_stage", no_work)
    (tmp_path / "adir").mkdir()
    assert cli.main(["design", "yong2009", "--out", str(tmp_path / "adir")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "adir" in err[0]
    model = tmp_path / "model.json"
    model.write_text("{}")
    assert cli.main(["design", str(model), "--out", str(model)]) == 2
    assert "is also an input" in capsys.readouterr().err
    assert model.read_text() == "{}"

