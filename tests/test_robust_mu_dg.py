"""The converged D-G bound (robust/mu_dg.py) against closed forms, its certificate, and its lower bound."""
import numpy as np
import pytest

from nanoscan.robust.margins import mu_diag2
from nanoscan.robust.mu_dg import certify, dg_bound, real_lower


def _rank_one_mixed_mu(c: np.ndarray) -> float:
    """mu of a b^T over real scalars, c_i = a_i b_i: min_x sum |Re c_i + x Im c_i| (Chen, Fan & Nett 1994),
    a convex piecewise-linear function of x: its minimum is at a breakpoint x = -Re c_i / Im c_i."""
    xs = -c.real[c.imag != 0] / c.imag[c.imag != 0]
    return float(min(np.sum(np.abs(c.real + x * c.imag)) for x in xs))


def test_real_rank_one_equals_the_sum_of_products():
    rng = np.random.default_rng(3)
    for _ in range(10):
        a, b = rng.standard_normal(4), rng.standard_normal(4)
        r = dg_bound(np.outer(a, b))
        assert r.beta == pytest.approx(np.sum(np.abs(a * b)), rel=1e-4)       # closed form, real rank one


def test_complex_rank_one_equals_the_mixed_formula():
    rng = np.random.default_rng(4)
    for _ in range(10):
        a = rng.standard_normal(3) + 1j * rng.standard_normal(3)
        b = rng.standard_normal(3) + 1j * rng.standard_normal(3)
        exact = _rank_one_mixed_mu(a * b)
        assert dg_bound(np.outer(a, b)).beta == pytest.approx(exact, rel=1e-3, abs=1e-6)


def test_two_complex_scalars_d_scaling_is_exact():
    rng = np.random.default_rng(5)
    M = rng.standard_normal((20, 2, 2)) + 1j * rng.standard_normal((20, 2, 2))
    got = [dg_bound(m, real=[False, False]).beta for m in M]
    np.testing.assert_allclose(got, mu_diag2(M), rtol=1e-4)


def test_bound_comes_with_its_certificate():
    rng = np.random.default_rng(6)
    for _ in range(10):
        s = np.exp(rng.uniform(-8, 8, 5))                                      # rows/columns 1e7 apart
        M = s[:, None] * (rng.standard_normal((5, 5)) + 1j * rng.standard_normal((5, 5))) / s[None, :]
        r = dg_bound(M)
        X = M.conj().T @ (r.d[:, None] * M) + 1j * (r.g[:, None] * M - M.conj().T * r.g[None, :])
        Y = (X - r.beta ** 2 * np.diag(r.d)) / np.sqrt(np.outer(r.d, r.d))
        assert np.linalg.eigvalsh(0.5 * (Y + Y.conj().T))[-1] <= 1e-9 * r.beta ** 2
        assert r.beta == certify(M, r.d, r.g)
        assert r.beta <= np.linalg.norm(M, 2) * (1 + 1e-12)


def test_lower_bound_is_a_destabilising_delta_below_the_upper_bound():
    rng = np.random.default_rng(7)
    found = 0
    for _ in range(30):
        M = rng.standard_normal((4, 4)) + 0.3j * rng.standard_normal((4, 4))
        param = np.array([0, 0, 1, 2])                                         # a repeated scalar and two scalars
        lo, up = real_lower(M, param), dg_bound(M).beta
        assert lo.value <= up * (1 + 1e-6)
        if lo.value > 0:
            found += 1
            delta = lo.delta[param]
            assert np.abs(lo.delta).max() == pytest.approx(1 / lo.value)
            assert abs(np.linalg.det(np.eye(4) - M * delta[None, :])) < 1e-8
    assert found >= 10
