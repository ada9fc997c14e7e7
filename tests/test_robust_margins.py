"""Disk margins against python-control's disk_margins (SISO) and a brute-force mu of 2x2 matrices."""
import math

import control as ct
import numpy as np
import pytest
from scipy.optimize import minimize

from nanoscan.robust.margins import disk_from_alpha, disk_margins, frequency_grid, mu_diag2
from nanoscan.sim.loop import controller_ss, discrete_plant

from test_robust_common import integral_controller, random_stage


@pytest.fixture
def no_tb05ad(monkeypatch):
    """python-control's own frequency evaluation, not slycot's TB05AD.

    With slycot importable, python-control 0.10.2 evaluates state-space responses with TB05AD,
    which on these 30-50 state discrete loops is off by O(1) (|S| of the paper design at 3.1 kHz,
    L of an integral loop at 0.4 Hz; docs/design notes list the trap). Its fallback is what this
    oracle means; slycot's AB13MD (the mu bound of the MIMO disk margin) is still used.
    """
    def refuse(self, x):
        raise ImportError("TB05AD not used by this test")

    monkeypatch.setattr(ct.StateSpace, "slycot_laub", refuse)


def _brute_mu(M: np.ndarray) -> float:
    """mu over diag(d1, d2) complex: 1 / min max(|d1|, |d2|) subject to det(I - M diag(d1, d2)) = 0."""
    m11, m22, det = M[0, 0], M[1, 1], np.linalg.det(M)

    def size(p):
        d1 = p[0] + 1j * p[1]
        den = m22 - det * d1
        if abs(den) < 1e-300:
            return 1e300
        return max(abs(d1), abs((1 - m11 * d1) / den))

    r = np.geomspace(1e-3, 1e3, 60)
    th = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    starts = sorted(((size([a * np.cos(t), a * np.sin(t)]), a, t) for a in r for t in th))[:5]
    best = min(minimize(size, [a * np.cos(t), a * np.sin(t)], method="Nelder-Mead",
                        options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 4000}).fun for _, a, t in starts)
    return 1.0 / best


def test_mu_of_two_complex_scalars_matches_brute_force():
    rng = np.random.default_rng(7)
    for _ in range(20):
        M = rng.standard_normal((2, 2)) + 1j * rng.standard_normal((2, 2))
        assert mu_diag2(M[None])[0] == pytest.approx(_brute_mu(M), rel=1e-4)


def test_disk_geometry_closed_form():
    # Seiler, Packard & Gahinet (2020), sigma = 0: gain (1 + a/2)/(1 - a/2), phase 2 atan(a/2)
    d = disk_from_alpha(0.75)
    assert d.gain_db == pytest.approx(20 * math.log10(1.375 / 0.625))
    assert d.phase_deg == pytest.approx(math.degrees(2 * math.atan(0.375)))


@pytest.mark.parametrize("seed", [0] + [pytest.param(k, marks=pytest.mark.slow) for k in (1, 2, 3)])
def test_decoupled_loop_margins_match_python_control_siso(yong2009, seed, no_tb05ad):
    """Decoupled stage, diagonal controller: every disk margin is the SISO one of the weaker axis."""
    st = random_stage(yong2009, np.random.default_rng(400 + seed), coupled=False)
    ctrl = integral_controller(st, 60.0)
    f = frequency_grid(st.fs_hz, 6000)
    dm = disk_margins(st, ctrl, freq_hz=f)
    A, B, C, D = discrete_plant(st)
    Ak, Bk, Ck, Dk = controller_ss(ctrl)
    T = 1.0 / st.fs_hz
    siso = []
    for i in range(2):
        P = ct.ss(A, B[:, i:i + 1], C[i:i + 1], D[i:i + 1, i:i + 1], T)
        K = ct.ss(Ak[i:i + 1, i:i + 1], Bk[i:i + 1, i:i + 1], Ck[i:i + 1, i:i + 1], Dk[i:i + 1, i:i + 1], T)
        m = dm["input"]["loop_at_a_time"]["xy"[i]]
        # python-control on the same grid plus a fine one around our peak (which we refine)
        f_ct = np.sort(np.concatenate([f, np.linspace(m.freq_hz * 0.995, m.freq_hz * 1.005, 2001)]))
        alpha, gm_db, pm_deg = ct.disk_margins(K * P, 2 * np.pi * f_ct, skew=0.0)
        siso.append((alpha, gm_db, pm_deg))
        for side in ("input", "output"):
            m = dm[side]["loop_at_a_time"]["xy"[i]]
            assert m.alpha == pytest.approx(alpha, rel=1e-5)
            assert m.gain_db == pytest.approx(gm_db, rel=1e-5) and m.phase_deg == pytest.approx(pm_deg, rel=1e-5)
    worst = min(s[0] for s in siso)
    for side in ("input", "output"):
        assert dm[side]["multiloop"].alpha == pytest.approx(worst, rel=1e-5)


def test_coupled_multiloop_margin_is_at_most_loop_at_a_time(yong2009, paper_design):
    dm = disk_margins(yong2009, paper_design.controller)
    for side in ("input", "output"):
        ml = dm[side]["multiloop"].alpha
        assert ml <= min(m.alpha for m in dm[side]["loop_at_a_time"].values()) * (1 + 1e-6)
        assert 0.2 < ml < 2.0


def test_coupled_multiloop_matches_python_control_mimo(yong2009, paper_design, no_tb05ad):
    """python-control's MIMO disk_margins (slycot AB13MD's mu bound) on the coupled 2x2 loop."""
    pytest.importorskip("slycot", reason="slycot: python-control's MIMO disk margins need AB13MD")
    ctrl = paper_design.controller
    dm = disk_margins(yong2009, ctrl)
    T = 1.0 / yong2009.fs_hz
    P = ct.ss(*discrete_plant(yong2009), T)
    K = ct.ss(*controller_ss(ctrl), T)
    m = dm["input"]["multiloop"]
    f = np.sort(np.concatenate([frequency_grid(yong2009.fs_hz), np.linspace(m.freq_hz * 0.995, m.freq_hz * 1.005, 401)]))
    alpha, _, _ = ct.disk_margins(K * P, 2 * np.pi * f, skew=0.0)
    assert m.alpha == pytest.approx(alpha, rel=1e-3)
