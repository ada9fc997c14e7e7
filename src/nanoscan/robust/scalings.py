"""Rational D-G scalings that are valid at every frequency: the D step of the D-G-K iteration (``robust.dk``).

Young's form of the D-G bound (``nanoscan.robust.mu_dg``; Young, Newlin & Doyle 1995): mu(M) <= beta
if, for some d_i > 0 and real g_i on the real channels,

    sigma_max(N) <= 1,   N = diag(s) M diag(h / s) / beta - j diag(g h),   s = sqrt(d), h = (1 + g^2)^(-1/2).

Rational scalings, per uncertainty channel i:

- ``S_i = k prod (s/z + 1)/(s/p + 1)`` with z, p > 0: stable and minimum phase; |S_i(jw)| = s_i(w).
- For a real channel, g_i(w) is an odd real rational function of w, here a sum of bumps
  ``g(w) = sum_k a_k (w/c_k) / (1 + (w/c_k)^2)`` (a_k real of either sign, c_k > 0). With the even
  polynomial D = prod (c_k^2 - s^2) and the odd N = -sum_k a_k c_k s prod_{l != k} (c_l^2 - s^2),
  g(w) = j N(jw) / D(jw). D^2 - N^2 is even and equals D(jw)^2 + |N(jw)|^2 > 0 on the axis, so it
  has a Hurwitz spectral factor Q (Q(s) Q(-s) = D^2 - N^2). Then ``H_i = D / Q`` and
  ``Gamma_i = N / Q`` are stable and proper, and at s = jw: H = h e^{-j phi_Q}, Gamma = -j g h e^{-j phi_Q}.
- ``R_i = H_i / S_i`` (stable: S_i is minimum phase). A complex channel has H = 1, Gamma = 0.

N(jw) of the scaled plant, diag(S) M diag(R) / beta + diag(Gamma), is Young's N at d = |S|^2 and g
times diagonal unitary factors: diag(e^{j phi_S}) on the left, diag(e^{-j(phi_S + phi_Q)}) on the
right (the diagonal Gamma picks up e^{-j phi_Q}, as its column does). So its sigma_max is Young's at
every frequency: an H-infinity norm gamma <= 1 of the scaled closed loop certifies mu <= beta there,
for the design model, at all frequencies rather than on a grid. The optimisation below works on
the phase-free form (d(w), g(w)) directly, and the state-space realisations reproduce it
(``tests/test_robust_scalings.py`` checks both against ``mu_dg.certify``).

Why not fit the per-frequency optimum (the first D-K of this code base): the optimal (d, g) are not
unique where M barely touches a channel (on yong2009 f1 +-30 % they jump by 1e6 between
neighbouring frequencies), and magnitude fits to them, with a separately fitted direct term not of
the valid form, left the previous controller a scaled norm of 2-3 instead of 1 (order 1: 2.75,
order 5: 2.00). Here the parameters of every channel are optimised for the smallest peak of
sigma_max(N) over the grid (SLSQP on the epigraph, analytic gradient Re(u^H dN v) of the top
singular pair), from a start fitted to the per-frequency optimum. (A reactance function for g, H =
Ev P / P and Gamma = Od P / P with P Hurwitz, is valid as well but monotone between its poles; on
yong2009 f1 +-30 % it stalled at a scaled norm of 6.6 on the second D step at every order.)
No library offers D-G scalings of this kind in Python (MATLAB's ``musyn`` fits D and G with
``fitmagfrd``; python-control and RobustAndOptimalControl.jl have no mu synthesis), hence our own.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.signal import tf2ss

from nanoscan.errors import DesignError

#: bumps in each real channel's g(w)
G_BUMPS = 2
#: |a_k| bound: |g| up to ~10 (h = 0.1). The roots of Q reach about c |a| and c / |a|; with c inside the grid's
#: range this keeps the scaled plant's modes within the K step's pre-flight check (a = 50 put a mode of Q at
#: -2.5 rad/s next to one at 5.6e7 rad/s: "on the imaginary axis" relative to the plant's fastest)
A_MAX = 10.0


def sections_ss(logk: float, z: np.ndarray, p: np.ndarray) -> tuple:
    """Return (A, B, C, D) of k prod (s/z_i + 1)/(s/p_i + 1) as a series of first-order sections."""
    A = np.zeros((0, 0))
    B = np.zeros((0, 1))
    C = np.zeros((1, 0))
    D = np.array([[math.exp(logk)]])
    for zi, pi in zip(z, p):
        # section (s/z + 1)/(s/p + 1) = p/z + (p/z)(z - p)/(s + p); in series after (A, B, C, D)
        a, b, c, d = -pi, 1.0, (pi / zi) * (zi - pi), pi / zi
        n = A.shape[0]
        A = np.block([[A, np.zeros((n, 1))], [b * C, np.array([[a]])]])
        B = np.vstack([B, b * D])
        C = np.hstack([d * C, np.array([[c]])])
        D = d * D
    return A, B, C, D


def _series(first: tuple, second: tuple) -> tuple:
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    n1, n2 = A1.shape[0], A2.shape[0]
    A = np.block([[A1, np.zeros((n1, n2))], [B2 @ C1, A2]])
    return A, np.vstack([B1, B2 @ D1]), np.hstack([D2 @ C1, C2]), D2 @ D1


def g_polynomials(a: np.ndarray, c: np.ndarray) -> tuple:
    """Return (D, N, Q) as numpy polynomials in s (highest power first): g(w) = j N(jw)/D(jw), Q the Hurwitz factor of D^2 - N^2."""
    D = np.array([1.0])
    N = np.zeros(1)
    for k in range(c.size):
        others = np.array([1.0])
        for l in range(c.size):
            if l != k:
                others = np.polymul(others, [-1.0, 0.0, c[l] ** 2])
        N = np.polyadd(N, np.polymul([-a[k] * c[k], 0.0], others))
        D = np.polymul(D, [-1.0, 0.0, c[k] ** 2])
    E = np.polysub(np.polymul(D, D), np.polymul(N, N))
    roots = np.roots(E)
    stable = roots[roots.real < 0]
    if stable.size != (E.size - 1) // 2:
        raise DesignError("D-K scalings: the spectral factor of D^2 - N^2 has roots on the imaginary axis "
                          f"(g bumps a = {np.round(a, 4).tolist()}, c = {np.round(c, 4).tolist()})")
    Q = np.real(np.poly(stable)) * math.sqrt(abs(E[0]))
    return D, N, Q


@dataclass(frozen=True)
class ChannelScaling:
    """One channel's scaling: S = exp(logk) prod (s/z + 1)/(s/p + 1); for a real channel g(w) = sum a_k (w/c_k)/(1 + (w/c_k)^2)."""

    logk: float
    z: np.ndarray
    p: np.ndarray
    real: bool
    a: np.ndarray = field(default_factory=lambda: np.zeros(0))
    c: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def magnitudes(self, w: np.ndarray) -> tuple:
        """Return (s, g): |S(jw)| and g(w) (0 on a complex channel), the phase-free form of the module docstring."""
        w = np.asarray(w, dtype=float)
        s = np.exp(self.logk + 0.5 * np.sum(np.log1p((w[:, None] / self.z) ** 2) - np.log1p((w[:, None] / self.p) ** 2), axis=1))
        x = w[:, None] / self.c if self.real else np.zeros((w.size, 0))
        g = np.sum(self.a * x / (1 + x * x), axis=1) if self.real else np.zeros(w.size)
        return s, g

    def state_space(self) -> tuple:
        """Return ((A, B, C, D) of S, of R = H / S, of Gamma), each SISO."""
        S = sections_ss(self.logk, self.z, self.p)
        Sinv = sections_ss(-self.logk, self.p, self.z)
        if not self.real or not np.any(self.a):
            return S, Sinv, (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.zeros((1, 1)))
        wr = float(np.exp(np.mean(np.log(self.c))))          # realised in s / wr: polynomials of O(1) coefficients
        D, N, Q = g_polynomials(self.a, self.c / wr)
        parts = []
        for num in (D, N):
            A, B, C, Dd = tf2ss(num, Q)
            parts.append((wr * A, wr * B, C, Dd))
        return S, _series(parts[0], Sinv), parts[1]


class _Problem:
    """sigma_max of Young's N over the grid and its gradient in the channels' parameters (module docstring)."""

    def __init__(self, M, w, beta, real, order, bumps):
        self.M, self.w, self.real, self.order, self.bumps = M / beta, w, real, order, bumps
        self.nw = real.size
        self.slices, o = [], 0
        for i in range(self.nw):
            n = 1 + 2 * order + (2 * bumps if real[i] else 0)
            self.slices.append(slice(o, o + n))
            o += n
        self.nx = o

    def channel(self, x, i) -> ChannelScaling:
        v = x[self.slices[i]]
        n, m = self.order, self.bumps
        z, p = np.exp(v[1:1 + n]), np.exp(v[1 + n:1 + 2 * n])
        if self.real[i]:
            return ChannelScaling(float(v[0]), z, p, True, v[1 + 2 * n:1 + 2 * n + m].copy(), np.exp(v[1 + 2 * n + m:]))
        return ChannelScaling(float(v[0]), z, p, False)

    def norms(self, x, grad: bool = False):
        nf, k = self.w.size, self.M.shape[1]
        s, h, gh = np.ones((nf, k)), np.ones((nf, k)), np.zeros((nf, k))
        for i in range(self.nw):
            si, gi = self.channel(x, i).magnitudes(self.w)
            s[:, i], h[:, i] = si, 1.0 / np.sqrt(1.0 + gi * gi)
            gh[:, i] = gi * h[:, i]
        A = s[:, :, None] * self.M / s[:, None, :] * h[:, None, :]
        N = A.copy()
        N[:, np.arange(k), np.arange(k)] -= 1j * gh
        if not grad:
            return np.linalg.norm(N, 2, axis=(1, 2))
        U, sv, Vh = np.linalg.svd(N)
        u, v = U[:, :, 0], Vh[:, 0, :].conj()
        Av, uA = np.einsum("nij,nj->ni", A, v), np.einsum("ni,nij->nj", u.conj(), A)
        c_logs = np.real(u.conj() * Av - uA * v)                  # d sigma / d log s_i
        # d sigma / d g_i: the column factor h/s -> d h = -g h^3 dg; the diagonal -j g h -> -j h^3 dg
        c_g = np.real(uA * v * (-gh * h * h) / h + u.conj() * v * (-1j) * h ** 3)
        J = np.zeros((nf, self.nx))
        w = self.w[:, None]
        n, m = self.order, self.bumps
        for i in range(self.nw):
            ch, sl = self.channel(x, i), self.slices[i]
            cols = [c_logs[:, i:i + 1]]
            if n:
                xz, xp = (w / ch.z) ** 2, (w / ch.p) ** 2
                cols += [c_logs[:, i:i + 1] * (-xz / (1 + xz)), c_logs[:, i:i + 1] * (xp / (1 + xp))]
            if ch.real:
                xc = w / ch.c
                cols += [c_g[:, i:i + 1] * (xc / (1 + xc * xc)),                                   # d / d a_k
                         c_g[:, i:i + 1] * (-ch.a * xc * (1 - xc * xc) / (1 + xc * xc) ** 2)]      # d / d log c_k
            J[:, sl] = np.hstack(cols)
        return sv[:, 0], J


def _start(prob: _Problem, w, beta, d, g, fit_magnitude) -> np.ndarray:
    """Return the start: each S fitted to sqrt(d); each g(w) fitted to the clipped optimal g near the peak (linear in a)."""
    x = np.zeros(prob.nx)
    peak = float(beta.max())
    weight = np.sqrt(np.exp(8.0 * (beta / peak - 1.0)))       # where the bound is near its peak the shape matters
    m = prob.bumps
    lw = np.log(w)
    cands = [np.exp(np.linspace(lw.min(), lw.max(), m + 2)[1:-1] + sh) for sh in np.linspace(-1.5, 1.5, 7)]
    cands += [np.full(m, wi) * np.exp(np.linspace(-0.1, 0.1, m)) for wi in w[np.argsort(-beta)[:5]]]
    for i in range(prob.nw):
        sl = prob.slices[i]
        logk, z, p = fit_magnitude(w, np.sqrt(np.clip(d[:, i], 1e-12, 1e12)), prob.order)
        v = [[logk], np.log(z), np.log(p)]
        if prob.real[i]:
            target = np.clip(g[:, i] / (d[:, i] * peak), -10.0, 10.0)
            best = None
            for c in cands:
                X = (w[:, None] / c) / (1 + (w[:, None] / c) ** 2)
                a = np.linalg.lstsq(weight[:, None] * X, weight * target, rcond=None)[0]
                a = np.clip(a, -A_MAX, A_MAX)
                cost = float(np.sum((weight * (X @ a - target)) ** 2))
                if best is None or cost < best[0]:
                    best = (cost, a, np.log(c))
            v += [best[1], best[2]]
        x[sl] = np.concatenate(v)
    return x


def optimise_scalings(M: np.ndarray, w: np.ndarray, beta: np.ndarray, d: np.ndarray, g: np.ndarray,
                      real: np.ndarray, order: int, fit_magnitude, *, extra: tuple = (), start=None,
                      bumps: int = G_BUMPS, max_iter: int = 300) -> tuple:
    """Return (channels, peak): the scalings of the uncertainty channels and the peak of sigma_max(N) over the frequencies.

    Parameters
    ----------
    M : (n, k, k) complex
        The closed loop per frequency; channels ``real.size``.. (the performance block) are not scaled.
    w : (n,) rad/s
    beta, d, g : the per-frequency optimum of ``dg_bound`` (``dk.dg_scalings``): the start, and beta.max() the level.
    real : (nw,) bool
    order : int
        Order of each S.
    fit_magnitude : callable
        ``(w, mag, order) -> (logk, z, p)`` for the start.
    extra : (w_extra, M_extra), optional
        More frequencies the peak is taken over (the start uses ``w`` alone). The K step's norm is
        over all frequencies: without points below and above the D-G grid the optimised scalings
        are free to let the previous controller's scaled norm rise there.
    start : tuple of ChannelScaling, optional
        Another start (the previous iteration's scalings); the better of the two optima is returned.
    """
    peak = float(beta.max())
    nw = real.size
    wd = w
    if extra:
        M, w = np.concatenate([M, extra[1]]), np.concatenate([w, extra[0]])
    prob = _Problem(M, w, peak, real, order, bumps)
    lo, hi = math.log(wd.min() / 10), math.log(wd.max() * 10)
    bounds = []
    for i in range(nw):
        bounds += [(-60.0, 60.0)] + [(lo, hi)] * (2 * order) + ([(-A_MAX, A_MAX)] * bumps
                                                                + [(math.log(wd.min()), math.log(wd.max()))] * bumps
                                                                if real[i] else [])
    starts = [_start(prob, wd, beta, d, g, fit_magnitude)]
    if start is not None and len(start) == nw and all(ch.z.size == order and ch.a.size == (bumps if ch.real else 0)
                                                       for ch in start):
        starts.append(np.concatenate([np.concatenate([[ch.logk], np.log(ch.z), np.log(ch.p)]
                                                     + ([ch.a, np.log(ch.c)] if ch.real else [])) for ch in start]))
    best_x, best = None, math.inf
    for x0 in starts:
        x0 = np.clip(x0, [b[0] for b in bounds], [b[1] for b in bounds])
        s0 = prob.norms(x0)
        z0 = np.concatenate([x0, [float(s0.max())]])
        cons = {"type": "ineq", "fun": lambda z: z[-1] - prob.norms(z[:-1]),
                "jac": lambda z: np.hstack([-prob.norms(z[:-1], True)[1], np.ones((w.size, 1))])}
        e_last = np.eye(z0.size)[-1]
        with np.errstate(all="ignore"):
            res = minimize(lambda z: z[-1], z0, jac=lambda z: e_last, method="SLSQP",
                           bounds=bounds + [(0.0, None)], constraints=[cons], options={"maxiter": max_iter, "ftol": 1e-7})
        for x in (res.x[:-1], x0):                            # SLSQP's last iterate can be infeasible: keep the better
            if np.all(np.isfinite(x)):
                pk = float(prob.norms(x).max())
                if pk < best:
                    best_x, best = x, pk
    return tuple(prob.channel(best_x, i) for i in range(nw)), best


__all__ = ["ChannelScaling", "G_BUMPS", "g_polynomials", "optimise_scalings", "sections_ss"]
