"""Continuous-time H-infinity synthesis: Glover-Doyle formulas with general D11, our own code.

The generalized plant ``P`` maps (w, u) -> (z, y) with the last ``ncon`` inputs the control u
and the last ``nmeas`` outputs the measurement y; the controller closes u = K y (lower LFT).

Steps, in order (each undone on the controller at the end):

1. pre-flight checks in engineering terms (``preflight``): rank of D12 and D21, the two
   imaginary-axis conditions as invariant zeros of (A, B2, C1, D12) and (A, B1, C2, D21), and
   stabilizability of (A, B2) / detectability of (C2, A);
2. time scaling s = w0 p (w0 the fastest pole of the plant by default) and state balancing;
3. loop shifting: orthogonal/scaling transforms so D12 = [0; I], D21 = [0, I]; D22 is removed
   (the controller is later wrapped as K = K0 (I + D22 K0)^-1);
4. gamma bisection on the existence conditions of the central controller (Glover & Doyle 1988;
   Zhou, Doyle & Glover, Robust and Optimal Control, Thm. 17.13, the general D11 case):
   gamma > max(|[D1111 D1112]|, |[D1111; D1121]|); the X and Y Riccati equations

       X:  A'X + XA + C1'C1 - (X B + C1' D1.) R^-1 (B' X + D1.' C1) = 0,
           B = [B1 B2], D1. = [D11 D12], R = D1.' D1. - diag(gamma^2 I, 0)
       Y:  the dual with (A', [C1; C2], B1, [D11; D21])

   have stabilizing solutions X, Y >= 0 (Laub's ordered-Schur method during the bisection, and
   ``scipy.linalg.solve_continuous_are`` at the final gamma, which must agree with it; the
   Hamiltonians checked for imaginary-axis eigenvalues first, residuals checked after),
   and rho(X Y) < gamma^2;
5. the central controller at ``backoff`` (1.005 by default) times the smallest feasible gamma
   found: close enough that the achieved norm is within 1 % of the reported gamma, far enough
   from the optimum that I - gamma^-2 Y X stays well conditioned (its condition number is reported).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import control as ct
import numpy as np
import scipy.linalg as sla

from nanoscan.design.slycot_free import as_ss
from nanoscan.errors import ArgumentError, DesignError


@dataclass(frozen=True)
class SynthesisResult:
    """Result of ``hinfsyn``: the controller (continuous, u = K y) and the figures behind it."""

    controller: object              # control.StateSpace, continuous time, physical units
    gamma: float                    # level the central controller was computed at (guaranteed bound)
    gamma_opt: float                # smallest gamma found feasible by the bisection
    gamma_infeasible: float         # largest gamma found infeasible (0 if none below gamma_opt)
    iterations: int
    time_scale_rad_s: float         # w0 of s = w0 p
    riccati: dict                   # condition figures of the final Riccati solutions
    preflight: dict                 # figures of the pre-flight checks
    trace: list = field(default_factory=list)   # (gamma, feasible, reason) of each test
    at_floor: bool = False          # the bisection stopped at its lower bound gamma_min (optimum below it)


@dataclass(frozen=True)
class PlantParts:
    """The blocks of a generalized plant: x' = A x + B1 w + B2 u, z = C1 x + D11 w + D12 u, y = C2 x + D21 w + D22 u."""

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    C2: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    D21: np.ndarray
    D22: np.ndarray

    @property
    def n(self) -> int:
        """Number of states."""
        return self.A.shape[0]


def _split(P, nmeas, ncon) -> PlantParts:
    """Return the ``PlantParts`` of ``P`` with the last ``ncon`` inputs and ``nmeas`` outputs the loop's."""
    A = np.atleast_2d(np.asarray(P.A, dtype=float))
    B = np.atleast_2d(np.asarray(P.B, dtype=float))
    C = np.atleast_2d(np.asarray(P.C, dtype=float))
    D = np.atleast_2d(np.asarray(P.D, dtype=float))
    nw, nz = B.shape[1] - ncon, C.shape[0] - nmeas
    if nw < 1 or nz < 1:
        raise ArgumentError(f"the generalized plant needs at least one exogenous input and one performance output; "
                         f"got {B.shape[1]} inputs with ncon={ncon} and {C.shape[0]} outputs with nmeas={nmeas}")
    return PlantParts(A=A, B1=B[:, :nw], B2=B[:, nw:], C1=C[:nz], C2=C[nz:], D11=D[:nz, :nw], D12=D[:nz, nw:],
                      D21=D[nz:, :nw], D22=D[nz:, nw:])


def _pbh_deficient(A, M, side, tol):
    """Return the eigenvalues of A (with their PBH margin) for which [A - lam I, M] (or its dual) loses rank."""
    out = []
    n = A.shape[0]
    if n == 0 or M.size == 0:
        return [(lam, 0.0) for lam in np.linalg.eigvals(A)] if M.size == 0 and n else []
    scale = max(1.0, np.linalg.norm(A, 2), np.linalg.norm(M, 2))
    for lam in np.linalg.eigvals(A):
        if side == "right":
            T = np.hstack([A - lam * np.eye(n), M])
        else:
            T = np.vstack([A - lam * np.eye(n), M])
        smin = np.linalg.svd(T, compute_uv=False)[-1] / scale
        if smin < tol:
            out.append((lam, smin))
    return out


def _invariant_zeros_tall(A, B, C, D):
    """Return the invariant zeros of (A, B, C, D) with D of full column rank (tall or square)."""
    U, s, Vt = np.linalg.svd(D)
    r = B.shape[1]
    Ct = U.T @ C
    C_a, C_b = Ct[:r], Ct[r:]
    Da = np.diag(s) @ Vt                    # r x r, invertible
    Abar = A - B @ np.linalg.solve(Da, C_a)
    if C_b.shape[0] == 0:
        return np.linalg.eigvals(Abar)
    zs = _pbh_deficient(Abar, C_b, "left", 1e-9)
    return np.array([z for z, _ in zs])


def preflight(P, nmeas: int = 1, ncon: int = 1, *, axis_tol: float = 1e-7) -> dict:
    # Over 60 lines only by its numpydoc docstring; the body is one pass of short steps.
    """Return the pre-flight figures of a generalized plant; raise ``DesignError`` if one fails.

    Checks, in the order a control engineer would: D12 full column rank (every control input is
    penalized, i.e. W_u > 0), D21 full row rank (every measurement carries exogenous noise or
    reference), no invariant zero of u -> z or of w -> y on the imaginary axis (including DC),
    (A, B2) stabilizable and (C2, A) detectable.

    Parameters
    ----------
    P : control.StateSpace
        Continuous generalized plant, inputs (w, u), outputs (z, y), u and y last.
    nmeas, ncon : int
        Number of measurements y and control inputs u.
    axis_tol : float
        Relative distance of a transmission zero to the imaginary axis below which it counts as on it.

    Returns
    -------
    dict
        The figures: smallest singular values of D12 and D21, the zeros' relative distances to the
        imaginary axis, the number of unstable or marginal modes.

    Raises
    ------
    DesignError
        A check fails (the message names it, the zero or mode, and what to change).
    """
    pp = _split(P, nmeas, ncon)
    A, D12, D21, n = pp.A, pp.D12, pp.D21, pp.n
    fig = {}
    s12 = np.linalg.svd(D12, compute_uv=False)
    s21 = np.linalg.svd(D21, compute_uv=False)
    fig["d12_sigma_min"] = float(s12.min()) if s12.size else 0.0
    fig["d21_sigma_min"] = float(s21.min()) if s21.size else 0.0
    if D12.shape[0] < D12.shape[1] or s12.size < ncon or s12.min() <= 1e-12 * max(1.0, s12.max()):
        raise DesignError(
            f"pre-flight check 'rank D12' failed: the control input u does not reach the performance outputs z "
            f"directly (smallest singular value of D12 = {fig['d12_sigma_min']:.3g}); give the control-effort weight "
            f"W_u a nonzero value")
    if D21.shape[0] > D21.shape[1] or s21.size < nmeas or s21.min() <= 1e-12 * max(1.0, s21.max()):
        raise DesignError(
            f"pre-flight check 'rank D21' failed: the measurement y has no direct exogenous term "
            f"(smallest singular value of D21 = {fig['d21_sigma_min']:.3g}); add a reference or sensor-noise input to y")
    w0 = max(1.0, float(np.max(np.abs(np.linalg.eigvals(A))))) if n else 1.0
    # Zeros and PBH tests on the time-scaled, balanced, loop-shifted plant (raw realizations of
    # weights in rad/s carry entries of 1e12 that would swamp any relative rank test).
    N = _Normalized(P, nmeas, ncon, w0, True)
    z1 = _invariant_zeros_tall(N.A, N.B2, N.C1, N.D12)
    z2 = _invariant_zeros_tall(N.A.T, N.C2.T, N.B1.T, N.D21.T)
    for name, zs, what in (("imaginary-axis zeros of u -> z", z1, "the control input u to the performance outputs z"),
                           ("imaginary-axis zeros of w -> y", z2, "the exogenous inputs w to the measurement y")):
        rel = np.abs(zs.real) / np.maximum(1.0, np.abs(zs)) if zs.size else np.array([np.inf])
        dist = float(np.min(rel))
        fig[name.replace(" ", "_").replace("->", "to")] = dist
        if dist < axis_tol:
            z = zs[int(np.argmin(rel))] * w0
            raise DesignError(
                f"pre-flight check '{name}' failed: {what} has a transmission zero at s = {z.real:.4g}{z.imag:+.4g}j rad/s "
                f"({abs(z.imag) / 2 / np.pi:.4g} Hz), on the imaginary axis (relative distance {dist:.2g} < {axis_tol:g}); "
                f"an integrator or lightly damped mode is not seen by the weights: shift it (1/(s+eps)) or add a disturbance "
                f"input that excites it")
    As = N.A
    unstab = [lam for lam in np.linalg.eigvals(As) if lam.real >= -1e-9]
    bad = [lam for lam, _ in _pbh_deficient(As, N.B2, "right", 1e-9) if lam.real >= -1e-9]
    fig["n_unstable_or_marginal_modes"] = len(unstab)
    if bad:
        lam = bad[0] * w0
        raise DesignError(f"pre-flight check 'stabilizability' failed: the mode at s = {lam.real:.4g}{lam.imag:+.4g}j rad/s "
                          f"cannot be moved by the control input u")
    bad = [lam for lam, _ in _pbh_deficient(As, N.C2, "left", 1e-9) if lam.real >= -1e-9]
    if bad:
        lam = bad[0] * w0
        raise DesignError(f"pre-flight check 'detectability' failed: the mode at s = {lam.real:.4g}{lam.imag:+.4g}j rad/s "
                          f"is not seen in the measurement y")
    return fig


def balance_states(A, B, C, iters: int = 40):
    """Return the diagonal state scaling t (x = diag(t) x~) that balances the rows and columns of [A B; C 0].

    Only the states are scaled (inputs and outputs are left alone, so the H-infinity problem is
    unchanged), in the manner of SLICOT TB01ID: iterate t_i^2 = |row i of [A B]| / |column i of [A; C]|
    over the off-diagonal entries.
    """
    n = A.shape[0]
    t = np.ones(n)
    absA = np.abs(A) - np.diag(np.abs(np.diag(A)))
    absB, absC = np.abs(B), np.abs(C)
    for _ in range(iters):
        As = absA * (1.0 / t)[:, None] * t[None, :]
        r = np.sqrt(np.sum(As ** 2, axis=1) + np.sum((absB / t[:, None]) ** 2, axis=1))
        c = np.sqrt(np.sum(As ** 2, axis=0) + np.sum((absC * t[None, :]) ** 2, axis=0))
        ok = (r > 0) & (c > 0)
        f = np.ones(n)
        f[ok] = np.sqrt(np.sqrt(r[ok] / c[ok]))       # damped step
        if np.all(np.abs(np.log(f)) < 1e-3):
            break
        t = np.clip(t * f, 1e-150, 1e150)
    return t


class _Normalized:
    """The plant after time scaling, balancing and loop shifting (D12 = [0; I], D21 = [0, I], D22 -> 0)."""

    def __init__(self, P, nmeas, ncon, w0, balance):
        pp = _split(P, nmeas, ncon)
        A, B1, B2, C1, C2, D11, D12, D21, D22, n = (pp.A, pp.B1, pp.B2, pp.C1, pp.C2, pp.D11, pp.D12, pp.D21,
                                                    pp.D22, pp.n)
        self.n = n
        A, B1, B2 = A / w0, B1 / w0, B2 / w0
        if balance and n:
            t = balance_states(A, np.hstack([B1, B2]), np.vstack([C1, C2]))
            A = A * (1.0 / t)[:, None] * t[None, :]
            B1, B2 = B1 / t[:, None], B2 / t[:, None]
            C1, C2 = C1 * t[None, :], C2 * t[None, :]
        nu, ny = B2.shape[1], C2.shape[0]
        U, s, Vt = np.linalg.svd(D12)
        Up = np.hstack([U[:, nu:], U[:, :nu]])
        Tu = Vt.T @ np.diag(1.0 / s)
        U2, s2, V2t = np.linalg.svd(D21)
        V2 = V2t.T
        Vp = np.hstack([V2[:, ny:], V2[:, :ny]])
        Ty = np.diag(1.0 / s2) @ U2.T
        self.A = A
        self.B1, self.B2 = B1 @ Vp, B2 @ Tu
        self.C1, self.C2 = Up.T @ C1, Ty @ C2
        self.D11 = Up.T @ D11 @ Vp
        self.D12 = Up.T @ D12 @ Tu
        self.D21 = Ty @ D21 @ Vp
        self.D22 = Ty @ D22 @ Tu
        self.Tu, self.Ty, self.w0 = Tu, Ty, w0
        self.nu, self.ny = nu, ny
        self.nw, self.nz = self.B1.shape[1], self.C1.shape[0]
        w1, z1 = self.nw - ny, self.nz - nu
        D = self.D11
        self.D1111, self.D1112 = D[:z1, :w1], D[:z1, w1:]
        self.D1121, self.D1122 = D[z1:, :w1], D[z1:, w1:]
        self.T = np.ones(n)
        self.gamma_d11 = max(np.linalg.norm(D[:z1, :], 2) if z1 else 0.0,
                             np.linalg.norm(D[:, :w1], 2) if w1 else 0.0)


#: Relative tolerance of the X >= 0, Y >= 0 tests (see ``_stab_are``).
PSD_TOL = 1e-6


def _rebalance(N: "_Normalized", X, Y):
    """Rescale the states so the diagonals of X and Y match (x = T x~, X~ = T X T, Y~ = T^-1 Y T^-1)."""
    dx, dy = np.abs(np.diag(X)), np.abs(np.diag(Y))
    if dx.max() <= 1e-12 or dy.max() <= 1e-12:
        return                     # one solution is (numerically) zero: nothing to balance against
    # Floors keep structurally zero entries (states w or u does not reach) from driving the scaling.
    dx = np.maximum(dx, 1e-6 * dx.max())
    dy = np.maximum(dy, 1e-6 * dy.max())
    t = np.clip((dy / dx) ** 0.25, 1e-3, 1e3)
    t = t / np.exp(np.mean(np.log(t)))
    N.A = N.A * (1.0 / t)[:, None] * t[None, :]
    N.B1, N.B2 = N.B1 / t[:, None], N.B2 / t[:, None]
    N.C1, N.C2 = N.C1 * t[None, :], N.C2 * t[None, :]
    N.T = N.T * t


def _care_schur(H, n):
    """Return (X, cond_U11) from the stable invariant subspace of the Hamiltonian H (Laub's Schur method).

    Ordered real Schur form by LAPACK (``scipy.linalg.schur``, gees with eigenvalue sorting):
    H Z = Z T with the n stable eigenvalues first; X = U21 U11^-1 for Z[:, :n] = [U11; U21].
    """
    T, Z, k = sla.schur(H, output="real", sort="lhp")
    if k != n:
        raise np.linalg.LinAlgError(f"the Hamiltonian has {k} stable eigenvalues, not {n}")
    U11, U21 = Z[:n, :n], Z[n:, :n]
    c = float(np.linalg.cond(U11))
    if not np.isfinite(c) or c > 1e12:
        raise np.linalg.LinAlgError(f"the stable subspace has no graph form (cond U11 = {c:.3g}): X is unbounded")
    X = np.linalg.solve(U11.T, U21.T).T
    return X, c


def _stab_are(final, A, Bm, Q, R, S, gamma_name):
    """Solve A'X + XA + Q - (XB + S) R^-1 (B'X + S') = 0 for the stabilizing X; return (X, figs) or (None, reason).

    The bisection uses Laub's Schur method on the Hamiltonian (``_care_schur``); the final gamma
    (``final=True``) is solved again by ``scipy.linalg.solve_continuous_are`` (QZ on the extended
    pencil) and the two solutions must agree -- their relative difference is a reported figure.
    """
    n = A.shape[0]
    Ri = np.linalg.inv(R)
    Ah = A - Bm @ Ri @ S.T
    H = np.block([[Ah, -Bm @ Ri @ Bm.T], [-(Q - S @ Ri @ S.T), -Ah.T]])
    ev = np.linalg.eigvals(H)
    scale = max(1.0, float(np.max(np.abs(ev))))
    axis_dist = float(np.min(np.abs(ev.real))) / scale
    if axis_dist < 1e-9:
        return None, f"{gamma_name} Hamiltonian has eigenvalues on the imaginary axis (relative distance {axis_dist:.2g})"
    try:
        X, cond_u11 = _care_schur(H, n)
    except (np.linalg.LinAlgError, ValueError) as exc:
        return None, f"{gamma_name} Riccati (Schur) failed: {exc}"
    solver_diff = None
    if final:
        try:
            X2 = sla.solve_continuous_are(A, Bm, Q, R, s=S)
        except (np.linalg.LinAlgError, ValueError) as exc:
            return None, f"{gamma_name} Riccati (scipy solve_continuous_are) failed: {exc}"
        solver_diff = float(np.linalg.norm(X2 - X, 2) / max(1.0, np.linalg.norm(X2, 2)))
        if solver_diff > 1e-6:
            return None, (f"{gamma_name} Riccati solutions of the Schur method and of solve_continuous_are differ by "
                          f"{solver_diff:.2g} (relative): ill-conditioned at this gamma")
        X = X2
    if not np.all(np.isfinite(X)):
        return None, f"{gamma_name} Riccati solution is not finite"
    X = 0.5 * (X + X.T)
    res = A.T @ X + X @ A + Q - (X @ Bm + S) @ Ri @ (Bm.T @ X + S.T)
    xn = np.linalg.norm(X, 2)
    rel_res = float(np.linalg.norm(res, 2) / (max(1.0, xn) * max(1.0, np.linalg.norm(A, 2)) + np.linalg.norm(Q, 2)))
    eigX = np.linalg.eigvalsh(X) if n else np.zeros(0)
    # Relative to |X|, floored at 1 (the problem is time-scaled and balanced, so 1 is its natural size).
    min_eig = float(eigX.min() / max(1.0, xn)) if n else 0.0
    Acl = A - Bm @ Ri @ (Bm.T @ X + S.T)
    max_re = float(np.max(np.linalg.eigvals(Acl).real)) if n else -1.0
    figs = {"hamiltonian_axis_distance": axis_dist, "residual": rel_res, "min_eig_rel": min_eig,
            "norm": float(np.linalg.norm(X, 2)), "closed_loop_max_real": max_re, "cond_u11": cond_u11,
            "schur_vs_scipy": solver_diff}
    if rel_res > 1e-6:
        return None, f"{gamma_name} Riccati residual {rel_res:.2g} > 1e-6"
    if max_re >= 0:
        return None, f"{gamma_name} Riccati solution is not stabilizing (max real part {max_re:.3g})"
    # Structural zero eigenvalues (modes not driven by w, e.g. the plant-side integrator) come out
    # as -1e-7-sized noise; a genuinely indefinite solution past the optimum has an O(1) negative one.
    if min_eig < -PSD_TOL:
        return None, f"{gamma_name} is not positive semidefinite (smallest eigenvalue {min_eig:.3g} relative)"
    return (X, figs), ""


def _test_gamma(N: _Normalized, g: float, final: bool = False):
    """Return ``((X, Y, R, Rt, figs), "")`` if the central controller exists at gamma ``g``, else ``(None, reason)``.

    X, Y are the stabilizing Riccati solutions, R and Rt the matrices of their quadratic terms
    (``_central`` needs them), figs their condition figures; ``reason`` names the failed condition.
    """
    if g <= N.gamma_d11 * (1.0 + 1e-9):
        return None, f"gamma {g:.6g} <= |D11| bound {N.gamma_d11:.6g}"
    A, B1, B2, C1, C2 = N.A, N.B1, N.B2, N.C1, N.C2
    nw, nu, nz, ny = N.nw, N.nu, N.nz, N.ny
    Bm = np.hstack([B1, B2])
    D1 = np.hstack([N.D11, N.D12])
    R = D1.T @ D1 - np.diag(np.r_[np.full(nw, g * g), np.zeros(nu)])
    rx, why = _stab_are(final, A, Bm, C1.T @ C1, R, C1.T @ D1, "X")
    if rx is None:
        return None, why
    Cm = np.vstack([C1, C2])
    Dd1 = np.vstack([N.D11, N.D21])
    Rt = Dd1 @ Dd1.T - np.diag(np.r_[np.full(nz, g * g), np.zeros(ny)])
    ry, why = _stab_are(final, A.T, Cm.T, B1 @ B1.T, Rt, B1 @ Dd1.T, "Y")
    if ry is None:
        return None, why
    X, fx = rx
    Y, fy = ry
    rho = float(np.max(np.abs(np.linalg.eigvals(X @ Y)))) if N.n else 0.0
    if rho >= g * g * (1.0 - 1e-9):
        return None, f"spectral radius rho(XY) = {rho:.6g} >= gamma^2 = {g * g:.6g}"
    figs = {"x": fx, "y": fy, "rho_xy_over_gamma2": rho / (g * g),
            "cond_I_minus_YX": float(np.linalg.cond(np.eye(N.n) - Y @ X / (g * g))) if N.n else 1.0}
    return (X, Y, R, Rt, figs), ""


def _central(N: _Normalized, g: float, X, Y, R, Rt):
    """Return (Ak, Bk, Ck, Dk) of the central controller of the normalized plant (D22 = 0)."""
    A, B1, B2, C1, C2 = N.A, N.B1, N.B2, N.C1, N.C2
    nw, nz, ny, nu, n = N.nw, N.nz, N.ny, N.nu, N.n
    w1, z1 = nw - ny, nz - nu
    Bm = np.hstack([B1, B2])
    D1 = np.hstack([N.D11, N.D12])
    Dd1 = np.vstack([N.D11, N.D21])
    F = -np.linalg.solve(R, D1.T @ C1 + Bm.T @ X)
    L = -np.linalg.solve(Rt.T, (B1 @ Dd1.T + Y @ np.vstack([C1, C2]).T).T).T
    F12, F2 = F[w1:nw], F[nw:]
    L12, L2 = L[:, z1:nz], L[:, nz:]
    D1111, D1112, D1121, D1122 = N.D1111, N.D1112, N.D1121, N.D1122
    g2 = g * g
    if z1 and w1:
        gz = np.linalg.inv(g2 * np.eye(z1) - D1111 @ D1111.T)
        D11h = -D1121 @ D1111.T @ gz @ D1112 - D1122
    else:
        D11h = -D1122
    M12 = np.eye(nu) - (D1121 @ np.linalg.inv(g2 * np.eye(w1) - D1111.T @ D1111) @ D1121.T if w1 else 0.0)
    M21 = np.eye(ny) - (D1112.T @ np.linalg.inv(g2 * np.eye(z1) - D1111 @ D1111.T) @ D1112 if z1 else 0.0)
    D12h = np.linalg.cholesky(M12)            # D12h D12h' = M12
    D21h = np.linalg.cholesky(M21).T          # D21h' D21h = M21
    Z = np.linalg.inv(np.eye(n) - Y @ X / g2)
    B2h = Z @ (B2 + L12) @ D12h
    C2h = -D21h @ (C2 + F12)
    B1h = -Z @ L2 + B2h @ np.linalg.solve(D12h, D11h)
    C1h = F2 + D11h @ np.linalg.solve(D21h, C2h)
    Ah = A + Bm @ F + B1h @ np.linalg.solve(D21h, C2h)
    return Ah, B1h, C1h, D11h


def _undo(N: _Normalized, Ak, Bk, Ck, Dk):
    """Return the physical (A, B, C, D) of the controller: D22 loop shift, output/input scaling, time scale."""
    D22 = N.D22
    if np.any(D22):
        M = np.linalg.inv(np.eye(N.nu) + Dk @ D22)
        Ak = Ak - Bk @ D22 @ M @ Ck
        Bk = Bk @ (np.eye(N.ny) - D22 @ M @ Dk)
        Ck = M @ Ck
        Dk = M @ Dk
    Bk = Bk @ N.Ty
    Ck = N.Tu @ Ck
    Dk = N.Tu @ Dk @ N.Ty
    return Ak * N.w0, Bk * N.w0, Ck, Dk


#: Default lower bound of the gamma bisection (units of z per w): a problem whose optimum is below it
#: (python-control's test plant, optimum 0) gets the central controller at this level, verified <= gamma.
GAMMA_MIN = 1e-4


class _Bisection:
    """The feasibility tests of one synthesis: each test recorded in ``trace``, X/Y rebalanced at the first success."""

    def __init__(self, N: _Normalized, balance: bool):
        self.N, self.balance, self.trace, self.rebalanced = N, balance, [], False

    def feasible(self, g, final=False):
        """Return the solution tuple of ``_test_gamma`` at ``g``, or None."""
        try:
            out, why = _test_gamma(self.N, g, final)
        except (np.linalg.LinAlgError, ValueError) as exc:
            out, why = None, f"linear algebra failed at this gamma: {exc}"
        self.trace.append((float(g), out is not None, why))
        return out

    def rebalance(self, sol):
        """Rescale the states on the first feasible solution (X and Y diagonals matched)."""
        if self.balance and self.N.n:
            _rebalance(self.N, sol[0], sol[1])

    def walk_down(self, lo, hi):
        """Halve ``hi`` (feasible) while the half is above ``lo`` and feasible; return the bracket (lo, hi)."""
        while hi / 2.0 > lo and self.feasible(hi / 2.0) is not None:
            hi /= 2.0
        return (max(lo, hi / 2.0) if hi / 2.0 > lo else lo), hi


def _bracket(b: _Bisection, lo, gamma_hint, gamma_max):
    """Return ``(lo, hi)``: a bracket of the optimal gamma, lo infeasible (or the bound), hi feasible."""
    g = max(2.0 * lo, 1e-3)
    h_lo = None
    if gamma_hint is not None:
        # A bracket guessed from a neighbouring problem: used only as far as the tests confirm it.
        h_lo, h_hi = (float(v) for v in gamma_hint)
        if h_hi > lo:
            g = h_hi
    first = b.feasible(g)
    if first is not None:
        b.rebalance(first)
        if h_lo is not None and lo < h_lo < g:
            if b.feasible(h_lo) is None:
                return h_lo, g
            return b.walk_down(lo, h_lo)
        return b.walk_down(lo, g)
    # Walk up from an infeasible guess.
    lo = g
    while g < gamma_max:
        g = min(gamma_max, g * 4.0)
        sol = b.feasible(g)
        if sol is not None:
            b.rebalance(sol)
            return lo, g
        lo = g
    raise DesignError(f"synthesis: no feasible gamma up to gamma_max = {gamma_max:g} "
                      f"(last test: {b.trace[-1][2]}); relax the weights (smaller W_p or W_bp, larger W_u)")


def _check_args(P, gamma_tol, backoff, gamma_min):
    if not isinstance(P, ct.StateSpace):
        P = as_ss(P)
    if P.dt:
        raise ArgumentError("hinfsyn works on continuous plants (dt = 0); discretize the controller afterwards")
    if not (0 < gamma_tol <= 0.1):
        raise ArgumentError(f"gamma_tol must be in (0, 0.1]; got {gamma_tol!r}")
    if not (1.0 <= backoff <= 2.0):
        raise ArgumentError(f"backoff must be in [1, 2]; got {backoff!r}")
    if not (np.isfinite(gamma_min) and gamma_min > 0):
        raise ArgumentError(f"gamma_min must be a finite number > 0; got {gamma_min!r}")
    return P


def _time_scale(A, time_scale_rad_s):
    if time_scale_rad_s is None:
        return max(1.0, float(np.max(np.abs(np.linalg.eigvals(A))))) if A.size else 1.0
    if not (np.isfinite(time_scale_rad_s) and time_scale_rad_s > 0):
        raise ArgumentError(f"time_scale_rad_s must be > 0; got {time_scale_rad_s!r}")
    return float(time_scale_rad_s)


def hinfsyn(P, nmeas: int = 1, ncon: int = 1, *, gamma_tol: float = 1e-3, gamma_max: float = 1e6,
            backoff: float = 1.005, time_scale_rad_s: float | None = None, balance: bool = True,
            check: bool = True, gamma_hint: tuple | None = None, gamma_min: float = GAMMA_MIN) -> SynthesisResult:
    """Return the ``SynthesisResult`` of H-infinity synthesis on the continuous plant ``P``.

    Parameters
    ----------
    P : control.StateSpace
        Continuous generalized plant, inputs (w, u), outputs (z, y); u and y last.
    nmeas, ncon : int
        Number of measurements y and control inputs u.
    gamma_tol : float
        Relative width of the final bisection bracket, in (0, 0.1].
    gamma_max : float
        Largest gamma tried (units of z per w); no feasible gamma up to it raises ``DesignError``.
    backoff : float
        The central controller is computed at ``backoff`` x the smallest feasible gamma, in [1, 2].
    time_scale_rad_s : float, optional
        w0 of the time scaling s = w0 p [rad/s]; default: the fastest pole of ``P``.
    balance : bool
        Balance the states (before and after the first feasible gamma).
    check : bool
        Run ``preflight`` first (recommended; disabling it is for benchmarks only).
    gamma_hint : (float, float), optional
        A guessed bracket (e.g. from a neighbouring W_u); each end is tested before it is used.
    gamma_min : float
        Lower bound of the bisection (units of z per w, > 0). Where the optimum is below it (it may
        be 0: the performance output made independent of the disturbance) the controller is the
        central one at ``backoff`` x ``gamma_min``, ``at_floor`` is set, and its achieved norm is
        verified to be <= gamma rather than equal to it.

    Returns
    -------
    SynthesisResult
        The controller (continuous, physical units), gamma and the figures behind them.

    Raises
    ------
    DesignError
        A pre-flight check fails, no gamma up to ``gamma_max`` is feasible, or the central
        controller cannot be formed at the final gamma.
    ValueError
        A discrete plant or bad arguments.
    """
    P = _check_args(P, gamma_tol, backoff, gamma_min)
    pf = preflight(P, nmeas, ncon) if check else {}
    w0 = _time_scale(np.asarray(P.A, dtype=float), time_scale_rad_s)
    N = _Normalized(P, nmeas, ncon, w0, balance)
    b = _Bisection(N, balance)
    lo_bound = max(N.gamma_d11 * (1.0 + 1e-6), gamma_min)
    lo, hi = _bracket(b, lo_bound, gamma_hint, gamma_max)
    while hi / lo - 1.0 > gamma_tol:
        mid = np.sqrt(hi * lo)
        if b.feasible(mid) is not None:
            hi = mid
        else:
            lo = mid
    return _final(b, hi, backoff, w0, pf, at_floor=(lo == gamma_min and not any(
        not ok and g >= gamma_min for g, ok, _ in b.trace)))


def _final(b: _Bisection, hi, backoff, w0, pf, at_floor) -> SynthesisResult:
    """Return the ``SynthesisResult`` with the central controller at ``backoff`` x ``hi``."""
    g_f = hi * backoff
    sol = b.feasible(g_f, final=True)
    if sol is None:
        raise DesignError(f"synthesis: gamma = {g_f:.6g} ({backoff:g} x the optimum {hi:.6g}) failed its own test: "
                          f"{b.trace[-1][2]}")
    X, Y, R, Rt, figs = sol
    try:
        Ak, Bk, Ck, Dk = _undo(b.N, *_central(b.N, g_f, X, Y, R, Rt))
    except np.linalg.LinAlgError as exc:
        raise DesignError(f"synthesis: the central controller at gamma = {g_f:.6g} could not be formed ({exc}); "
                          f"raise backoff or check the plant for cancelling poles and zeros") from None
    infeasible = [t[0] for t in b.trace if not t[1] and t[0] < hi]
    return SynthesisResult(controller=ct.ss(Ak, Bk, Ck, Dk), gamma=float(g_f), gamma_opt=float(hi),
                           gamma_infeasible=float(max(infeasible)) if infeasible else 0.0,
                           iterations=len(b.trace), time_scale_rad_s=w0, riccati=figs, preflight=pf,
                           trace=b.trace, at_floor=bool(at_floor))


def lft_lower(P, K, nmeas: int = 1, ncon: int = 1):
    """Return the closed loop w -> z of P with u = K y (lower LFT), as a ``StateSpace``.

    Parameters
    ----------
    P : control.StateSpace
        Generalized plant, inputs (w, u), outputs (z, y), u and y last.
    K : control.StateSpace
        Controller u = K y on the time base of ``P`` (both continuous, or both discrete with equal dt).
    nmeas, ncon : int
        Number of measurements y and control inputs u.

    Returns
    -------
    control.StateSpace
        The closed loop w -> z (states of P, then of K).

    Raises
    ------
    DesignError
        The loop is ill posed (I - D22 Dk singular).
    """
    pp = _split(P, nmeas, ncon)
    A, B2, C2, D22 = pp.A, pp.B2, pp.C2, pp.D22
    B1, C1, D11, D12, D21 = pp.B1, pp.C1, pp.D11, pp.D12, pp.D21
    Ak, Bk, Ck, Dk = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (K.A, K.B, K.C, K.D))
    nk = Ak.shape[0] if Ak.size else 0
    if nk == 0:
        Ak, Bk, Ck = np.zeros((0, 0)), np.zeros((0, nmeas)), np.zeros((ncon, 0))
    E = np.eye(ncon) - Dk @ D22
    if np.linalg.cond(E) > 1e12:
        raise DesignError("closed loop is ill posed: I - D22 Dk is singular")
    M = np.linalg.inv(E)
    # u = M (Dk C2 x + Ck xk + Dk D21 w)
    Ux = M @ Dk @ C2
    Uk = M @ Ck
    Uw = M @ Dk @ D21
    # y = C2 x + D21 w + D22 u
    Yx, Yk, Yw = C2 + D22 @ Ux, D22 @ Uk, D21 + D22 @ Uw
    Acl = np.block([[A + B2 @ Ux, B2 @ Uk], [Bk @ Yx, Ak + Bk @ Yk]])
    Bcl = np.vstack([B1 + B2 @ Uw, Bk @ Yw])
    Ccl = np.hstack([C1 + D12 @ Ux, D12 @ Uk])
    Dcl = D11 + D12 @ Uw
    dt_s = P.dt if P.dt else (K.dt or 0)
    return ct.ss(Acl, Bcl, Ccl, Dcl, dt_s)
