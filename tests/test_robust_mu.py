"""The D-G upper bound of mu: an upper bound of exact real mu, and against the exact bisection."""
import io

import numpy as np
import pytest

from nanoscan import progress
from nanoscan.robust import boundary
from nanoscan.robust.margins import mu_diag2
from nanoscan.robust.mu import mu_bound, mu_upper_dg


def _real_mu_two_scalars(M: np.ndarray) -> float:
    """Exact mu of diag(d1, d2), d real: on det(I - M diag(d1, d2)) = 0, d2 is a Moebius map of d1;
    scan d1 for the real roots of Im d2, refine each, keep the smallest max(|d1|, |d2|)."""
    m11, m22, det = M[0, 0], M[1, 1], np.linalg.det(M)
    d2 = lambda d1: (1 - m11 * d1) / (m22 - det * d1)  # noqa: E731
    x = np.concatenate([-np.geomspace(1e3, 1e-3, 20000), np.geomspace(1e-3, 1e3, 20000)])
    im = np.imag(d2(x))
    best = np.inf
    for k in np.nonzero(np.diff(np.signbit(im)))[0]:
        a, b = x[k], x[k + 1]
        for _ in range(80):
            m = 0.5 * (a + b)
            if np.signbit(np.imag(d2(m))) == np.signbit(np.imag(d2(a))):
                a = m
            else:
                b = m
        z = d2(0.5 * (a + b))
        if abs(z.imag) < 1e-6 * max(1.0, abs(z)):
            best = min(best, max(abs(0.5 * (a + b)), abs(z.real)))
    return 0.0 if not np.isfinite(best) else 1.0 / best


def test_dg_bound_is_an_upper_bound_of_exact_real_mu():
    rng = np.random.default_rng(11)
    ratios = []
    for _ in range(30):
        M = rng.standard_normal((2, 2)) + 0.5j * rng.standard_normal((2, 2))
        exact = _real_mu_two_scalars(M)
        ub, _ = mu_upper_dg(M)
        assert ub >= exact * (1 - 1e-6)
        assert ub <= mu_diag2(M[None])[0] * (1 + 1e-6)      # never above the complex-mu D bound
        if exact > 0:
            ratios.append(ub / exact)
    assert np.median(ratios) < 1.1                           # and close to exact typically


def test_one_real_scalar_of_a_complex_gain_is_not_destabilising():
    # 1x1: det(1 - m d) = 0 needs d = 1/m real; for complex m, real mu = 0 (G scaling finds it).
    assert mu_upper_dg(np.array([[0.3 + 0.4j]]))[0] < 1e-3
    assert mu_upper_dg(np.array([[-0.7 + 0j]]))[0] == pytest.approx(0.7, rel=1e-6)


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_mu_bound_against_bisection_on_paper_design(yong2009, paper_design):
    """1/mu scales the box to the one the bound guarantees: inside the exact (bisection) interval."""
    ctrl = paper_design.controller
    iv = boundary(yong2009, ctrl, "f1_scale")
    exact_half_width = min(1 - iv.low, iv.high - 1)
    mu_f = mu_bound(yong2009, ctrl, f1_range=0.1, gain_range=0.0)
    guaranteed = 0.1 / mu_f.peak
    assert guaranteed <= exact_half_width * 1.02               # an upper bound of mu (the emulation approximation: 2 %)
    assert guaranteed >= 0.6 * exact_half_width                # and not far off
    g = boundary(yong2009, ctrl, "gain_x_scale")
    mu_g = mu_bound(yong2009, ctrl, f1_range=0.0, gain_range=0.1)
    assert 0.1 / mu_g.peak <= (g.high - 1) * 1.02


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_mu_bound_shows_its_frequencies_as_progress(yong2009, paper_design):
    term = _Terminal()
    progress.configure(enabled=None, stream=term)
    try:
        res = mu_bound(yong2009, paper_design.controller, freq_hz=np.geomspace(100.0, 5000.0, 6))
    finally:
        progress.configure(enabled=False)
    assert res.upper.size == 6
    assert "mu upper bound" in term.getvalue() and "/6 frequencies" in term.getvalue()
