"""Square-root Lyapunov solvers (Hammarling's method) against closed forms, scipy and SLICOT SB03OD."""
import numpy as np
import pytest
import scipy.linalg as sla

from nanoscan.design.lyapunov import continuous_lyapunov_factor, discrete_lyapunov_factor

EPS = np.finfo(float).eps


def _rot(theta):
    return np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])


def _stable(rng, n, discrete):
    A = rng.standard_normal((n, n))
    lam = np.linalg.eigvals(A)
    return 0.9 * A / np.max(np.abs(lam)) if discrete else A - (np.max(lam.real) + 0.5) * np.eye(n)


def test_first_order_factors_are_the_closed_form():
    # x' = -a x + b u: X = b^2 / (2 a);  x+ = a x + b u: X = b^2 / (1 - a^2).
    assert continuous_lyapunov_factor([[-3.0]], [[2.0]])[0, 0] == pytest.approx(2.0 / np.sqrt(6.0), rel=4 * EPS)
    assert discrete_lyapunov_factor([[0.6]], [[-2.0]])[0, 0] == pytest.approx(2.0 / 0.8, rel=4 * EPS)


def test_second_order_mode_gramian_is_the_closed_form():
    # A = [[0, w], [-w, -2 zeta w]], B = [0, w]': A X + X A' + B B' = 0 is solved by X = w / (4 zeta) I
    # (A + A' = diag(0, -4 zeta w)). The discrete rotation A = r R(theta), B = b I: X = b^2 / (1 - r^2) I.
    w, zeta = 2 * np.pi * 1e3, 0.01
    U = continuous_lyapunov_factor([[0.0, w], [-w, -2 * zeta * w]], [[0.0], [w]])
    assert np.allclose(U, np.sqrt(w / (4 * zeta)) * np.eye(2), rtol=50 * EPS, atol=50 * EPS * np.sqrt(w / (4 * zeta)))
    r, b = 0.97, 0.3
    U = discrete_lyapunov_factor(r * _rot(0.4), b * np.eye(2))
    assert np.allclose(U, b / np.sqrt(1 - r * r) * np.eye(2), rtol=50 * EPS, atol=50 * EPS)


@pytest.mark.parametrize("discrete", [False, True])
def test_tiny_singular_value_of_the_factor_is_accurate_to_eps(discrete):
    # diag(-1, -2) with b = [1, delta] (continuous) or diag(1/2, 1/4) (discrete) has the closed-form factor
    #   continuous: U = [[1/(3 sqrt 2), 2/3], [0, delta/2]],  det U = delta / (6 sqrt 2)
    #   discrete:   U = [[4/sqrt 147, 2 sqrt 15 / 7], [0, 4 delta / sqrt 15]],  det U = 16 delta / sqrt(147 * 15)
    # (U22 = sqrt(X22), U12 = X12 / U22, U11^2 = X11 - U12^2). Rotated by 30 degrees the Gramian's entries
    # are all O(1) while its small eigenvalue is O(delta^2) = 1e-24: forming X first leaves that eigenvalue
    # an error of eps, i.e. sqrt(eps) = 1.5e-8 in the factor's; the factor itself must be right to ~eps ||U||.
    delta = 1e-12
    if discrete:
        lam, U0 = [0.5, 0.25], np.array([[4 / np.sqrt(147), 2 * np.sqrt(15) / 7], [0.0, 4 * delta / np.sqrt(15)]])
    else:
        lam, U0 = [-1.0, -2.0], np.array([[1 / (3 * np.sqrt(2)), 2 / 3], [0.0, delta / 2]])
    R = _rot(np.pi / 6)
    A, B = R @ np.diag(lam) @ R.T, R @ np.array([[1.0], [delta]])
    U = (discrete_lyapunov_factor if discrete else continuous_lyapunov_factor)(A, B)
    s_ref = np.linalg.svd(U0, compute_uv=False)         # of the exact triangular U0 (rotation-invariant)
    s_ref[1] = abs(np.linalg.det(U0)) / s_ref[0]        # the small one from det U0 = U11 U22, exactly
    s = np.linalg.svd(U, compute_uv=False)
    assert np.all(np.abs(s - s_ref) <= 20 * EPS * s_ref[0])
    assert s[1] == pytest.approx(s_ref[1], rel=1e-3)    # 1.7e-13 relative to ||U|| 0.7, to 3 digits
    assert np.allclose(np.triu(U), U) and np.all(np.diag(U) >= 0)


@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("n, m", [(1, 1), (5, 2), (8, 1), (6, 9)])
def test_factor_squares_to_scipys_solution_on_well_conditioned_cases(discrete, n, m):
    rng = np.random.default_rng(100 * n + m)
    A, B = _stable(rng, n, discrete), rng.standard_normal((n, m))
    if discrete:
        U, X = discrete_lyapunov_factor(A, B), sla.solve_discrete_lyapunov(A, B @ B.T)
    else:
        U, X = continuous_lyapunov_factor(A, B), sla.solve_continuous_lyapunov(A, -B @ B.T)
    assert U.dtype == np.float64 and np.allclose(np.triu(U), U) and np.all(np.diag(U) >= 0)
    assert np.linalg.norm(U @ U.T - X) <= 1e-12 * np.linalg.norm(X)


@pytest.mark.parametrize("discrete", [False, True])
def test_complex_matrices_give_the_complex_factor(discrete):
    rng = np.random.default_rng(7)
    n = 5
    A = _stable(rng, n, discrete) * (1 + 0.2j)
    A = 0.9 * A / np.max(np.abs(np.linalg.eigvals(A))) if discrete else A - 0.5 * np.eye(n)
    B = rng.standard_normal((n, 2)) + 1j * rng.standard_normal((n, 2))
    if discrete:
        U, X = discrete_lyapunov_factor(A, B), sla.solve_discrete_lyapunov(A, B @ B.conj().T)
    else:
        U, X = continuous_lyapunov_factor(A, B), sla.solve_continuous_lyapunov(A, -B @ B.conj().T)
    assert np.linalg.norm(U @ U.conj().T - X) <= 1e-12 * np.linalg.norm(X)
    assert np.allclose(np.triu(U), U) and np.allclose(np.diag(U).imag, 0.0)


@pytest.mark.parametrize("dico", ["C", "D"])
def test_factor_matches_slicot_sb03od(dico):
    # SB03OD with trans = 'T' solves A X + X A' = -B B' (or A X A' - X = -B B') for the upper-triangular
    # U with X = U U'; the factor with a non-negative diagonal is unique, so the two must agree entrywise.
    slycot = pytest.importorskip("slycot", reason="slycot (SLICOT SB03OD oracle) is not installed")
    rng = np.random.default_rng(11)
    n, m = 7, 3
    A, B = _stable(rng, n, dico == "D"), rng.standard_normal((n, m))
    Bp = np.hstack([B, np.zeros((n, n - m))])           # the wrapper wants n columns; B B' is unchanged
    Us, scale, _ = slycot.sb03od(n, n, A.copy(), np.zeros((n, n)), Bp.copy(), dico, trans="T")
    Us = np.triu(Us[:n, :n]) / scale
    U = (discrete_lyapunov_factor if dico == "D" else continuous_lyapunov_factor)(A, B)
    assert np.max(np.abs(U - Us)) <= 1e-12 * np.max(np.abs(Us))


def test_zero_input_gives_a_zero_factor_and_empty_is_empty():
    assert np.array_equal(continuous_lyapunov_factor(-np.eye(3), np.zeros((3, 1))), np.zeros((3, 3)))
    assert discrete_lyapunov_factor(np.zeros((0, 0)), np.zeros((0, 1))).shape == (0, 0)


def test_refuses_unstable_or_misshaped_input():
    with pytest.raises(ValueError, match=r"A must be Hurwitz .* got max Re\(eigenvalue\) 0.5"):
        continuous_lyapunov_factor([[0.5]], [[1.0]])
    with pytest.raises(ValueError, match=r"A must be Schur-stable .* got max \|eigenvalue\| 1"):
        discrete_lyapunov_factor([[1.0]], [[1.0]])
    with pytest.raises(ValueError, match=r"B must have 2 rows .* got shape \(3, 1\)"):
        continuous_lyapunov_factor(-np.eye(2), np.ones((3, 1)))
    with pytest.raises(ValueError, match="A must be a square matrix; got shape"):
        continuous_lyapunov_factor(np.ones((2, 3)), np.ones((2, 1)))
    with pytest.raises(ValueError, match="must be finite"):
        continuous_lyapunov_factor([[-1.0]], [[np.nan]])


@pytest.mark.parametrize("dtype", [float, complex])
def test_a_subnormal_diagonal_keeps_the_triangular_factor_finite(dtype):
    # d / |d| overflows for a subnormal d; the factor of a Gramian at the stability limit became NaN
    # (random_stage(0)'s hinf-mimo design: "array must not contain infs or NaNs")
    from nanoscan.design.lyapunov import _triangular

    M = np.array([[3e-310, 2.0], [0.0, 1.5]], dtype=dtype) * (1j if dtype is complex else 1)
    R = _triangular(M)
    assert np.all(np.isfinite(R)) and np.allclose(R @ R.conj().T, M @ M.conj().T, rtol=1e-12, atol=1e-300)
    assert np.all(np.diag(R).real >= 0) and np.allclose(np.tril(R, -1), 0)
