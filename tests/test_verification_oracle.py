"""``verify``'s two closed-loop norms against an oracle that shares none of nanoscan's norm code.

The oracle evaluates P(jw) = C (jwI - A)^-1 B + D and K(jw) with plain numpy solves, forms the lower
LFT F_l(P, K) = P11 + P12 K (I - P22 K)^-1 P21 per frequency, and takes the largest singular value
over a dense log grid, refined by scipy's bounded scalar search around the grid's highest peaks.
No ``FrfEvaluator``, ``refine_peaks``, ``hinf_norm`` or ``lft_lower`` is used.

Issue 20 item 7: replacing the sweep norm in ``verify`` by the level-set norm (``n_sw = n_bs``)
failed no test, because the two agree on every correct computation. The tests below inject a
wrong level-set norm and require ``verify`` to report (and to act on) the independent one.
"""
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from nanoscan import paper
from nanoscan.design import hinfsyn, paper_weights, verify
from nanoscan.design import verification as verification_mod
from nanoscan.design.plant import axis_plant
from nanoscan.errors import DesignError


def _frf(sys, w_rad_s):
    """Return the (n, p, m) frequency response of a continuous state-space model at ``w_rad_s``."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    s = 1j * np.asarray(w_rad_s, dtype=float)
    if n == 0:
        return np.broadcast_to(D.astype(complex), (s.size, *D.shape)).copy()
    lhs = s[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(lhs, np.broadcast_to(B.astype(complex), (s.size, *B.shape)))
    return C[None] @ X + D[None]


def _lft_sigma(P, K, nmeas, ncon, w_rad_s):
    """Return sigma_max of F_l(P, K)(jw), u = K y, at each w."""
    nz, nw = P.noutputs - nmeas, P.ninputs - ncon
    Pf, Kf = _frf(P, w_rad_s), _frf(K, w_rad_s)
    P11, P12, P21, P22 = Pf[:, :nz, :nw], Pf[:, :nz, nw:], Pf[:, nz:, :nw], Pf[:, nz:, nw:]
    inner = np.eye(nmeas)[None] - P22 @ Kf                       # (I - P22 K), y side
    T = P11 + P12 @ Kf @ np.linalg.solve(inner, P21)
    return np.linalg.svd(T, compute_uv=False)[:, 0]


def oracle_norm(P, K, nmeas=1, ncon=1, n_grid=40_000, peaks=6):
    """Return the H-infinity norm of F_l(P, K): dense grid, then a bounded search around the top peaks."""
    mags = np.concatenate([np.abs(np.linalg.eigvals(np.asarray(M.A, dtype=float))) for M in (P, K)])
    mags = mags[mags > 0]
    w = np.geomspace(mags.min() * 1e-3, mags.max() * 1e3, n_grid)
    sig = _lft_sigma(P, K, nmeas, ncon, w)
    best = float(sig.max())
    interior = np.flatnonzero((sig[1:-1] >= sig[:-2]) & (sig[1:-1] >= sig[2:])) + 1
    for i in interior[np.argsort(sig[interior])[::-1][:peaks]]:
        lo, hi = np.log(w[i - 1]), np.log(w[i + 1])
        r = minimize_scalar(lambda u: -_lft_sigma(P, K, nmeas, ncon, [np.exp(u)])[0], bounds=(lo, hi),
                            method="bounded", options={"xatol": 1e-10})
        best = max(best, -float(r.fun))
    return best


@pytest.fixture(scope="module")
def paper_axis():
    """The X axis of the paper (Eq. 2, Eq. 4-6 weights, W_u = 1e-3) and its H-infinity controller."""
    gp = axis_plant(paper.gxx(), paper_weights("x", 1e-3), integrator="shift", eps_rad_s=1.0, delay_s=37.5e-6)
    res = hinfsyn(gp.P, 1, 1, backoff=1.005)
    return gp, res, oracle_norm(gp.P, res.controller)


def _skewed_level_set(monkeypatch, factor):
    """Make ``verify``'s level-set norm ``factor`` times the true one (a broken level-set computation)."""
    real = verification_mod.hinf_norm

    def skewed(cl, *args, **kwargs):
        n, w = real(cl, *args, **kwargs)
        return n * factor, w

    monkeypatch.setattr(verification_mod, "hinf_norm", skewed)


def test_oracle_lies_between_the_infeasible_level_and_gamma(paper_axis):
    # The oracle itself: the controller was synthesized with a 0.5 % back-off from the optimum, so
    # its closed-loop norm lies between the proven-infeasible level and the claimed gamma.
    gp, res, ref = paper_axis
    assert res.gamma_infeasible * (1 - 1e-6) <= ref <= res.gamma * (1 + 1e-6)


def test_both_reported_norms_match_the_from_scratch_oracle(paper_axis):
    # Measured: both agree with the oracle to 2e-12 (relative) on this axis.
    gp, res, ref = paper_axis
    v = verify(gp.P, res.controller, res.gamma)
    assert v.achieved_norm_sweep == pytest.approx(ref, rel=1e-8)
    assert v.achieved_norm == pytest.approx(ref, rel=1e-8)


def test_reported_sweep_norm_is_the_independent_one_when_the_level_set_is_off(paper_axis, monkeypatch):
    # A level-set norm 0.05 % high passes the 0.1 % cross-check; the sweep norm verify reports must
    # still be the oracle's, not a copy of the level-set figure.
    gp, res, ref = paper_axis
    _skewed_level_set(monkeypatch, 1.0005)
    v = verify(gp.P, res.controller, res.gamma)
    assert v.achieved_norm == pytest.approx(ref * 1.0005, rel=1e-8)
    assert v.achieved_norm_sweep == pytest.approx(ref, rel=1e-8)


@pytest.mark.parametrize("factor", [1.005, 0.995])
def test_a_wrong_level_set_norm_fails_the_cross_check(paper_axis, monkeypatch, factor):
    # 0.5 % off either way is inside the 1 % gamma tolerance: only the independent sweep can see it.
    gp, res, ref = paper_axis
    _skewed_level_set(monkeypatch, factor)
    with pytest.raises(DesignError, match=r"check 'norm cross-check' failed: level-set norm .* sweep norm"):
        verify(gp.P, res.controller, res.gamma)
