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
2. scaled Dinkelbach steps on t = beta^2 (Crouzeix, Ferland & Schaible 1985): at fixed t the
   convex subproblem min s s.t. s D_p + t D(d) - X(d, g) >= 0, sum d = k (D_p the D it starts
   from), solved along a primal log-barrier path: mu from (the last drop of t) / nu down by 10x per
   centring, each centring a damped equality-constrained Newton (self-concordant step 1/(1 +
   lambda), full steps near the centre), s started at its exact centre; then t drops to the
   generalized eigenvalue at the new (d, g).

Issue 24 item 4 (``benchmarks/bench_mu.py``): the barrier used to start every level at mu = 1e-5 t
with s just inside the boundary, thousands of barrier units from its centre, so on yong2009's
paper design (default box) 149 of ``mu_bound``'s 210 centrings ran into their cap of 59 Newton
steps (9,900 steps, 32,000 Cholesky factors); now about 390 centrings of 8.6 steps (3,340 steps,
one factor per step), and the peaks lie within 2e-4 of the old ones, never above them.

The value reported is never the optimiser's: it is sqrt of the largest eigenvalue of
D^-1/2 X D^-1/2 recomputed at the returned (D, G) in the caller's coordinates (``certify``).
The lower bound (``real_lower``) is a destabilising real Delta found on det(I - M Delta) = 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

_trtri = sla.lapack.ztrtri                    # the inverse of a triangular factor


@dataclass(frozen=True)
class DGBound:
    """beta (the certified bound), the scalings D = diag(d), G = diag(g), and the work done."""

    beta: float
    d: np.ndarray
    g: np.ndarray
    newton_steps: int


def osborne(M: np.ndarray, groups: np.ndarray | None = None, iters: int = 40) -> np.ndarray:
    """Return log s with diag(s) |M| diag(1/s) balanced (each group's row and column 2-norms equal).

    ``M`` may be a stack (n, k, k): each matrix is balanced on its own (its own stop), in one pass.
    """
    M = np.asarray(M)
    one = M.ndim == 2
    Ms = M[None] if one else M
    n, k = Ms.shape[0], Ms.shape[-1]
    groups = np.arange(k) if groups is None else np.asarray(groups)
    ng = int(groups.max()) + 1
    P = np.zeros((k, ng))                       # channel -> group sums
    P[np.arange(k), groups] = 1.0
    A = np.abs(Ms) ** 2
    A[:, np.arange(k), np.arange(k)] = 0.0
    x = np.zeros((n, k))
    act = np.arange(n)
    for _ in range(iters):
        e = np.exp(2.0 * x[act])
        B = A[act] * (e[:, :, None] / e[:, None, :])
        r, c = B.sum(2) @ P, B.sum(1) @ P
        ok = (r > 0) & (c > 0)
        step = np.where(ok, 0.25 * np.log(np.where(ok, c, 1.0) / np.where(ok, r, 1.0)), 0.0)[:, groups]
        step = np.clip(step, -10.0, 10.0)
        x[act] += step
        act = act[np.abs(step).max(1) >= 1e-4]
        if not act.size:
            break
    x -= x.mean(1, keepdims=True)
    return x[0] if one else x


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


def _gen_lam(y_d, y_g, R2, G2, e, k):
    """Return the largest generalized eigenvalue of (X, D) at group scalings y_d, real-channel y_g.

    ``R2`` (nd, k*k) and ``G2`` (ng, k*k) are the pencil's matrices flattened, ``e`` (nd, k) the
    diagonal of each E_j.
    """
    X = (y_d @ R2 + y_g @ G2).reshape(k, k)
    s = 1.0 / np.sqrt(y_d @ e)
    return float(np.linalg.eigvalsh(s[:, None] * X * s[None, :])[-1])


def _factor(y, A2, k, nd, ng, c, mu):
    """Return (L, f): the Cholesky factor of F(y) = sum y_i A_i and the barrier value
    s/mu - log det F - sum log d - sum log(c^2 - g^2); (None, inf) outside its domain."""
    gg = y[nd:nd + ng]
    if y[:nd].min() <= 0 or (ng and np.abs(gg).max() >= c):
        return None, math.inf
    try:
        L = np.linalg.cholesky((y @ A2).reshape(k, k))
    except np.linalg.LinAlgError:
        return None, math.inf
    f = (y[-1] / mu - 2.0 * float(np.log(L.diagonal().real).sum())
         - float(np.log(y[:nd]).sum()) - float(np.log(c * c - gg * gg).sum()))
    return L, f


def _center(y, A, nd, ng, c, mu, weights, *, tol=1e-6, max_steps=60):
    """Return (y, steps): y re-centred by damped equality-constrained Newton on the barrier at mu.

    The barrier is self-concordant, so the damped step 1/(1 + lambda) (lambda^2 = the Newton
    decrement) stays inside its domain and lowers it by at least lambda - log(1 + lambda); the full
    step is taken once lambda <= 1/4, where Newton converges quadratically. It stops at a decrement
    below ``tol`` (the barrier is then within about tol/2 of its minimum, i.e. s within mu tol/2).
    One Cholesky factor per step: the accepted trial point's is the next step's. Armijo
    backtracking remains, a guard against rounding only.
    """
    nv = y.size
    k = A.shape[1]
    A2 = A.reshape(nv, k * k)
    K = np.zeros((nv + 1, nv + 1))             # the KKT matrix [[H, a], [a^T, 0]] of sum w_j d_j = const
    K[:nd, nv] = weights
    K[nv, :nd] = weights
    rhs = np.zeros(nv + 1)
    di, gi = np.arange(nd), np.arange(nd, nd + ng)
    diag = np.arange(0, k * k, k + 1)
    L, f = _factor(y, A2, k, nd, ng, c, mu)
    if L is None:
        return y, 0
    for step_no in range(1, max_steps + 1):
        Li, info = _trtri(L, lower=1)
        if info:
            return y, step_no
        B = (Li @ A @ Li.conj().T).reshape(nv, k * k)       # L^-1 A_i L^-H
        Br = np.concatenate([B.real, B.imag], 1)
        H = Br @ Br.T                                       # tr(F^-1 A_i F^-1 A_j)
        grad = -B[:, diag].real.sum(1)                      # -tr(F^-1 A_i)
        yd, gg = y[:nd], y[nd:nd + ng]
        grad[di] -= 1.0 / yd
        H[di, di] += 1.0 / yd ** 2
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
        if not np.abs(dy).max() < 1e150:       # a singular KKT system, numerically (or nan)
            return y, step_no
        y, L, f, done = _damped_step(y, dy, float(-grad @ dy), f, lambda x: _factor(x, A2, k, nd, ng, c, mu), tol)
        if done:
            return y, step_no
    return y, max_steps


def _damped_step(y, dy, dec, f, factor, tol):
    """Return (y, factor, value, done): one damped Newton step of a self-concordant barrier.

    ``dec`` is the Newton decrement squared, ``factor(y) -> (factor, value)`` the barrier (value
    inf outside its domain). Below ``tol`` it is converged: one last full step if it does not raise
    the barrier. Otherwise the step 1/(1 + lambda) (full once lambda <= 1/4), backtracked by
    Armijo against rounding; done when even 1e-10 of the step does not descend.
    """
    if dec < tol:
        L2, f2 = factor(y + dy)
        return (y + dy if f2 <= f else y), L2, f2, True
    lam = math.sqrt(dec)
    t = 1.0 if lam <= 0.25 else 1.0 / (1.0 + lam)
    while True:
        L2, f2 = factor(y + t * dy)
        if f2 <= f - 0.25 * t * dec:
            return y + t * dy, L2, f2, False
        t *= 0.5
        if t < 1e-10:
            return y, None, f, True


def _s_center(ev, mu):
    """Return delta with sum 1/(ev + delta) = 1/mu: the barrier's minimiser over s alone (ev ascending).

    Newton from the left of the root (a convex decreasing function: the iterates rise to it).
    """
    d = -float(ev[0]) + mu
    for _ in range(60):
        r = ev + d
        step = (float(np.sum(1.0 / r)) - 1.0 / mu) / float(np.sum(1.0 / (r * r)))
        d += step
        if step <= 1e-9 * (abs(d) + mu):
            break
    return d


def _dinkelbach(R, Gb, E, y_d, y_g, *, c, rel_tol, max_levels, stop_t=-1.0, sigma=0.1, eps_in=0.1):
    """Return (t, y_d, y_g, steps): t = beta^2, the lowest generalized eigenvalue met, and its (d, g).

    Each outer step fixes t and solves the convex subproblem

        min s  s.t.  s D_p + t D(d) - X(d, g) >= 0,  sum d = k,  |g| < c,

    with D_p the D it starts from (the scaled Dinkelbach step of Crouzeix, Ferland & Schaible 1985),
    along a barrier path: mu starts at gap / nu (gap: the last drop of t, at first t itself; nu =
    k + nd + 2 ng, the barrier's parameter) with s at its exact centre for the starting (d, g), then
    falls by ``sigma`` per centring until nu mu <= ``eps_in`` |s| or the floor 1e-2 rel_tol t / nu.
    Then t drops to the generalized eigenvalue at the new (d, g). It stops when t drops by less
    than ``rel_tol`` with mu at the floor, after ``max_levels`` centrings, or once t <= ``stop_t``
    (checked after every centring: each iterate is a valid certificate).
    """
    nd, ng, k = R.shape[0], Gb.shape[0], R.shape[1]
    sizes = np.einsum("jii->j", E)
    e = np.einsum("jii->ji", E)
    R2, G2 = R.reshape(nd, k * k), Gb.reshape(ng, k * k)
    nu = k + nd + 2 * ng
    t = _gen_lam(y_d, y_g, R2, G2, e, k)
    best = (t, y_d, y_g)
    mu_min = 1e-2 * rel_tol * max(t, 1e-300) / nu
    gap, levels, steps = t, 0, 0
    while levels < max_levels and t > 0:
        dp = y_d @ e
        A = np.concatenate([t * E - R, -Gb, np.diag(dp)[None]], 0)
        sq = 1.0 / np.sqrt(dp)
        F0 = (np.concatenate([y_d, y_g]) @ A[:-1].reshape(nd + ng, k * k)).reshape(k, k)
        mu = max(gap / nu, mu_min)
        y = np.concatenate([y_d, y_g, [_s_center(np.linalg.eigvalsh(sq[:, None] * F0 * sq[None, :]), mu)]])
        while True:
            y, n = _center(y, A, nd, ng, c, mu, sizes)
            steps, levels = steps + n, levels + 1
            w = k / float(sizes @ y[:nd])
            y_d, y_g = y[:nd] * w, np.clip(y[nd:nd + ng] * w, -0.999 * c, 0.999 * c)
            t_c = _gen_lam(y_d, y_g, R2, G2, e, k)
            if t_c < best[0]:
                best = (t_c, y_d, y_g)
            if best[0] <= stop_t or levels >= max_levels or mu <= mu_min or nu * mu <= eps_in * abs(y[-1]):
                break
            mu = max(sigma * mu, mu_min)
        done = t - t_c <= rel_tol * t and mu <= mu_min
        gap = t - t_c if t_c < t else 0.1 * gap
        t = min(t, t_c)
        if done or best[0] <= stop_t:
            break
    return best[0], best[1], best[2], steps


def dg_bound(M: np.ndarray, *, groups=None, real=None, start: DGBound | None = None,
             rel_tol: float = 1e-6, g_cap: float = 1e3, max_levels: int = 400,
             stop_below: float = 0.0, log_scale: np.ndarray | None = None) -> DGBound:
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
        Barrier centrings at most (each a damped Newton centring; every one leaves a valid
        bound); a few give a cheap one.
    g_cap : float
        |g| bound in balanced coordinates (a restriction of the scalings: the bound stays valid).
    stop_below : float
        Stop as soon as the bound is <= this (a screening threshold: the result is still a
        certified upper bound, only not converged); 0 converges fully.
    log_scale : array (k,), optional
        ``osborne(M, groups)``, when the caller has it already (``mu_bound``'s screen).
    """
    M = np.asarray(M, dtype=complex)
    k = M.shape[0]
    groups = np.arange(k) if groups is None else np.asarray(groups, dtype=int)
    real = np.ones(k, bool) if real is None else np.asarray(real, dtype=bool)
    if not np.all(np.isfinite(M)) or not np.any(M):
        return DGBound(0.0 if np.all(np.isfinite(M)) else math.inf, np.ones(k), np.zeros(k), 0)
    s = np.exp(osborne(M, groups) if log_scale is None else np.asarray(log_scale, dtype=float))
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
        lam = lambda yd, yg: _gen_lam(yd, yg, R.reshape(nd, -1), Gb.reshape(yg.size, -1), np.einsum("jii->ji", E), k)  # noqa: E731
        if not lam(y_d, y_g) <= 1.5 * lam(np.ones(nd), np.zeros(y_g.size)):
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
    """Return (n, 2, 3) candidate (delta_q, x, y) with det(I - M Delta) = 0, x, y real (nan if none).

    With the channels ordered (q block Q; a, b), det(I - M Delta) = det(I - dq M_QQ) det(I - S Delta_ab),
    S(dq) = M_ab,ab + dq M_ab,Q (I - dq M_QQ)^-1 M_Q,ab (the Schur complement), so up to the common
    factor det(I - dq M_QQ), which leaves the real roots where they are, the determinant is
    c0 + c1 x + c2 y + c3 x y with c0 = 1, c1 = -S_11, c2 = -S_22, c3 = det S. S comes from one
    eigendecomposition of M_QQ for the whole grid (a QR per grid point when its eigenvectors are
    ill-conditioned): the same quadratic as four determinants per point, at a fraction of the cost.
    """
    k = M.shape[0]
    dq = np.atleast_1d(np.asarray(dq, dtype=float))
    ab = np.array([int(np.flatnonzero(param == a)[0]), int(np.flatnonzero(param == b)[0])])
    Q = np.array([j for j in range(k) if j not in ab], dtype=int)    # the q block (labels: q, a, b)
    S = np.broadcast_to(M[np.ix_(ab, ab)], (dq.size, 2, 2))
    if Q.size:
        lam, V = np.linalg.eig(M[np.ix_(Q, Q)])
        if np.linalg.cond(V) < 1e8:
            with np.errstate(divide="ignore", invalid="ignore"):
                w = dq[:, None] / (1.0 - dq[:, None] * lam[None, :])
            S = S + np.einsum("ai,ni,ib->nab", M[np.ix_(ab, Q)] @ V, w, np.linalg.solve(V, M[np.ix_(Q, ab)]))
        else:                                  # det[C, u, v] = kappa det(Z^H [u v]), Z the complement of C's columns
            C = np.eye(k)[None][:, :, Q] - M[None][:, :, Q] * dq[:, None, None]
            Z = np.linalg.qr(C, mode="complete")[0][:, :, Q.size:]
            U = np.zeros((k, 4), complex)      # e_a, M e_a, e_b, M e_b: the a, b columns are e - x M e
            U[ab[0], 0], U[:, 1], U[ab[1], 2], U[:, 3] = 1.0, M[:, ab[0]], 1.0, M[:, ab[1]]
            P = Z.conj().transpose(0, 2, 1) @ U
            det2 = lambda i, j: P[:, 0, i] * P[:, 1, j] - P[:, 1, i] * P[:, 0, j]   # noqa: E731
            return _quad_roots(dq, det2(0, 2), -det2(1, 2), -det2(0, 3), det2(1, 3))
    return _quad_roots(dq, np.ones(dq.size, complex), -S[:, 0, 0], -S[:, 1, 1],
                       S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0])


def _quad_roots(dq, c0, c1, c2, c3):
    """Return (n, 2, 3) (dq, x, y): the real roots of c0 + c1 x + c2 y + c3 x y = 0 (Im of y(x) = 0: a quadratic in x)."""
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


# --- Full D and G on repeated real scalars -------------------------------------------------------
#
# For a real scalar repeated r times (delta I_r: yong2009's first-mode frequency enters the LFT
# on the 8 rows of its four oscillators), the scalings that commute with the structure are any
# Hermitian D > 0 and any Hermitian G on those r channels (Young, Newlin & Doyle 1995), not only
# diagonal ones. ``dg_bound_full`` optimises over that whole set: a tighter bound than
# ``dg_bound``'s, at r^2 real parameters per block for D and as many for G instead of r each, so it
# is used to refine the frequencies that hold the peak (``mu.mu_bound``), started from the
# diagonal optimum (a feasible point of the larger set: it can only go down). The solver is the
# same scaled Dinkelbach path along a barrier; its LMIs are the main one, D_b > 0 and
# -c I < G_b < c I per block (the last two are what ``_factor``'s log d and log(c^2 - g^2) are for
# scalar blocks).


def _hermitian_basis(k: int, idx) -> list:
    """Return the real basis of the Hermitian k x k matrices supported on the channels ``idx``."""
    out = []
    for a in idx:
        P = np.zeros((k, k), complex)
        P[a, a] = 1.0
        out.append(P)
    for i, a in enumerate(idx):
        for b in idx[i + 1:]:
            P = np.zeros((k, k), complex)
            P[a, b] = P[b, a] = 1.0
            out.append(P)
            P = np.zeros((k, k), complex)
            P[a, b], P[b, a] = 1j, -1j
            out.append(P)
    return out


def certify_full(M: np.ndarray, D: np.ndarray, G: np.ndarray) -> float:
    """Return the smallest beta with M^H D M + j(GM - M^H G) - beta^2 D <= 0 at full Hermitian D > 0 and G."""
    X = M.conj().T @ D @ M + 1j * (G @ M - M.conj().T @ G)
    L = np.linalg.cholesky(0.5 * (D + D.conj().T))
    Li = np.linalg.inv(L)
    Y = Li @ X @ Li.conj().T
    lam = float(np.linalg.eigvalsh(0.5 * (Y + Y.conj().T))[-1])
    return math.sqrt(max(lam, 0.0))


def _lmi_barrier(y, lmis, mu):
    """Return (factors, value): Cholesky factors of every F_l(y) = C_l + sum y_i A_li and
    s/mu - sum log det F_l; (None, inf) outside the domain."""
    f = y[-1] / mu
    Ls = []
    for C, A2, m in lmis:
        try:
            L = np.linalg.cholesky((C + y @ A2).reshape(m, m))
        except np.linalg.LinAlgError:
            return None, math.inf
        Ls.append(L)
        f -= 2.0 * float(np.log(L.diagonal().real).sum())
    return Ls, f


def _lmi_center(y, lmis, weights, mu, *, tol=1e-6, max_steps=60):
    """Return (y, steps): ``_center`` for a list of LMIs (C, A (nv, m*m), m): damped Newton on
    the barrier at mu, subject to weights . y = const."""
    nv = y.size
    K = np.zeros((nv + 1, nv + 1))
    K[:nv, nv] = weights
    K[nv, :nv] = weights
    rhs = np.zeros(nv + 1)
    Ls, f = _lmi_barrier(y, lmis, mu)
    if Ls is None:
        return y, 0
    for step_no in range(1, max_steps + 1):
        H = np.zeros((nv, nv))
        grad = np.zeros(nv)
        grad[-1] = 1.0 / mu
        for (C, A2, m), L in zip(lmis, Ls):
            Li, info = _trtri(L, lower=1)
            if info:
                return y, step_no
            B = (Li @ A2.reshape(nv, m, m) @ Li.conj().T).reshape(nv, m * m)
            Br = np.concatenate([B.real, B.imag], 1)
            H += Br @ Br.T
            grad -= B[:, np.arange(0, m * m, m + 1)].real.sum(1)
        K[:nv, :nv] = H
        rhs[:nv] = -grad
        try:
            dy = np.linalg.solve(K, rhs)[:nv]
        except np.linalg.LinAlgError:
            return y, step_no
        if not np.abs(dy).max() < 1e150:
            return y, step_no
        y, Ls, f, done = _damped_step(y, dy, float(-grad @ dy), f, lambda x: _lmi_barrier(x, lmis, mu), tol)
        if done:
            return y, step_no
    return y, max_steps


def _full_lam(Dm: np.ndarray, X: np.ndarray) -> float:
    """Return the largest generalized eigenvalue of (X, D) (D > 0), inf if D is not."""
    try:
        return float(sla.eigh(X, Dm, eigvals_only=True, subset_by_index=[X.shape[0] - 1, X.shape[0] - 1])[0])
    except (np.linalg.LinAlgError, ValueError):
        return math.inf


def _full_structure(k: int, param: np.ndarray, real: np.ndarray) -> list:
    """Return per block (channels, D basis, G basis): full Hermitian D and G on a real block's
    channels (a repeated real scalar), D = d I and no G on a complex one (a complex full block)."""
    out = []
    for p in dict.fromkeys(param.tolist()):
        b = np.flatnonzero(param == p)
        if real[b[0]]:
            ps = _hermitian_basis(k, list(b))            # the diagonal entries first
            out.append((b, ps, ps))
        else:
            P = np.zeros((k, k), complex)
            P[b, b] = 1.0
            out.append((b, [P], []))
    return out


def dg_bound_full(M: np.ndarray, param, *, real=None, start: DGBound | None = None, rel_tol: float = 1e-6,
                  g_cap: float = 1e3, max_levels: int = 400, stop_below: float = 0.0) -> DGBound:
    """Return the certified :class:`DGBound` of mu(M) with full Hermitian D and G per repeated real scalar.

    Parameters
    ----------
    M : (k, k) complex array
    param : int array (k,)
        The block of each channel: channels with one label are one repeated real scalar (full
        Hermitian D and G on them) or, if complex, one complex full block (D = d I, G = 0).
    real : bool array (k,), optional
        Which channels are real (default all); one value per block.
    start : DGBound, optional
        A diagonal optimum (``dg_bound``'s) of the same M to start from (default D = I, G = 0).
    rel_tol, g_cap, max_levels, stop_below : as in :func:`dg_bound`.

    Returns
    -------
    DGBound
        ``d`` and ``g`` are the full (k, k) Hermitian scalings; ``beta`` is recomputed from them
        (``certify_full``) and is never above the start's or sigma_max.
    """
    M = np.asarray(M, dtype=complex)
    k = M.shape[0]
    param = np.asarray(param)
    real = np.ones(k, bool) if real is None else np.asarray(real, dtype=bool)
    if not np.all(np.isfinite(M)) or not np.any(M):
        return DGBound(0.0 if np.all(np.isfinite(M)) else math.inf, np.eye(k), np.zeros((k, k)), 0)
    labels = {p: i for i, p in enumerate(dict.fromkeys(param.tolist()))}
    groups = np.array([i if real[i] else k + labels[p] for i, p in enumerate(param.tolist())])
    s = np.exp(osborne(M, np.unique(groups, return_inverse=True)[1]))   # one scale per complex block: D stays d I
    Mb = s[:, None] * M / s[None, :]
    st = _full_structure(k, param, real)
    Pd = np.array([p for _, pd, _ in st for p in pd])           # D = sum y_d P_d
    Pg = np.array([p for _, _, pg in st for p in pg]).reshape(-1, k, k)   # G = sum y_g P_g
    nd, ng = Pd.shape[0], Pg.shape[0]
    trace = np.einsum("nii->n", Pd).real
    y_d = np.array([1.0 if j < b.size or not pg else 0.0 for b, pd, pg in st for j in range(len(pd))])  # D = I
    y_g = np.zeros(ng)                                                                             # G = 0
    if start is not None:
        dd, gg = np.asarray(start.d) / s ** 2, np.asarray(start.g) / s ** 2
        if np.all(np.isfinite(dd)) and np.all(dd > 0):
            sc = k / float(dd.sum())
            y_d, y_g, pd_at, pg_at = np.zeros(nd), np.zeros(ng), 0, 0
            for b, pd, pg in st:
                if pg:                                  # real: the diagonal entries come first in the basis
                    y_d[pd_at:pd_at + b.size] = dd[b] * sc
                    y_g[pg_at:pg_at + b.size] = np.clip(gg[b] * sc, -0.9 * g_cap, 0.9 * g_cap)
                else:
                    y_d[pd_at] = float(dd[b].mean()) * sc
                pd_at, pg_at = pd_at + len(pd), pg_at + len(pg)
    R = np.einsum("ab,nbc,cd->nad", Mb.conj().T, Pd, Mb)        # Mb^H P Mb
    Gb = 1j * (Pg @ Mb - Mb.conj().T[None] @ Pg)                # j (P Mb - Mb^H P)
    y_d, y_g, steps = _dinkelbach_full(Mb, R, Gb, Pd, Pg, st, trace, y_d, y_g, c=g_cap, rel_tol=rel_tol,
                                       max_levels=max_levels, stop_t=stop_below * stop_below * (1 - 1e-9))
    S = np.diag(s)
    D = S @ np.einsum("n,nab->ab", y_d, Pd) @ S                 # back to the caller's coordinates
    G = S @ np.einsum("n,nab->ab", y_g, Pg) @ S
    beta = certify_full(M, D, G)
    ref = [float(np.linalg.norm(M, 2))]
    if start is not None:
        ref.append(certify(M, np.asarray(start.d), np.asarray(start.g)))
    if not beta <= min(ref):                   # the start (or D = I, G = 0) certifies its own value
        if start is not None and ref[-1] <= ref[0]:
            return DGBound(ref[-1], np.diag(start.d), np.diag(start.g), steps)
        return DGBound(ref[0], np.eye(k), np.zeros((k, k)), steps)
    return DGBound(beta, D, G, steps)


def _block_norm(G: np.ndarray, st) -> float:
    """Return the largest spectral norm of G's real blocks."""
    return max([float(np.linalg.norm(G[np.ix_(b, b)], 2)) for b, _, pg in st if pg] or [0.0])


def _dinkelbach_full(Mb, R, Gb, Pd, Pg, st, trace, y_d, y_g, *, c, rel_tol, max_levels, stop_t=-1.0,
                     sigma=0.1, eps_in=0.1):
    """Return (y_d, y_g, steps) of the lowest t = beta^2 met: ``_dinkelbach`` over full blocks."""
    k = Mb.shape[0]
    nd, ng = Pd.shape[0], Pg.shape[0]
    nv = nd + ng + 1
    Dm = lambda yd: np.einsum("n,nab->ab", yd, Pd)              # noqa: E731
    Xm = lambda yd, yg: np.einsum("n,nab->ab", yd, R) + np.einsum("n,nab->ab", yg, Gb)  # noqa: E731
    t = _full_lam(Dm(y_d), Xm(y_d, y_g))
    best = (t, y_d, y_g)
    # the small LMIs: D_b > 0 per block (d > 0 for a complex one), -c I < G_b < c I per real block
    small = []
    pd_at, pg_at, nu = 0, 0, k
    for b, pd, pg in st:
        m = b.size if pg else 1
        Ab = np.zeros((nv, m, m), complex)
        Ab[pd_at:pd_at + len(pd)] = Pd[pd_at:pd_at + len(pd)][:, b][:, :, b] if pg else 1.0
        small.append((np.zeros(m * m, complex), Ab.reshape(nv, m * m), m))
        nu += m
        if pg:
            for sign in (-1.0, 1.0):
                Ag = np.zeros((nv, m, m), complex)
                Ag[nd + pg_at:nd + pg_at + len(pg)] = sign * Pg[pg_at:pg_at + len(pg)][:, b][:, :, b]
                small.append(((c * np.eye(m)).reshape(-1).astype(complex), Ag.reshape(nv, m * m), m))
            nu += 2 * m
        pd_at, pg_at = pd_at + len(pd), pg_at + len(pg)
    weights = np.concatenate([trace, np.zeros(ng + 1)])
    mu_min = 1e-2 * rel_tol * max(t, 1e-300) / nu
    gap, levels, steps = t, 0, 0
    while levels < max_levels and t > 0:
        Dp = Dm(y_d)
        A = np.concatenate([t * Pd - R, -Gb, Dp[None]], 0).reshape(nv, k * k)
        Lpi = np.linalg.inv(np.linalg.cholesky(Dp))
        F0 = t * Dp - Xm(y_d, y_g)
        mu = max(gap / nu, mu_min)
        ev = np.linalg.eigvalsh(Lpi @ F0 @ Lpi.conj().T)
        y = np.concatenate([y_d, y_g, [_s_center(ev, mu)]])
        lmis = [(np.zeros(k * k, complex), A, k)] + small
        while True:
            y, n = _lmi_center(y, lmis, weights, mu)
            steps, levels = steps + n, levels + 1
            w = k / float(trace @ y[:nd])
            y_d, y_g = y[:nd] * w, y[nd:nd + ng] * w
            if ng:
                y_g = y_g * min(1.0, 0.999 * c / max(_block_norm(np.einsum("n,nab->ab", y_g, Pg), st), 1e-300))
            t_c = _full_lam(Dm(y_d), Xm(y_d, y_g))
            if t_c < best[0]:
                best = (t_c, y_d, y_g)
            if best[0] <= stop_t or levels >= max_levels or mu <= mu_min or nu * mu <= eps_in * abs(y[-1]):
                break
            mu = max(sigma * mu, mu_min)
        done = t - t_c <= rel_tol * t and mu <= mu_min
        gap = t - t_c if t_c < t else 0.1 * gap
        t, y_d, y_g = best                     # the next level starts from the lowest t met, at its (D, G)
        if done or best[0] <= stop_t:
            break
    return best[1], best[2], steps
