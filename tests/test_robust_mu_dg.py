"""The converged D-G bound (robust/mu_dg.py) against closed forms, its certificate, and its lower bound."""
import numpy as np
import pytest

from nanoscan.robust.margins import mu_diag2
from nanoscan.robust.mu_dg import certify, certify_full, dg_bound, dg_bound_full, real_lower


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


def test_one_full_complex_block_is_sigma_max():
    # one complex full block: mu = sigma_max (D = d I commutes with it and cannot lower it)
    rng = np.random.default_rng(8)
    for _ in range(5):
        M = rng.standard_normal((4, 4)) + 1j * rng.standard_normal((4, 4))
        r = dg_bound(M, groups=np.zeros(4, int), real=np.zeros(4, bool))
        assert r.beta == pytest.approx(np.linalg.norm(M, 2), rel=1e-9)


def test_two_full_complex_blocks_equal_the_d_scaling_optimum():
    # two complex full blocks (2x2 and 3x3): mu = min over d of sigma_max(D M D^-1), D = diag(d I2, I3),
    # exact for up to three full blocks (Doyle 1982); sigma_max is convex in log d: a bounded scalar search
    from scipy.optimize import minimize_scalar

    rng = np.random.default_rng(9)
    groups = np.array([0, 0, 1, 1, 1])
    for _ in range(5):
        s = np.exp(rng.uniform(-3, 3, 2))[groups]
        M = s[:, None] * (rng.standard_normal((5, 5)) + 1j * rng.standard_normal((5, 5))) / s[None, :]

        def smax(x):
            d = np.exp(np.where(groups == 0, x, 0.0))
            return np.linalg.norm(d[:, None] * M / d[None, :], 2)

        exact = minimize_scalar(smax, bounds=(-20, 20), method="bounded", options={"xatol": 1e-10}).fun
        r = dg_bound(M, groups=groups, real=np.zeros(5, bool))
        assert r.beta == pytest.approx(exact, rel=1e-4)
        assert r.beta == certify(M, r.d, r.g)


def test_repeated_real_scalar_bound_is_at_least_its_largest_real_eigenvalue():
    # one repeated real scalar delta I: mu = the largest |real eigenvalue| (real_lower is exact there); the
    # diagonal D-G bound is an upper bound of it, and certified
    rng = np.random.default_rng(10)
    for _ in range(10):
        lam = np.concatenate([rng.uniform(-2, 2, 1), rng.standard_normal(3) + 1j * rng.standard_normal(3)])
        V = rng.standard_normal((4, 4)) + 1j * rng.standard_normal((4, 4))
        M = V @ np.diag(lam) @ np.linalg.inv(V)                             # one real eigenvalue, lam[0]
        lo = real_lower(M, np.zeros(4, int))
        assert lo.value == pytest.approx(abs(lam[0].real), rel=1e-9)
        r = dg_bound(M)
        assert r.beta >= lo.value * (1 - 1e-9) and r.beta == certify(M, r.d, r.g)


def _scan_lower(M, param, grid):
    """mu >= 1/min max|delta| over det(I - M Delta) = 0, Delta = diag(dq on the 0 channels, x, y): four
    determinants per grid value of dq (det is affine in x and in y), the real roots of Im y(x) = 0."""
    k = M.shape[0]
    c = []
    for x, y in ((0, 0), (1, 0), (0, 1), (1, 1)):
        dl = np.where(param[None, :] == 0, grid[:, None], np.where(param == 1, x, y)[None, :])
        c.append(np.linalg.det(np.eye(k)[None] - M[None] * dl[:, None, :]))
    c0, c1, c2, c3 = c[0], c[1] - c[0], c[2] - c[0], c[3] - c[1] - c[2] + c[0]
    qa, qb, qc = (c1 * np.conj(c3)).imag, (c0 * np.conj(c3) + c1 * np.conj(c2)).imag, (c0 * np.conj(c2)).imag
    disc = np.sqrt(np.maximum(qb * qb - 4 * qa * qc, 0.0))
    best = np.inf
    for x in ((-qb + disc) / (2 * qa), (-qb - disc) / (2 * qa)):
        y = (-(c0 + c1 * x) / (c2 + c3 * x)).real
        ok = (qb * qb - 4 * qa * qc >= 0) & np.isfinite(x) & np.isfinite(y)
        best = min(best, np.max(np.abs(np.stack([grid, x, y])), axis=0)[ok].min())
    return 1.0 / best


@pytest.mark.parametrize("defective", [False, True])
def test_real_lower_matches_a_scan_of_determinants(defective):
    # a repeated scalar on two channels and two single scalars; defective: the repeated block's M_QQ is a
    # Jordan block (its eigenvectors are singular: real_lower takes its QR path)
    rng = np.random.default_rng(12)
    param = np.array([0, 0, 1, 2])
    for _ in range(3):
        M = rng.standard_normal((4, 4)) + 0.3j * rng.standard_normal((4, 4))
        if defective:
            M[:2, :2] = [[0.8, 1.0], [0.0, 0.8]]
        lo = real_lower(M, param)
        scan = _scan_lower(M, param, np.linspace(-4.0, 4.0, 80001))
        assert lo.value >= scan * (1 - 1e-9)                  # never a worse Delta than the scan's
        assert lo.value == pytest.approx(scan, rel=1e-3)      # and the same one (the scan's spacing 1e-4)
        delta = lo.delta[param]
        assert abs(np.linalg.det(np.eye(4) - M * delta[None, :])) < 1e-8


def test_stacked_osborne_balances_each_matrix_as_alone():
    from nanoscan.robust.mu_dg import osborne

    rng = np.random.default_rng(13)
    s = np.exp(rng.uniform(-8, 8, (6, 5)))
    M = s[:, :, None] * (rng.standard_normal((6, 5, 5)) + 1j * rng.standard_normal((6, 5, 5))) / s[:, None, :]
    M[2, 1, :] = 0.0                                                        # a zero row: that channel is left alone
    for groups in (None, np.array([0, 0, 1, 2, 2])):
        np.testing.assert_array_equal(osborne(M, groups), np.array([osborne(m, groups) for m in M]))


# --- full Hermitian D and G on repeated real scalars (dg_bound_full) ------------------------------

def _similar(rng, lam):
    """M = T diag(lam) T^-1 with T a random ill-conditioned complex matrix (no diagonal D undoes it)."""
    k = len(lam)
    T = rng.standard_normal((k, k)) + 1j * rng.standard_normal((k, k))
    T = T @ np.diag(np.geomspace(1.0, 30.0, k)) @ np.linalg.qr(rng.standard_normal((k, k)))[0]
    return T @ np.diag(lam) @ np.linalg.inv(T)


def test_full_d_makes_a_repeated_real_scalar_exact_where_diagonal_d_cannot():
    # One real scalar repeated k times: mu(M) = the largest |real eigenvalue| (det(I - d M) = 0 needs 1/d an
    # eigenvalue). With D = T^-H T^-1, D^1/2 M D^-1/2 is normal, so full D (and G for the complex eigenvalues)
    # reaches it; a diagonal D cannot undo T.
    rng = np.random.default_rng(11)
    for _ in range(8):
        lam = np.array([0.8, -0.3, 2.0j, 0.5 + 1.5j])
        M = _similar(rng, lam)
        param = np.zeros(4, int)
        diag = dg_bound(M)
        full = dg_bound_full(M, param, start=diag)
        assert full.beta == pytest.approx(0.8, rel=2e-3)
        assert full.beta >= 0.8 * (1 - 1e-9)                                  # never below the exact value
        assert diag.beta > 1.2 * full.beta                                    # the diagonal bound is far off here
        assert full.beta == pytest.approx(certify_full(M, full.d, full.g), rel=1e-12)


def test_full_bound_lies_between_the_lower_bound_and_the_diagonal_bound():
    # Mixed structure: a scalar repeated 3 times and two single scalars (the shape of mu.py's f1 and gains).
    rng = np.random.default_rng(12)
    param = np.array([0, 0, 0, 1, 2])
    tighter = 0
    for _ in range(15):
        s = np.exp(rng.uniform(-4, 4, 5))
        M = s[:, None] * (rng.standard_normal((5, 5)) + 0.5j * rng.standard_normal((5, 5))) / s[None, :]
        diag = dg_bound(M)
        full = dg_bound_full(M, param, start=diag)
        lo = real_lower(M, param).value
        assert lo <= full.beta * (1 + 1e-6)
        assert full.beta <= diag.beta * (1 + 1e-12)
        D, G = full.d, full.g
        assert np.allclose(D, D.conj().T) and np.allclose(G, G.conj().T)
        assert np.linalg.eigvalsh(D)[0] > 0
        off = np.ones((5, 5), bool)
        off[np.ix_([0, 1, 2], [0, 1, 2])] = False
        np.fill_diagonal(off, False)
        assert not np.any(D[off]) and not np.any(G[off])                      # commutes with the structure
        X = M.conj().T @ D @ M + 1j * (G @ M - M.conj().T @ G) - full.beta ** 2 * D
        assert np.linalg.eigvalsh(0.5 * (X + X.conj().T))[-1] <= 1e-8 * full.beta ** 2 * np.linalg.norm(D, 2)
        tighter += full.beta < 0.99 * diag.beta
    assert tighter >= 3


def test_full_bound_of_scalar_channels_is_the_diagonal_bound():
    # With every channel its own parameter the two scaling sets are the same: the same optimum.
    rng = np.random.default_rng(13)
    for _ in range(6):
        M = rng.standard_normal((4, 4)) + 0.4j * rng.standard_normal((4, 4))
        diag = dg_bound(M, rel_tol=1e-8)
        full = dg_bound_full(M, np.arange(4), rel_tol=1e-8)                   # from D = I, G = 0
        assert full.beta == pytest.approx(diag.beta, rel=1e-4)


def test_full_bound_with_complex_blocks_keeps_their_scalings_scalar():
    # D-K's structure: a repeated real scalar (3), a real scalar, a complex scalar and a 2x2 complex full block.
    rng = np.random.default_rng(14)
    param = np.array([0, 0, 0, 1, 2, 3, 3])
    real = np.array([True, True, True, True, False, False, False])
    groups = np.array([0, 1, 2, 3, 4, 5, 5])
    for _ in range(8):
        M = rng.standard_normal((7, 7)) + 1j * rng.standard_normal((7, 7))
        diag = dg_bound(M, groups=groups, real=real)
        full = dg_bound_full(M, param, real=real, start=diag)
        assert full.beta <= diag.beta * (1 + 1e-12)
        D, G = full.d, full.g
        assert np.allclose(D[5:, 5:], D[5, 5] * np.eye(2)) and D[4, 4] > 0      # d I on the complex blocks
        assert not np.any(G[4:, :]) and not np.any(G[:, 4:])                   # no G there
        assert not np.any(D[:3, 3:]) and not np.any(D[3:5, 5:])                 # block diagonal
        assert full.beta == pytest.approx(certify_full(M, D, G), rel=1e-12)
    # two complex scalars: D scaling is exact (the closed form of mu_diag2)
    M = rng.standard_normal((10, 2, 2)) + 1j * rng.standard_normal((10, 2, 2))
    got = [dg_bound_full(m, np.array([0, 1]), real=np.zeros(2, bool), rel_tol=1e-8).beta for m in M]
    np.testing.assert_allclose(got, mu_diag2(M), rtol=1e-4)
