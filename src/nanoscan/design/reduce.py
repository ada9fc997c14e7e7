"""Balanced truncation (square-root method) for continuous and discrete models alike.

python-control's ``balred`` treats every model as continuous; here the Gramians' Cholesky factors
come straight from Hammarling's square-root method (``nanoscan.design.lyapunov``), continuous or
discrete by the model's dt. Forming the Gramians first and taking square roots afterwards gave the
small Hankel singular values an error of order sqrt(eps) sigma_1 (issue 19); from the factors each
one is accurate to a small multiple of eps sigma_1 (for a realization not far from balanced).
Unstable and marginal modes (an integrator, z = 1) are split off exactly (ordered real Schur
form + Sylvester equation) and kept; only the stable part is truncated. The cut is never put
between the two Hankel singular values of one lightly damped mode (they come in nearly equal
pairs): the order is raised by one when sigma_r and sigma_{r+1} differ by less than 5 %.
"""
from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg as sla

from nanoscan.design.lyapunov import continuous_lyapunov_factor, discrete_lyapunov_factor
from nanoscan.design.slycot_free import as_ss
from nanoscan.errors import ArgumentError


@dataclass(frozen=True)
class Reduction:
    """Result of ``balanced_truncation``."""

    model: object                 # control.StateSpace of the reduced order, same dt
    order: int                    # total order kept (unstable part + stable part)
    n_unstable: int               # modes kept exactly (unstable or marginal)
    hankel: np.ndarray            # Hankel singular values of the stable part
    error_bound: float            # 2 x sum of the discarded Hankel singular values (H-inf bound)


def _split_stable(A, B, C, dt_s, tol=1e-9):
    """Return (As, Bs, Cs, Au, Bu, Cu): A = blockdiag(As, Au) in a similarity, As stable."""
    n = A.shape[0]
    if dt_s:
        def unstable(re, im=None):
            lam = re if im is None else re + 1j * im
            return np.abs(lam) >= 1.0 - tol
        T, Z, k = sla.schur(A, output="real", sort=lambda x, y: bool(np.abs(x + 1j * y) < 1.0 - tol))
    else:
        T, Z, k = sla.schur(A, output="real", sort=lambda x, y: bool(x < -tol * max(1.0, np.hypot(x, y))))
    # T = [[T11, T12], [0, T22]], T11 (k x k) stable. Solve T11 X - X T22 + T12 = 0 to decouple.
    T11, T12, T22 = T[:k, :k], T[:k, k:], T[k:, k:]
    if 0 < k < n:
        X = sla.solve_sylvester(T11, -T22, -T12)
    else:
        X = np.zeros((k, n - k))
    Bz, Cz = Z.T @ B, C @ Z
    # x = [I X; 0 I] x~ :  B~ = [B1 - X B2; B2],  C~ = [C1, C1 X + C2]
    Bs = Bz[:k] - X @ Bz[k:]
    Bu = Bz[k:]
    Cs = Cz[:, :k]
    Cu = Cz[:, :k] @ X + Cz[:, k:]
    return T11, Bs, Cs, T22, Bu, Cu


def _gramian_factors(A, B, C, dt_s):
    """Return (A, B, C, Lc, Lo) with P = Lc Lc', Q = Lo Lo', after an exact power-of-2 state scaling.

    The Hankel values sv(Lo' Lc) carry an error of about n eps ||Lc|| ||Lo||, i.e. n eps kappa sigma_1
    with kappa = ||Lc|| ||Lo|| / sigma_1 >= 1 (1 when balanced). Scaling state i by a power of 2 near
    sqrt(|Lc_i| / |Lo_i|) (row norms) changes no Hankel value and no rounding, and brings kappa down
    (2075 -> 31 on the paper's X controller).
    """
    factor = discrete_lyapunov_factor if dt_s else continuous_lyapunov_factor
    Lc, Lo = factor(A, B), factor(A.T, C.T)
    lc, lo = np.linalg.norm(Lc, axis=1), np.linalg.norm(Lo, axis=1)
    if np.all(lc > 0) and np.all(lo > 0):
        s = 2.0 ** np.round(0.5 * np.log2(lc / lo))
        if np.any(s != 1.0):
            A, B, C = A / s[:, None] * s[None, :], B / s[:, None], C * s[None, :]
            Lc, Lo = factor(A, B), factor(A.T, C.T)
    return A, B, C, Lc, Lo


def balanced_truncation(sys, order: int | None = None, *, rtol: float | None = None) -> Reduction:
    """Return the ``Reduction`` of ``sys`` to ``order`` states (or the smallest order with bound <= rtol x norm).

    Parameters
    ----------
    sys : control.StateSpace
        Continuous or discrete LTI model.
    order : int, optional
        Total number of states to keep (including the exactly kept unstable/marginal modes).
    rtol : float, optional
        Instead of ``order``: keep the smallest order whose H-inf error bound 2 sum(sigma_discarded)
        is below ``rtol`` x the largest Hankel singular value.
    """
    sys = as_ss(sys)
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0] if A.size else 0
    dt_s = sys.dt if sys.dt and sys.dt is not True else (1.0 if sys.dt is True else 0)
    if order is None and rtol is None:
        raise ArgumentError("give order (states to keep) or rtol (relative error bound)")
    if order is not None and not (isinstance(order, (int, np.integer)) and 0 <= order <= n):
        raise ArgumentError(f"order must be an integer in [0, {n}]; got {order!r}")
    As, Bs, Cs, Au, Bu, Cu = _split_stable(A, B, C, dt_s)
    nu = Au.shape[0]
    ns = As.shape[0]
    if ns == 0:
        return Reduction(model=sys, order=n, n_unstable=nu, hankel=np.zeros(0), error_bound=0.0)
    As, Bs, Cs, Lc, Lo = _gramian_factors(As, Bs, Cs, dt_s)
    U, sv, Vt = np.linalg.svd(Lo.T @ Lc)
    if order is not None:
        r = max(0, order - nu)
        r = min(r, ns)
    else:
        tail = 2 * np.cumsum(sv[::-1])[::-1]          # tail[i] = 2 sum_{j >= i} sv_j
        r = next((i for i in range(ns + 1) if (tail[i] if i < ns else 0.0) <= rtol * sv[0]), ns)
    # Never cut inside a nearly equal pair (one lightly damped mode).
    while 0 < r < ns and (sv[r - 1] - sv[r]) <= 0.05 * sv[r - 1]:
        r += 1
    r = int(r)
    keep = sv[:r] > 1e-300
    r = int(np.count_nonzero(keep))
    S = np.diag(1.0 / np.sqrt(sv[:r]))
    T = Lc @ Vt[:r].T @ S
    Ti = S @ U[:, :r].T @ Lo.T
    Ar, Br, Cr = Ti @ As @ T, Ti @ Bs, Cs @ T
    Afull = sla.block_diag(Ar, Au) if nu else Ar
    Bfull = np.vstack([Br, Bu]) if nu else Br
    Cfull = np.hstack([Cr, Cu]) if nu else Cr
    red = ct.ss(Afull, Bfull, Cfull, D, sys.dt)
    return Reduction(model=red, order=r + nu, n_unstable=nu, hankel=sv,
                     error_bound=float(2 * np.sum(sv[r:])))
