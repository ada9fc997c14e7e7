"""H-infinity norm of an LTI model: Hamiltonian level set, and an independent frequency sweep.

``hinf_norm`` is the Bruinsma-Steinbuch (1990) two-step algorithm: a lower bound from the
frequency response at candidate frequencies, then repeated tests of whether the Hamiltonian

    H(g) = [ A + B R^-1 D' C        B R^-1 B'            ]      R = g^2 I - D' D
           [ -C' (I + D R^-1 D') C  -(A + B R^-1 D' C)'  ]

has eigenvalues on the imaginary axis (each one is a frequency where a singular value of
G(jw) equals g); the midpoints of those frequencies raise the lower bound. Discrete models
are mapped to continuous time by the exact bilinear map z = (1 + s)/(1 - s), which carries
the unit circle onto the imaginary axis and leaves the norm unchanged.

``sweep_norm`` computes the same number without any Hamiltonian: the largest singular value on
a dense logarithmic grid, refined around its peaks by a bounded scalar search. The verifier
requires both to agree.
"""
from __future__ import annotations

import control as ct
import numpy as np
import scipy.linalg as sla

from nanoscan.design.slycot_free import as_ss
from scipy.optimize import minimize_scalar
from nanoscan.errors import ArgumentError


def _abcd(sys):
    if not isinstance(sys, ct.StateSpace):
        sys = as_ss(sys)
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0] if A.size else 0
    if n == 0:
        A = np.zeros((0, 0))
        B = np.zeros((0, D.shape[1]))
        C = np.zeros((D.shape[0], 0))
    dt_s = sys.dt
    if dt_s is True:          # unspecified sample period: frequencies come out in rad/sample
        dt_s = 1.0
    return A, B, C, D, float(dt_s or 0.0)


def _sigma_max(A, B, C, D, s_vals):
    """Return the largest singular value of C (sI - A)^-1 B + D at each point of ``s_vals``."""
    s_vals = np.atleast_1d(s_vals)
    n = A.shape[0]
    if n == 0:
        sv = np.linalg.norm(D, 2)
        return np.full(s_vals.shape, sv)
    M = s_vals[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B, (s_vals.size,) + B.shape))
    G = C[None] @ X + D[None]
    if G.shape[1] == 1 or G.shape[2] == 1:
        return np.sqrt(np.sum(np.abs(G) ** 2, axis=(1, 2)))
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def _d2c_bilinear(A, B, C, D):
    """Return the continuous (A, B, C, D) with G_c(s) = G_d((1 + s)/(1 - s))."""
    n = A.shape[0]
    E = np.eye(n) + A
    if n and np.min(np.abs(np.linalg.eigvals(A) + 1.0)) < 1e-9:
        raise np.linalg.LinAlgError("discrete model has a pole at z = -1 (Nyquist)")
    Ei = np.linalg.solve(E, np.eye(n)) if n else E
    Ac = Ei @ (A - np.eye(n))
    Bc = np.sqrt(2.0) * Ei @ B
    Cc = np.sqrt(2.0) * C @ Ei
    Dc = D - C @ Ei @ B
    return Ac, Bc, Cc, Dc


def _is_stable(A, dt_s) -> bool:
    if A.shape[0] == 0:
        return True
    ev = np.linalg.eigvals(A)
    if dt_s:
        return bool(np.all(np.abs(ev) < 1.0 - 1e-12))
    return bool(np.all(ev.real < 0.0))


def _bs_continuous(A, B, C, D, rtol):
    """Return (norm, peak_w) of a stable continuous model (A scaled to order one)."""
    n = A.shape[0]
    dnorm = np.linalg.norm(D, 2) if D.size else 0.0
    if n == 0:
        return dnorm, 0.0
    poles = np.linalg.eigvals(A)
    # Candidate frequencies: DC, the pole magnitudes (BS's choice for lightly damped poles).
    cands = np.unique(np.concatenate([[0.0], np.abs(poles), np.abs(poles.imag)]))
    vals = _sigma_max(A, B, C, D, 1j * cands)
    k = int(np.argmax(vals))
    g_lb, w_peak = float(vals[k]), float(cands[k])
    if dnorm > g_lb:
        g_lb, w_peak = dnorm, np.inf
    if g_lb == 0.0:
        return 0.0, 0.0
    for _ in range(60):
        g = (1.0 + 2.0 * rtol) * g_lb
        R = g * g * np.eye(D.shape[1]) - D.T @ D
        Ri = np.linalg.inv(R)
        Ah = A + B @ Ri @ D.T @ C
        H = np.block([
            [Ah, B @ Ri @ B.T],
            [-C.T @ (np.eye(D.shape[0]) + D @ Ri @ D.T) @ C, -Ah.T],
        ])
        ev = np.linalg.eigvals(H)
        scale = max(1.0, float(np.max(np.abs(ev))))
        on_axis = np.sort(ev.imag[(np.abs(ev.real) < 1e-7 * scale) & (ev.imag >= 0)])
        if on_axis.size == 0:
            return g_lb, w_peak
        # Midpoints between consecutive crossing frequencies (and the single one itself).
        pts = on_axis if on_axis.size == 1 else np.sqrt(np.maximum(on_axis[:-1], 1e-300) * on_axis[1:])
        pts = np.concatenate([pts, on_axis])
        vals = _sigma_max(A, B, C, D, 1j * pts)
        k = int(np.argmax(vals))
        if vals[k] <= g_lb * (1.0 + 1e-12):
            return g_lb, w_peak
        g_lb, w_peak = float(vals[k]), float(pts[k])
    return g_lb, w_peak


def hinf_norm(sys, *, rtol: float = 1e-7):
    """Return ``(norm, peak_freq_rad_s)``: the H-infinity norm of ``sys`` and where it is reached.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        Continuous (``dt = 0``) or discrete (``dt > 0``, seconds) LTI model.
    rtol : float
        Relative accuracy of the level-set iteration.

    Returns
    -------
    (float, float)
        The norm (``inf`` for an unstable model, with peak ``nan``) and the peak frequency in
        rad/s (physical rad/s for a discrete model, i.e. theta / dt; ``inf`` when the norm is
        reached only as w -> infinity).
    """
    A, B, C, D, dt_s = _abcd(sys)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(C)) and np.all(np.isfinite(D))):
        raise ArgumentError("sys has non-finite coefficients")
    if not _is_stable(A, dt_s):
        return float("inf"), float("nan")
    if dt_s:
        try:
            Ac, Bc, Cc, Dc = _d2c_bilinear(A, B, C, D)
        except np.linalg.LinAlgError:
            # A stable pole at z = -1 exactly cannot occur (|z| < 1 checked); near it the map is
            # ill conditioned: fall back to the refined sweep.
            return sweep_norm(sys)
        g, w = _bs_scaled(Ac, Bc, Cc, Dc, rtol)
        theta = np.pi if not np.isfinite(w) else 2.0 * np.arctan(w)
        return g, float(theta / dt_s)
    return _bs_scaled(A, B, C, D, rtol)


def _bs_scaled(A, B, C, D, rtol):
    n = A.shape[0]
    if n == 0:
        return (float(np.linalg.norm(D, 2)) if D.size else 0.0), 0.0
    w0 = float(np.max(np.abs(np.linalg.eigvals(A))))
    w0 = w0 if w0 > 0 else 1.0
    # Frequency scaling s = w0 p keeps the Hamiltonian's eigenvalues of order one.
    As, Bs = A / w0, B / w0
    # State balancing (similarity only; the norm is unchanged).
    _, (sc, _) = sla.matrix_balance(As, permute=False, separate=True)
    As = As * (1.0 / sc)[:, None] * sc[None, :]
    Bs = Bs / sc[:, None]
    Cs = C * sc[None, :]
    g, w = _bs_continuous(As, Bs, Cs, D, rtol)
    return float(g), float(w * w0)


def refine_peaks(sigma, x, *, refine: int = 8):
    """Return ``(peak, x_peak)``: the largest value of ``sigma`` on the grid ``x``, refined around its maxima.

    The one peak-refinement loop of ``sweep_norm`` and ``verification.lft_sweep_norm``: the
    ``refine`` highest local maxima of ``sigma(x)`` on the grid are each refined by a bounded
    scalar maximization between their neighbours (``scipy.optimize.minimize_scalar``).

    Parameters
    ----------
    sigma : callable
        ``sigma(x_array) -> values`` (e.g. the largest singular value at frequencies x).
    x : numpy.ndarray
        Increasing grid (any unit: rad/s or Hz; ``x_peak`` comes out in the same).
    refine : int
        Number of local maxima refined.

    Returns
    -------
    (float, float)
        The largest value found and where.
    """
    vals = sigma(x)
    best = int(np.argmax(vals))
    g, xp = float(vals[best]), float(x[best])
    # Local maxima, highest first.
    idx = [i for i in range(1, len(x) - 1) if vals[i] >= vals[i - 1] and vals[i] >= vals[i + 1]]
    for i in sorted(idx, key=lambda i: -vals[i])[:refine]:
        lo, hi = x[i - 1], x[i + 1]
        res = minimize_scalar(lambda v: -float(sigma([v])[0]), bounds=(lo, hi), method="bounded",
                              options={"xatol": max(1e-12, 1e-10 * hi)})
        if -res.fun > g:
            g, xp = float(-res.fun), float(res.x)
    return g, xp


def sweep_norm(sys, *, n_grid: int = 3000, refine: int = 8):
    """Return ``(norm, peak_freq_rad_s)`` from a dense frequency sweep refined around its peaks.

    Independent of the Hamiltonian test in ``hinf_norm``: a logarithmic grid spanning three
    decades beyond the slowest and fastest poles (continuous) or up to Nyquist (discrete), then a
    bounded scalar maximization around each of the ``refine`` highest local maxima.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        Continuous or discrete (``dt`` in seconds) LTI model.
    n_grid : int
        Points of the logarithmic grid.
    refine : int
        Local maxima refined.

    Returns
    -------
    (float, float)
        The norm (``inf`` for an unstable model, peak ``nan``) and the peak frequency [rad/s]
        (``inf`` when the feed-through dominates).
    """
    A, B, C, D, dt_s = _abcd(sys)
    if not _is_stable(A, dt_s):
        return float("inf"), float("nan")
    n = A.shape[0]
    if dt_s:
        w_hi = np.pi / dt_s
        w_lo = w_hi * 1e-7
        w = np.concatenate([[0.0], np.logspace(np.log10(w_lo), np.log10(w_hi), n_grid)])
        to_s = lambda ww: np.exp(1j * np.asarray(ww) * dt_s)  # noqa: E731
    else:
        mags = np.abs(np.linalg.eigvals(A)) if n else np.array([1.0])
        mags = mags[mags > 0] if np.any(mags > 0) else np.array([1.0])
        w_lo, w_hi = mags.min() * 1e-3, mags.max() * 1e3
        w = np.concatenate([[0.0], np.logspace(np.log10(w_lo), np.log10(w_hi), n_grid), np.abs(np.linalg.eigvals(A).imag) if n else []])
        w = np.unique(w)
        to_s = lambda ww: 1j * np.asarray(ww)  # noqa: E731
    g, wp = refine_peaks(lambda ww: _sigma_max(A, B, C, D, to_s(ww)), w, refine=refine)
    if not dt_s and D.size and np.linalg.norm(D, 2) > g:
        g, wp = float(np.linalg.norm(D, 2)), float("inf")
    return g, wp
