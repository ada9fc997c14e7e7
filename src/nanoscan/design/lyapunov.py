"""Square-root Lyapunov solvers: the Cholesky factor of a Gramian, computed without forming it.

``continuous_lyapunov_factor(A, B)`` returns the upper-triangular ``U`` with ``X = U U'`` solving
``A X + X A' + B B' = 0``; ``discrete_lyapunov_factor(A, B)`` the one solving
``A X A' - X + B B' = 0``. ``A`` must be stable (Hurwitz, or inside the unit circle).

Method: S. J. Hammarling, "Numerical solution of the stable, non-negative definite Lyapunov
equation", IMA J. Numer. Anal. 2 (1982) 303-323, as SLICOT's SB03OD implements it, on the complex
Schur form ``A = Q T Q^H`` (scipy). The factor is built column by column from the last one: with
``T = [[T1, t], [0, tau]]`` and the right-hand factor re-triangularized to ``R = [[R1, r], [0, rho]]``,

- continuous: ``nu = |rho| / sqrt(-2 Re tau)``, ``(T1 + conj(tau) I) u = -(t nu + r conj(alpha))``
  and the next right-hand factor is ``[R1, r - alpha u]``;
- discrete: ``nu = |rho| / sqrt(1 - |tau|^2)``, ``(conj(tau) T1 - I) u = -(conj(tau) t nu + r conj(alpha))``
  and the next one is ``[R1, alpha (T1 u + t nu) - tau r]``,

with ``alpha = rho / nu`` (of modulus ``sqrt(-2 Re tau)``, resp. ``sqrt(1 - |tau|^2)``). Every step
is a triangular solve or an orthogonal (RQ) re-triangularization of a factor, so the factor is
backward stable: its error is a small multiple of eps ||U||, where squaring first and taking a
square root afterwards (``X`` from ``solve_*_lyapunov``, then a Cholesky or eigen-decomposition)
leaves the small singular values of ``U`` an error of order sqrt(eps) ||U||. For a real ``A, B``
the complex factor ``M = Q U_T`` (``X = M M^H``) is made real and triangular by one RQ
decomposition of ``[Re M, Im M]``, which has the same Gram matrix because ``X`` is real.

Why our own code: scipy has no square-root Lyapunov solver, and the one in SLICOT (SB03OD,
reached through slycot) is GPL; no BSD-licensed Python library offered one when this was written.
slycot is only an optional test oracle here. Unlike SB03OD there is no overflow ``scale``: the
Gramians of nanoscan's models are far from overflow.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from nanoscan.errors import ArgumentError, DesignError

__all__ = ["continuous_lyapunov_factor", "discrete_lyapunov_factor"]


def continuous_lyapunov_factor(A, B) -> np.ndarray:
    """Return the upper-triangular ``U`` (diagonal >= 0) with ``X = U U^H`` solving ``A X + X A^H + B B^H = 0``.

    Parameters
    ----------
    A : (n, n) array_like
        Hurwitz matrix (every eigenvalue with a negative real part).
    B : (n, m) array_like
        Input matrix; any m >= 1.
    """
    return _factor(A, B, discrete=False)


def discrete_lyapunov_factor(A, B) -> np.ndarray:
    """Return the upper-triangular ``U`` (diagonal >= 0) with ``X = U U^H`` solving ``A X A^H - X + B B^H = 0``.

    Parameters
    ----------
    A : (n, n) array_like
        Schur-stable matrix (every eigenvalue of modulus below one).
    B : (n, m) array_like
        Input matrix; any m >= 1.
    """
    return _factor(A, B, discrete=True)


def _checked(A, B):
    A = np.atleast_2d(np.asarray(A))
    B = np.asarray(B)
    B = B.reshape(-1, 1) if B.ndim == 1 else B
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ArgumentError(f"A must be a square matrix; got shape {A.shape}")
    if B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ArgumentError(f"B must have {A.shape[0]} rows (the order of A); got shape {B.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ArgumentError("A and B must be finite; got NaN or inf")
    return A, B


def _factor(A, B, *, discrete: bool) -> np.ndarray:
    A, B = _checked(A, B)
    n = A.shape[0]
    real = not (np.iscomplexobj(A) or np.iscomplexobj(B))
    if n == 0:
        return np.zeros((0, 0), dtype=float if real else complex)
    T, Q = sla.schur(A.astype(complex), output="complex")
    lam = np.diag(T)
    if discrete and np.max(np.abs(lam)) >= 1.0:
        raise ArgumentError(f"A must be Schur-stable (|eigenvalues| < 1); got max |eigenvalue| {np.max(np.abs(lam)):.6g}")
    if not discrete and np.max(lam.real) >= 0.0:
        raise ArgumentError(f"A must be Hurwitz (eigenvalues with Re < 0); got max Re(eigenvalue) {np.max(lam.real):.6g}")
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        U = _hammarling(T, _triangular(Q.conj().T @ B), discrete)
        M = Q @ U
    if not np.all(np.isfinite(M)):
        _no_finite_factor(T, discrete)
    if real:
        M = np.hstack([M.real, M.imag])
    return _triangular(M)


def _triangular(M: np.ndarray) -> np.ndarray:
    """Return the (n, n) upper-triangular ``R`` with ``R R^H = M M^H`` and a real diagonal >= 0 (RQ of ``M``)."""
    n, m = M.shape
    if m < n:
        M = np.hstack([M, np.zeros((n, n - m), dtype=M.dtype)])
    R = sla.rq(M, mode="economic")[0]
    d = np.diag(R)
    # the unit factor of each diagonal entry by its angle: d / |d| overflows for a subnormal d (a Gramian
    # at the stability limit), and inf * 0 then turned the whole factor into NaN
    phase = np.exp(1j * np.angle(d)) if np.iscomplexobj(d) else np.where(d < 0, -1.0, 1.0)
    R = R * phase.conj()[None, :]          # scale column j by a unit factor: R R^H unchanged
    if np.isrealobj(R):
        return R
    R[np.diag_indices(n)] = np.abs(d)
    return R


def _hammarling(T: np.ndarray, R: np.ndarray, discrete: bool) -> np.ndarray:
    """Return the upper-triangular factor of the Lyapunov equation in Schur form (T, R upper triangular)."""
    n = T.shape[0]
    U = np.zeros((n, n), dtype=complex)
    for k in range(n - 1, -1, -1):
        tau, rho = T[k, k], R[k, k]
        a = np.sqrt(1.0 - abs(tau) ** 2) if discrete else np.sqrt(-2.0 * tau.real)
        nu = abs(rho) / a
        alpha = a * (rho / abs(rho) if rho != 0 else 1.0)
        U[k, k] = nu
        if k == 0:
            break
        T1, t, r = T[:k, :k], T[:k, k], R[:k, k]
        if discrete:
            u = sla.solve_triangular(np.conj(tau) * T1 - np.eye(k), -(np.conj(tau) * t * nu + r * np.conj(alpha)))
            y = alpha * (T1 @ u + t * nu) - tau * r
        else:
            u = sla.solve_triangular(T1 + np.conj(tau) * np.eye(k), -(t * nu + r * np.conj(alpha)))
            y = r - alpha * u
        U[:k, k] = u
        with np.errstate(over="ignore", invalid="ignore"):
            R = _triangular(np.hstack([R[:k, :k], y[:, None]])) if np.all(np.isfinite(y)) else y
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(R))):
            _no_finite_factor(T, discrete)
    return U


def _no_finite_factor(T: np.ndarray, discrete: bool):
    """Raise the DesignError of a Gramian that overflows: eigenvalues numerically on the stability limit."""
    edge = "unit circle" if discrete else "imaginary axis"
    worst = np.max(np.abs(np.diag(T))) if discrete else np.max(np.diag(T).real)
    raise DesignError(f"the Lyapunov equation has no finite factor: A has eigenvalues too close to the {edge} "
                      f"({'max |eigenvalue|' if discrete else 'max Re(eigenvalue)'} {worst:.6g}) for a balanced "
                      "truncation; the model is numerically at the stability limit")


