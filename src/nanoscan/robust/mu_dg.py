"""The D-G upper bound of mixed mu at one frequency, solved to convergence, with its certificate.

Structure: k scalar channels, each a real scalar (its own d_i > 0 and g_i real) or part of a
complex full block (one d shared by the block's channels, g = 0 there). A repeated real scalar is
given as real channels (diagonal D and G: a subset of the allowed scalings, so still an upper
bound). The bound (Fan, Tits & Doyle 1991; Young, Newlin & Doyle 1995):

    mu(M) <= beta  if  M^H D M + j (G M - M^H G) - beta^2 D <= 0,

and beta^2 = min over (D, G) of the largest generalized eigenvalue of (X(D, G), D), X linear in
(D, G): a quasi-convex problem (generalized-eigenvalue minimisation). It is solved by

1. Osborne balancing of |M| (the complex-mu D start), which removes the 1e8 row/column spread of
   the stage's LFT, then
2. Dinkelbach steps on t = beta^2: the convex subproblem min s s.t. s I - X(d, g) + t D(d) >= 0,
   sum d = k, is followed by a primal log-barrier path (Newton, equality-constrained, backtracking)
   while t drops to the generalized eigenvalue of the current (d, g) after each barrier level.

The value reported is never the optimiser's: it is sqrt of the largest eigenvalue of
D^-1/2 X D^-1/2 recomputed at the returned (D, G) in the caller's coordinates (``certify``).
The lower bound (``real_lower``) is a destabilising real Delta found on det(I - M Delta) = 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla


@dataclass(frozen=True)
class DGBound:
    """beta (the certified bound), the scalings D = diag(d), G = diag(g), and the work done."""

    beta: float
    d: np.ndarray
    g: np.ndarray
    newton_steps: int


def osborne(M: np.ndarray, groups: np.ndarray | None = None, iters: int = 40) -> np.ndarray:
    """Return log s with diag(s) |M| diag(1/s) balanced (each group's row and column 2-norms equal)."""
    k = M.shape[0]
    groups = np.arange(k) if groups is None else groups
    A = np.abs(M) ** 2
    np.fill_diagonal(A, 0.0)
    x = np.zeros(k)
    for _ in range(iters):
        e = np.exp(2.0 * x)
        B = A * (e[:, None] / e[None, :])
        r = np.bincount(groups, B.sum(1), minlength=k)
        c = np.bincount(groups, B.sum(0), minlength=k)
        ok = (r > 0) & (c > 0)
        step = np.where(ok, 0.25 * np.log(np.where(ok, c, 1.0) / np.where(ok, r, 1.0)), 0.0)[groups]
        step = np.clip(step, -10.0, 10.0)
        x += step
        if np.abs(step).max() < 1e-4:
            break
    return x - x.mean()


def certify(M: np.ndarray, d: np.ndarray, g: np.ndarray) -> float:
    """Return the smallest beta with M^H D M + j(GM - M^H G) - beta^2 D <= 0 at D = diag(d), G = diag(g)."""
    si = 1.0 / np.sqrt(d)
    X = M.conj().T @ (d[:, None] * M) + 1j * (g[:, None] * M - M.conj().T * g[None, :])
    Y = si[:, None] * X * si[None, :]
    lam = float(np.linalg.eigvalsh(0.5 * (Y + Y.conj().T))[-1])
    return math.sqrt(max(lam, 0.0))


def _pencil(Mb: np.ndarray, groups: np.ndarray, real: np.ndarray):
    """Return (R, Gb, E): X = sum_j d_j R_j + sum_i g_i Gb_i, D = sum_j d_j E_j (d per group, g per real channel)."""
    k = Mb.shape[0]
    nd = int(groups.max()) + 1
    R = np.zeros((nd, k, k), complex)
    E = np.zeros((nd, k, k))
    for i in range(k):
        R[groups[i]] += np.outer(Mb[i].conj(), Mb[i])
        E[groups[i], i, i] = 1.0
    idx = np.nonzero(real)[0]
    Gb = np.zeros((idx.size, k, k), complex)
    for n, i in enumerate(idx):
        Gb[n, i, :] += 1j * Mb[i]
        Gb[n, :, i] -= 1j * Mb[i].conj()
    return R, Gb, E


def _gen_lam(y_d, y_g, R, Gb, E):
    """Return the largest generalized eigenvalue of (X, D) at group scalings y_d, real-channel y_g."""
    X = np.tensordot(y_d, R, 1) + np.tensordot(y_g, Gb, 1)
    s = 1.0 / np.sqrt(np.einsum("j,jii->i", y_d, E))
    return float(np.linalg.eigvalsh(s[:, None] * X * s[None, :])[-1])


def _barrier(y, A, nd, ng, c, mu):
    """Return the barrier value s/mu - log det F - sum log d - sum log(c^2 - g^2), inf outside."""
    if np.any(y[:nd] <= 0) or np.any(np.abs(y[nd:nd + ng]) >= c):
        return math.inf
    try:
        L = np.linalg.cholesky(np.tensordot(y, A, 1))
    except np.linalg.LinAlgError:
        return math.inf
    gg = y[nd:nd + ng]
    return (y[-1] / mu - 2.0 * float(np.sum(np.log(np.real(np.diag(L)))))
            - float(np.sum(np.log(y[:nd]))) - float(np.sum(np.log(c * c - gg * gg))))


def _center(y, A, nd, ng, c, mu, weights):
    """Return (y, steps): y re-centred by damped equality-constrained Newton on the barrier at mu."""
    nv = y.size
    k = A.shape[1]
    a_eq = np.concatenate([weights, np.zeros(nv - nd)])
    K = np.zeros((nv + 1, nv + 1))
    K[:nv, nv] = a_eq
    K[nv, :nv] = a_eq
    rhs = np.zeros(nv + 1)
    dg, gi = np.arange(nd), np.arange(nd, nd + ng)
    for step_no in range(1, 60):
        L = np.linalg.cholesky(np.tensordot(y, A, 1))
        Li = sla.solve_triangular(L, np.eye(k), lower=True)
        B = (Li[None] @ A @ Li.conj().T[None]).reshape(nv, -1)
        grad = -np.real(B[:, :: k + 1].sum(1))
        H = np.real(B.conj() @ B.T)
        grad[dg] -= 1.0 / y[dg]
        H[dg, dg] += 1.0 / y[dg] ** 2
        gg = y[gi]
        q = c * c - gg * gg
        grad[gi] += 2.0 * gg / q
        H[gi, gi] += 2.0 / q + 4.0 * gg * gg / q ** 2
        grad[-1] += 1.0 / mu
        K[:nv, :nv] = H
        rhs[:nv] = -grad
        try:
            dy = np.linalg.solve(K, rhs)[:nv]
        except np.linalg.LinAlgError:          # a degenerate centring (no real channel left to move): stop here
            return y, step_no
        if not np.all(np.isfinite(dy)) or not np.abs(dy).max() < 1e150:   # a singular KKT system, numerically
            return y, step_no
        dec = float(-grad @ dy)
        ev = np.linalg.eigvalsh((dy @ B).reshape(k, k))      # L^-1 dF L^-H: the largest feasible step
        t = 1.0 if ev[0] >= 0 else min(1.0, -0.99 / ev[0])
        neg = dy[dg] < 0
        if np.any(neg):
            t = min(t, 0.99 * float(np.min(-y[dg][neg] / dy[dg][neg])))
        f0 = _barrier(y, A, nd, ng, c, mu)
        while not _barrier(y + t * dy, A, nd, ng, c, mu) <= f0 - 0.25 * t * dec:
            t *= 0.5
            if t < 1e-10:
                return y, step_no
        y = y + t * dy
        if dec < 1e-9:
            break
    return y, step_no


def _dinkelbach(R, Gb, E, y_d, y_g, *, c, rel_tol, max_levels, mu0=1e-5, stop_t=-1.0):
    """Return (t, y_d, y_g, steps): t = beta^2 after barrier levels with t updated after each.

    Stops early once t <= ``stop_t`` (every iterate is a valid certificate).
    """
    nd, ng, k = R.shape[0], Gb.shape[0], R.shape[1]
    sizes = np.einsum("jii->j", E)
    t = _gen_lam(y_d, y_g, R, Gb, E)
    mu, steps = mu0 * max(t, 1e-300), 0
    for _ in range(max_levels):
        A = np.concatenate([t * E - R, -Gb, np.eye(k)[None]], 0)
        F0 = np.tensordot(np.concatenate([y_d, y_g]), A[:-1], 1)
        ev = np.linalg.eigvalsh(F0)
        s0 = -float(ev[0]) + 1e-3 * max(t, 1e-6 * float(np.abs(ev).max()), 1e-300)
        y, n = _center(np.concatenate([y_d, y_g, [s0]]), A, nd, ng, c, mu, sizes)
        steps += n
        y_d = y[:nd] * (k / float(sizes @ y[:nd]))
        y_g = y[nd:nd + ng] * (k / float(sizes @ y[:nd]))
        y_g = np.clip(y_g, -0.999 * c, 0.999 * c)
        t_new = _gen_lam(y_d, y_g, R, Gb, E)
        done = t - t_new <= rel_tol * t and mu <= rel_tol * t
        t = min(t, t_new)
        if done or t <= 0 or t <= stop_t:
            break
        mu = max(0.05 * mu, 1e-3 * rel_tol * t / (2 * k + ng))
    return t, y_d, y_g, steps


def dg_bound(M: np.ndarray, *, groups=None, real=None, start: DGBound | None = None,
             rel_tol: float = 1e-6, g_cap: float = 1e3, max_levels: int = 400,
             stop_below: float = 0.0) -> DGBound:
    """Return the certified :class:`DGBound` of mu(M) for the structure (``groups``, ``real``).

    Parameters
    ----------
    M : (k, k) complex array
    groups : int array (k,), optional
        The D group of each channel (channels of one complex full block share one; default: each
        channel its own, i.e. k scalar blocks).
    real : bool array (k,), optional
        Which channels are real scalars (they get a G entry); default all real.
    start : DGBound, optional
        A previous optimum (the neighbouring frequency's), used as the starting (D, G).
    rel_tol : float
        Relative accuracy of beta^2 the iteration stops at.
    max_levels : int
        Barrier levels at most (each a Newton centring, then t drops to the generalized
        eigenvalue); a few give a cheap valid bound.
    g_cap : float
        |g| bound in balanced coordinates (a restriction of the scalings: the bound stays valid).
    stop_below : float
        Stop as soon as the bound is <= this (a screening threshold: the result is still a
        certified upper bound, only not converged); 0 converges fully.
    """
    M = np.asarray(M, dtype=complex)
    k = M.shape[0]
    groups = np.arange(k) if groups is None else np.asarray(groups, dtype=int)
    real = np.ones(k, bool) if real is None else np.asarray(real, dtype=bool)
    if not np.all(np.isfinite(M)) or not np.any(M):
        return DGBound(0.0 if np.all(np.isfinite(M)) else math.inf, np.ones(k), np.zeros(k), 0)
    x = osborne(M, groups)
    s = np.exp(x)
    Mb = s[:, None] * M / s[None, :]
    R, Gb, E = _pencil(Mb, groups, real)
    nd = R.shape[0]
    y_d, y_g = np.ones(nd), np.zeros(int(real.sum()))
    if start is not None:                      # the previous (D, G) in this frequency's balanced coordinates
        dd = start.d / s ** 2
        wd = np.bincount(groups, dd, minlength=nd) / np.bincount(groups, minlength=nd)
        if np.all(np.isfinite(wd)) and np.all(wd > 0):
            sc = k / float(np.einsum("jii->j", E) @ wd)
            y_d = wd * sc
            y_g = np.clip((start.g / s ** 2)[real] * sc, -0.9 * g_cap, 0.9 * g_cap)
    cold = _gen_lam(np.ones(nd), np.zeros(y_g.size), R, Gb, E)
    if start is not None and not _gen_lam(y_d, y_g, R, Gb, E) <= 1.5 * cold:
        y_d, y_g = np.ones(nd), np.zeros(y_g.size)
    _, y_d, y_g, steps = _dinkelbach(R, Gb, E, y_d, y_g, c=g_cap, rel_tol=rel_tol, max_levels=max_levels,
                                     stop_t=stop_below * stop_below * (1 - 1e-9))
    d = y_d[groups] * s ** 2                   # back to the caller's coordinates
    g = np.zeros(k)
    g[real] = y_g
    g = g * s ** 2
    beta = certify(M, d, g)
    smax = float(np.linalg.norm(M, 2))
    if not beta <= smax:                       # D = I, G = 0 certifies sigma_max
        return DGBound(smax, np.ones(k), np.zeros(k), steps)
    return DGBound(beta, d, g, steps)


@dataclass(frozen=True)
class LowerBound:
    """mu(M) >= value, shown by delta (one real value per parameter) with det(I - M Delta) = 0."""

    value: float
    delta: np.ndarray


def _pair_roots(M, param, q, dq, a, b):
    """Return (n, 2, 3) candidate (delta_q, x, y) with det(I - M Delta) = 0, x, y real (nan if none)."""
    k = M.shape[0]
    dq = np.atleast_1d(dq)
    base = np.zeros((dq.size, k))
    if q is not None:
        base[:, param == q] = dq[:, None]
    cs = []
    for xa, yb in ((0, 0), (1, 0), (0, 1), (1, 1)):
        dl = base.copy()
        dl[:, param == a] = xa
        dl[:, param == b] = yb
        cs.append(np.linalg.det(np.eye(k)[None] - M[None] * dl[:, None, :]))
    c0, c1, c2, c3 = cs[0], cs[1] - cs[0], cs[2] - cs[0], cs[3] - cs[1] - cs[2] + cs[0]
    qa, qb, qc = np.imag(c1 * np.conj(c3)), np.imag(c0 * np.conj(c3) + c1 * np.conj(c2)), np.imag(c0 * np.conj(c2))
    disc = qb * qb - 4 * qa * qc
    out = np.full((dq.size, 2, 3), np.nan)
    sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
    for r, sign in enumerate((1.0, -1.0)):
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(np.abs(qa) > 1e-300, (-qb + sign * sq) / (2 * qa), -qc / qb)
            y = np.real(-(c0 + c1 * x) / (c2 + c3 * x))
        out[:, r] = np.stack([dq, x, y], -1)
    return out


def real_lower(M: np.ndarray, param: np.ndarray, *, reach: float = 1e3) -> LowerBound:
    """Return a :class:`LowerBound` of real mu: the smallest destabilising real Delta found.

    ``param[i]`` names the real parameter of channel i (equal labels: a repeated scalar). Exact
    for two single-channel parameters (det(I - M Delta) is affine in each: a quadratic for the real
    roots); with a third parameter it is gridded over +-``reach`` and refined; one parameter: real
    eigenvalues. Other structures: value nan.
    """
    param = np.asarray(param)
    labels = list(dict.fromkeys(param.tolist()))
    single = [p for p in labels if np.sum(param == p) == 1]
    if len(labels) == 1:
        lam = np.linalg.eigvals(M)
        real = lam[np.abs(lam.imag) <= 1e-9 * np.abs(lam)]
        v = float(np.abs(real).max()) if real.size else 0.0
        return LowerBound(v, np.array([1.0 / v if v else math.inf]))
    if len(labels) > 3 or len(single) < 2:
        return LowerBound(math.nan, np.full(len(labels), math.nan))
    a, b = single[-2], single[-1]
    q = next((p for p in labels if p not in (a, b)), None)
    grid = np.zeros(1)
    if q is not None:                          # log grid, dense around the roots 1/lambda of the q block alone
        grid = [-np.geomspace(reach, 1e-4, 200), [0.0], np.geomspace(1e-4, reach, 200)]
        sel = param == q
        lam = np.linalg.eigvals(M[np.ix_(sel, sel)])
        for r in 1.0 / lam[np.abs(lam) > 1.0 / reach]:
            grid.append(r.real + np.linspace(-4.0, 4.0, 161) * (abs(r.imag) + 1e-9 * abs(r)))
        grid = np.unique(np.concatenate(grid))
    best, arg = math.inf, None
    for _ in range(4 if q is not None else 1):
        cand = _pair_roots(M, param, q, grid, a, b).reshape(-1, 3)
        norm = np.nanmax(np.abs(cand), axis=1) if cand.size else np.array([])
        norm = np.where(np.all(np.isfinite(cand), axis=1), norm, np.inf)
        if norm.size and norm.min() < best:
            best, arg = float(norm.min()), cand[int(np.argmin(norm))]
        if q is None or arg is None:
            break
        j = int(np.argmin(np.abs(grid - arg[0])))
        grid = np.linspace(grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)], 81)
    if arg is None:
        return LowerBound(0.0, np.full(len(labels), math.inf))
    order = {p: i for i, p in enumerate([q, a, b] if q is not None else [a, b])}
    delta = np.array([arg[order[p] + (0 if q is not None else 1)] for p in labels])
    return LowerBound(1.0 / best, delta)
