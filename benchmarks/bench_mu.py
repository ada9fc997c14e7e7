"""mu_bound's CPU time: the solver before issue 24 item 4 against the current one, side by side in this process.

Cases (``nanoscan.robust.mu.mu_bound``, f1 and the two input gains as real parameters):

- yong2009's paper design (``design_stage(load("yong2009"), weights="paper")``, 22 controller
  states) at f1 +-10 % and +-30 %, gains +-10 %;
- the 2x2 design D-K starts from (``method="hinf-mimo"``, 34 states: the size of a D-K iterate's
  controller, built in a second instead of running ``dk_design``), same boxes;
- ``--dk``: the controller ``dk_design(yong2009, f1=0.8:1.2,gain=0.9:1.1, require=False)`` keeps
  (its design about 30 s more), f1 +-20 %, gains +-10 %;
- family stages ``nanoscan.stage.family.random_stage(seed)`` with ``design_stage(stage,
  weights="auto")`` at f1 +-10 % and +-30 %, gains +-10 % (a seed whose design fails is skipped
  and said so).

"old" is a verbatim copy (below) of ``robust/mu_dg.py`` and ``robust/mu.py`` at commit 1195dc9:
the Dinkelbach/barrier solver whose Newton started every level at mu = 1e-5 t with s just inside
the boundary (most centrings ran into the 60-step cap), four determinants per grid point in the
real lower bound, one Osborne balance and one plant build per frequency. "new" is the package's
with ``scalings="diagonal"`` (the same scaling set as the old), and "full D-G" the package's
default (full Hermitian D and G on the repeated f1 block where the peak can be): its time, its
peak against the diagonal one's, and against the real-mu lower bound (upper/lower: how tight).
Both return certified bounds (``certify`` at the returned D, G); the peaks are compared
(``rel``: (new - old) / old; both converge beta^2 to rel_tol 1e-4 at the points that can hold the
peak, so |rel| up to about 1e-4 is the two solvers' tolerance, and a lower new peak is a tighter
certified bound). Per case: CPU seconds (``time.process_time``, best of ``--repeat``), their
ratio, the two peaks and their frequencies, and where the new time goes (cProfile, cumulative
seconds of the main steps: the rays' walk on the discrete loop, the emulation crossings, the
closed loop M on the grid, the D-G solves, the real lower bound).

Run: ``PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_mu.py [--seeds 0 1 2] [--dk]``
"""
from __future__ import annotations

import argparse
import cProfile
import math
import pstats
import time

import numpy as np
import scipy.linalg as sla

from nanoscan import progress
from nanoscan.design import design_stage
from nanoscan.errors import DesignError
from nanoscan.robust import mu as new_mu
from nanoscan.robust.margins import freq_response
from nanoscan.robust.mu import MuResult, _param_labels, box_crossings, uncertain_plant
from nanoscan.robust.mu_dg import DGBound, LowerBound
from nanoscan.robust.crossings import emulation_crossing
from nanoscan.sim.loop import controller_ss
from nanoscan.stage import load
from nanoscan.stage.family import random_stage


# ----------------------------------------------------------------------------------------------
# The previous method: robust/mu_dg.py and robust/mu.py at commit 1195dc9, verbatim.
# ----------------------------------------------------------------------------------------------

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


def closed_loop_m(stage, controller, freq_hz, *, f1_range: float = 0.1, gain_range: float = 0.1):
    """Return (M, blocks): M (n, k, k) from w to z with the loop closed, per frequency [Hz]."""
    A, Bw, Bu, Cz, Dzw, Dzu, C, Dw, D, delay_s, blocks = uncertain_plant(stage, f1_range=f1_range, gain_range=gain_range)
    f = np.asarray(freq_hz, dtype=float)
    s = 2j * np.pi * f
    T = 1.0 / stage.fs_hz
    c = stage.converters.computation_delay_samples
    Kd = freq_response(controller_ss(controller), f, stage.fs_hz)
    hold = np.where(f > 0, (1 - np.exp(-s * T)) / np.where(f > 0, s * T, 1.0), 1.0)
    out = []
    n = A.shape[0]
    for i, si in enumerate(s):
        R = np.linalg.solve(si * np.eye(n) - A, np.hstack([Bw, Bu]))
        k = Bw.shape[1]
        Pzw, Pzu = Cz @ R[:, :k] + Dzw, Cz @ R[:, k:] + Dzu
        Sd = np.diag(np.exp(-si * delay_s))
        Pvw, Pvu = Sd @ (C @ R[:, :k] + Dw), Sd @ (C @ R[:, k:] + D)
        Kc = Kd[i] * np.exp(-si * c * T) * hold[i]        # controller, computation delay, hold
        # u = -Kc v,  v = Pvw w + Pvu u  ->  u = -(I + Kc Pvu)^-1 Kc Pvw w
        U = -np.linalg.solve(np.eye(2) + Kc @ Pvu, Kc @ Pvw)
        out.append(Pzw + Pzu @ U)
    return np.array(out), blocks


def _screened_bounds(M: np.ndarray, param: np.ndarray, t, first=(), floor: float = 0.0) -> tuple:
    """Return (upper, converged, lower) over the frequencies of M (n, k, k).

    Every point first gets the complex-mu bound of its Osborne-balanced matrix (sigma_max, D only:
    a valid but loose upper bound). The points ``first`` (the crossings) are converged, then the
    others in decreasing order of their screen until the next screen is below the running peak;
    each of those stops as soon as it is certified below the running peak (``stop_below``), and
    counts as converged only if it did not stop there. ``floor`` starts the running peak.
    """
    n = M.shape[0]
    upper = np.empty(n)
    for i in range(n):
        s = np.exp(osborne(M[i]))
        upper[i] = float(np.linalg.norm(s[:, None] * M[i] / s[None, :], 2))
        t.advance()
    conv = np.zeros(n, bool)
    lower = np.full(n, np.nan)
    sol: dict = {}
    best = floor
    order = list(dict.fromkeys([int(i) for i in first] + [int(i) for i in np.argsort(-upper)]))
    for i in order:
        if i not in first and upper[i] <= best:
            break                              # the screens are in decreasing order from here
        near = [j for j in (i - 1, i + 1) if j in sol]
        r = dg_bound(M[i], start=sol[near[0]] if near else None, rel_tol=1e-4,
                     stop_below=0.0 if i in first else best)
        upper[i], sol[i] = min(upper[i], r.beta), r
        conv[i] = i in first or upper[i] > best
        if conv[i]:
            lower[i] = real_lower(M[i], param).value
        best = max(best, upper[i])
    return upper, conv, lower


def _crossing_freqs(stage, controller, crossings, param, *, f1_range, gain_range) -> np.ndarray:
    """Return the exact and the emulation crossing frequencies [Hz] of the rays that reached an edge."""
    m_at = lambda f: closed_loop_m(stage, controller, f, f1_range=f1_range, gain_range=gain_range)[0]  # noqa: E731
    out = []
    for c in crossings:
        if not math.isinf(c.t_edge) and 0 < c.freq_hz < 0.5 * stage.fs_hz:
            out += [c.freq_hz, emulation_crossing(m_at, param, c)]
    f = np.asarray([x for x in out if 0 < x < 0.5 * stage.fs_hz], dtype=float)
    return np.unique(np.round(f, 9))


def mu_bound(stage, controller, *, f1_range: float = 0.1, gain_range: float = 0.1, freq_hz=None) -> MuResult:
    """Return the :class:`MuResult` of the D-G upper bound over a frequency grid.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.formats.Controller
    f1_range, gain_range : float
        Relative ranges of the first-mode frequency and input gains that delta = +-1 stands for
        (default +-10 %); mu < 1 means robust stability over that box, 1/mu scales the box to the
        largest one the bound guarantees.
    freq_hz : array, optional
        Grid [Hz] (default 300 log-spaced points from 10 Hz to fs/2, the rays' crossing
        frequencies, and 41 points refined around the peak).

    Returns
    -------
    MuResult
        ``upper`` holds a certified bound at every frequency: converged (``converged``) wherever it
        could hold the peak, screened elsewhere; ``lower`` a real-mu lower bound where converged;
        ``peak`` = max(grid peak, 1/t_e of the rays), ``crossings`` the rays.
    """
    blocks = closed_loop_m(stage, controller, [1.0], f1_range=f1_range, gain_range=gain_range)[1]
    param = _param_labels(blocks)
    cross = box_crossings(stage, controller, f1_range=f1_range, gain_range=gain_range, blocks=blocks)
    kw = {"f1_range": f1_range, "gain_range": gain_range}
    if freq_hz is None:
        fc = _crossing_freqs(stage, controller, cross, param, **kw)
        f = np.unique(np.concatenate([np.geomspace(10.0, 0.4999 * stage.fs_hz, 300), fc]))
        first = np.searchsorted(f, fc)
    else:
        f, first = np.asarray(freq_hz, dtype=float), np.array([], int)
    M, _ = closed_loop_m(stage, controller, f, **kw)
    with progress.task("mu upper bound", total=f.size + (41 if freq_hz is None else 0), unit="frequencies") as t:
        ub, conv, lb = _screened_bounds(M, param, t, first=set(first.tolist()))
        if freq_hz is None:
            i = int(np.argmax(ub))
            fine = np.linspace(f[max(i - 1, 0)], f[min(i + 1, f.size - 1)], 41)
            Mf, _ = closed_loop_m(stage, controller, fine, **kw)
            uf, cf, lf = _screened_bounds(Mf, param, t, floor=float(ub.max()))
            f, ub, conv, lb = (np.concatenate(p) for p in ((f, fine), (ub, uf), (conv, cf), (lb, lf)))
            order = np.argsort(f, kind="stable")
            f, ub, conv, lb = f[order], ub[order], conv[order], lb[order]
    i = int(np.argmax(ub))
    loop = max((1.0 / c.t_edge for c in cross if not math.isinf(c.t_edge)), default=0.0)
    grid_lower = float(np.nanmax(lb)) if np.any(np.isfinite(lb)) else math.nan
    peak, peak_hz = float(ub[i]), float(f[i])
    if loop > peak:                            # the exact loop lost stability inside the grid's box: trust it
        c = max((c for c in cross if not math.isinf(c.t_edge)), key=lambda c: 1.0 / c.t_edge)
        peak, peak_hz = loop, c.freq_hz
    return MuResult(peak=peak, peak_hz=peak_hz, freq_hz=f, upper=ub,
                    ranges={"f1_scale": f1_range, "gain_scale": gain_range}, blocks=blocks,
                    lower=lb, converged=conv, peak_lower=float(np.nanmax([grid_lower, loop])),
                    crossings=cross, grid_peak=float(ub[i]))


# ----------------------------------------------------------------------------------------------
# The comparison.
# ----------------------------------------------------------------------------------------------

#: the steps of the new mu_bound whose cumulative CPU the profile line shows: (label, function); "M" is
#: the closed loop on the grid (its evaluations inside the emulation crossings count there)
STEPS = (("rays", "box_crossings"), ("emul", "_crossing_freqs"), ("M", "m_at"), ("D-G", "dg_bound"),
         ("full D-G", "dg_bound_full"), ("lower", "real_lower"))


def _cpu(fn, repeat: int):
    """Return (best CPU seconds over ``repeat`` runs, the last result)."""
    best, res = math.inf, None
    for _ in range(repeat):
        t0 = time.process_time()
        res = fn()
        best = min(best, time.process_time() - t0)
    return best, res


def _where(fn) -> str:
    """Return one line: the cumulative CPU seconds of each of STEPS inside ``fn`` (under cProfile)."""
    pr = cProfile.Profile()
    pr.enable()
    fn()
    pr.disable()
    st = pstats.Stats(pr).stats
    total = max((v[3] for (_, _, name), v in st.items() if name == "mu_bound"), default=math.nan)
    cum = {label: sum(v[3] - (sum(c[3] for (_, _, n), c in v[4].items() if n == "im") if func == "m_at" else 0.0)
                      for (fname, _, name), v in st.items() if name == func and "nanoscan" in fname)
           for label, func in STEPS}
    rest = total - sum(cum.values())
    return " ".join(f"{k} {v:.2f}" for k, v in cum.items()) + f" other {rest:.2f} (of {total:.2f} s profiled)"


def run_case(name: str, stage, ctrl, f1_range: float, gain_range: float, repeat: int) -> dict:
    """Run the old mu_bound, the new one with diagonal scalings and with full ones (the default); print its rows."""
    kw = {"f1_range": f1_range, "gain_range": gain_range}
    t_old, old = _cpu(lambda: mu_bound(stage, ctrl, **kw), repeat)
    t_new, new = _cpu(lambda: new_mu.mu_bound(stage, ctrl, scalings="diagonal", **kw), repeat)
    t_full, full = _cpu(lambda: new_mu.mu_bound(stage, ctrl, **kw), repeat)
    rel = (new.peak - old.peak) / old.peak
    print(f"{name:34s} {t_old:7.2f} {t_new:7.2f} {t_old / t_new:6.1f}x {old.peak:10.6f} {new.peak:10.6f} "
          f"{rel:+9.1e} {old.peak_hz:9.1f} {new.peak_hz:9.1f}")
    print(f"{'':34s} full D-G: {t_full:.2f} s ({t_full / t_new:.1f}x the diagonal), peak {full.peak:.6f} at "
          f"{full.peak_hz:.1f} Hz, {full.peak / new.peak:.3f} of the diagonal's; lower bound {full.peak_lower:.6f} "
          f"(upper/lower {full.peak / full.peak_lower:.4f})")
    print(f"{'':34s} full: {_where(lambda: new_mu.mu_bound(stage, ctrl, **kw))}")
    return {"name": name, "t_old": t_old, "t_new": t_new, "t_full": t_full, "rel": rel,
            "gap": full.peak / full.peak_lower}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2], help="family seeds (default 0 1 2)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per method; the best CPU time is shown")
    ap.add_argument("--dk", action="store_true", help="also the controller of dk_design (about 30 s more)")
    args = ap.parse_args()
    progress.configure(enabled=False)
    yong = load("yong2009")
    cases = []
    paper = design_stage(yong, weights="paper").controller
    mimo = design_stage(yong, weights="paper", method="hinf-mimo").controller
    for rf in (0.1, 0.3):
        cases.append((f"yong2009 paper f1 {rf:.0%} g 10%", yong, paper, rf, 0.1))
    for rf in (0.1, 0.3):
        cases.append((f"yong2009 hinf-mimo f1 {rf:.0%} g 10%", yong, mimo, rf, 0.1))
    if args.dk:
        from nanoscan.robust.dk import dk_design, parse_dk_box
        t0 = time.process_time()
        dk = dk_design(yong, parse_dk_box("f1=0.8:1.2,gain=0.9:1.1"), require=False)
        n = controller_ss(dk.controller)[0].shape[0]
        print(f"dk_design: {n} controller states, {time.process_time() - t0:.0f} s CPU")
        cases.append(("yong2009 dk f1 20% g 10%", yong, dk.controller, 0.2, 0.1))
    for seed in args.seeds:
        stage = random_stage(seed)
        try:
            ctrl = design_stage(stage, weights="auto").controller
        except DesignError as exc:
            print(f"family seed {seed}: skipped, its auto design fails ({str(exc)[:80]})")
            continue
        for rf in (0.1, 0.3):
            cases.append((f"family {seed} auto f1 {rf:.0%} g 10%", stage, ctrl, rf, 0.1))
    print(f"{'case':34s} {'old s':>7s} {'new s':>7s} {'ratio':>7s} {'peak old':>10s} {'peak new':>10s} "
          f"{'rel':>9s} {'Hz old':>9s} {'Hz new':>9s}")
    rows = [run_case(*c, repeat=args.repeat) for c in cases]
    worst = max(rows, key=lambda r: abs(r["rel"]))
    print(f"total CPU old {sum(r['t_old'] for r in rows):.1f} s, new {sum(r['t_new'] for r in rows):.1f} s; "
          f"slowest new {max(r['t_new'] for r in rows):.2f} s; largest |rel| of the peaks {abs(worst['rel']):.1e} "
          f"({worst['name']})")
    print(f"full D-G (the default): total {sum(r['t_full'] for r in rows):.1f} s, slowest {max(r['t_full'] for r in rows):.2f} s; "
          f"upper/lower bound at most {max(r['gap'] for r in rows):.4f}")


if __name__ == "__main__":
    main()
