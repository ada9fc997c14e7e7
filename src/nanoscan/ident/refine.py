"""Weighted nonlinear least-squares refinement of a modal model (Levenberg-Marquardt).

Minimizes sum_k,a,j W[k,a,j]^2 |G_model(s_k)[a,j] - G[k,a,j]|^2 over all poles, the
rank-one residue factors c_i, b_i and D of a :class:`~nanoscan.ident.modal.ModalModel`,
with the analytic Jacobian, by a Levenberg-Marquardt loop on the scaled normal equations (scipy's MINPACK
``least_squares(method="lm")`` reaches the same minimum but was ~5x slower per iteration on
16 000 x 80 Jacobians, because its QR is unblocked; a LAPACK QR was slower still here). The
rank-one factorization c_i b_i^T is defined up to a complex scale; it is fixed by holding
the largest entry of each b_i real and constant, so the Jacobian has full rank.
With W = 1/sigma (sigma the standard deviation of the FRF estimate, from the coherence)
this is the maximum-likelihood fit for Gaussian FRF errors.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nanoscan.ident.modal import ModalModel


@dataclass
class RefineResult:
    """Refined model, cost before/after, iterations and a status message."""

    model: ModalModel
    cost_initial: float
    cost_final: float
    nfev: int
    message: str
    reflected: int


class _Packer:
    """Map a ModalModel to and from the free-parameter vector."""

    def __init__(self, model: ModalModel, feedthrough: bool):
        self.ref = model.normalized()
        self.np_, self.nr = self.ref.lam.size, self.ref.lam_r.size
        self.p, self.m = self.ref.D.shape
        self.fix = np.array([int(np.argmax(np.abs(self.ref.b[i]))) for i in range(self.np_)], dtype=int)
        self.fix_r = np.array([int(np.argmax(np.abs(self.ref.b_r[i]))) for i in range(self.nr)], dtype=int)
        self.free = np.ones((self.np_, self.m), bool)
        self.free[np.arange(self.np_), self.fix] = False
        self.free_r = np.ones((self.nr, self.m), bool)
        self.free_r[np.arange(self.nr), self.fix_r] = False
        self.feedthrough = feedthrough

    def pack(self, md: ModalModel) -> np.ndarray:
        parts = [md.lam.real, md.lam.imag, md.c.real.ravel(), md.c.imag.ravel(),
                 md.b.real[self.free], md.b.imag[self.free],
                 md.lam_r, md.c_r.ravel(), md.b_r[self.free_r]]
        if self.feedthrough:
            parts.append(md.D.ravel())
        return np.concatenate(parts)

    def unpack(self, x: np.ndarray) -> ModalModel:
        npr, nr, p, m = self.np_, self.nr, self.p, self.m
        i = 0

        def take(k):
            nonlocal i
            out = x[i:i + k]
            i += k
            return out

        lam = take(npr) + 1j * take(npr)
        c = (take(p * npr) + 1j * take(p * npr)).reshape(p, npr) if npr else np.zeros((p, 0), complex)
        nfree = int(self.free.sum())
        b = self.ref.b.copy()
        bre, bim = take(nfree), take(nfree)
        b[self.free] = bre + 1j * bim
        lam_r = take(nr).copy()
        c_r = take(p * nr).reshape(p, nr) if nr else np.zeros((p, 0))
        b_r = self.ref.b_r.copy()
        b_r[self.free_r] = take(int(self.free_r.sum()))
        D = take(p * m).reshape(p, m) if self.feedthrough else np.zeros((p, m))
        return ModalModel(lam, c, b, lam_r, c_r, b_r, D, self.ref.w0)

    def nparams(self) -> int:
        """Number of free parameters."""
        P = 2 * self.np_ + 2 * self.p * self.np_ + 2 * int(self.free.sum())
        P += self.nr + self.p * self.nr + int(self.free_r.sum())
        return P + (self.p * self.m if self.feedthrough else 0)

    def _channel_cols(self, a: int, j: int) -> np.ndarray:
        """Return the indices (into the parameter vector) of the parameters that channel (a, j) depends on.

        In the order of :meth:`channel_block`: pole real and imaginary parts, c[a] real and
        imaginary, the free b[:, j] real and imaginary, real poles, c_r[a], free b_r[:, j], D[a, j].
        """
        npr, nr, p, m = self.np_, self.nr, self.p, self.m
        ii, jj = np.nonzero(self.free)
        nf = ii.size
        fj = np.nonzero(jj == j)[0]
        col_b = 2 * npr + 2 * p * npr
        col_r = col_b + 2 * nf
        iir, jjr = np.nonzero(self.free_r)
        frj = np.nonzero(jjr == j)[0]
        col_br = col_r + nr + p * nr
        col_d = col_br + iir.size
        k = np.arange(npr)
        kr = np.arange(nr)
        parts = [k, npr + k, 2 * npr + a * npr + k, 2 * npr + (p + a) * npr + k, col_b + fj, col_b + nf + fj,
                 col_r + kr, col_r + nr + a * nr + kr, col_br + frj]
        if self.feedthrough:
            parts.append(np.array([col_d + a * m + j]))
        return np.concatenate(parts).astype(int)

    def channel_block(self, md: ModalModel, a: int, j: int, kern) -> np.ndarray:
        """Return dG[:, a, j]/dx over the parameters of :meth:`_channel_cols`: complex (Pc, K), unweighted.

        ``kern`` is :meth:`_kernels`: 1/(s - lam), 1/(s - conj(lam)), 1/(s - lam_r) and the
        squares of the first two, each (n, K) (one row per pole).
        """
        h, hb, hr, h2, hb2 = kern
        ii, jj = np.nonzero(self.free)
        i_b = ii[jj == j]
        iir, jjr = np.nonzero(self.free_r)
        i_br = iir[jjr == j]
        npr, nb, nr = h.shape[0], i_b.size, hr.shape[0]
        Z = np.empty((4 * npr + 2 * nb + 2 * nr + i_br.size + int(self.feedthrough), h.shape[1]), complex)
        # The rows are written in place (no temporaries joined by a copy): the same operations
        # on the same numbers as forming each block and concatenating them.
        rows = np.cumsum([0, npr, npr, npr, npr, nb, nb, nr, nr, i_br.size])
        part = [Z[rows[k]:rows[k + 1]] for k in range(9)]
        T = (md.c[a] * md.b[:, j])[:, None]               # residue of pair i in channel (a, j)
        self._sum_diff(T * h2, np.conj(T) * hb2, part[0], part[1])                  # d/dRe lam, d/dIm lam
        bj = md.b[:, j, None]
        self._sum_diff(bj * h, np.conj(bj) * hb, part[2], part[3])                  # d/dRe c[a, i], d/dIm c[a, i]
        ci = md.c[a, i_b, None]
        self._sum_diff(ci * h[i_b], np.conj(ci) * hb[i_b], part[4], part[5])       # d/dRe b[i, j], d/dIm b[i, j]
        np.multiply((md.c_r[a] * md.b_r[:, j])[:, None], hr**2, out=part[6])       # d/dlam_r
        np.multiply(md.b_r[:, j, None], hr, out=part[7])                           # d/dc_r[a, i]
        np.multiply(md.c_r[a, i_br, None], hr[i_br], out=part[8])                  # d/db_r[i, j] (free entries)
        if self.feedthrough:
            Z[-1] = 1.0
        return Z

    @staticmethod
    def _sum_diff(t1, t2, out_sum, out_diff) -> None:
        """Write t1 + t2 into ``out_sum`` and 1j (t1 - t2) into ``out_diff``."""
        np.add(t1, t2, out=out_sum)
        np.subtract(t1, t2, out=out_diff)
        out_diff *= 1j

    def _kernels(self, md: ModalModel, s: np.ndarray):
        h = 1.0 / (s[None, :] - md.lam[:, None])
        hb = 1.0 / (s[None, :] - np.conj(md.lam)[:, None])
        return h, hb, 1.0 / (s[None, :] - md.lam_r[:, None]), h**2, hb**2

    def jac(self, md: ModalModel, s: np.ndarray) -> np.ndarray:
        """Return dG/dx as a complex (K, p, m, P) array, in the order of :meth:`pack` (unweighted)."""
        kern = self._kernels(md, s)
        J = np.zeros((s.size, self.p, self.m, self.nparams()), complex)
        for a in range(self.p):
            for j in range(self.m):
                J[:, a, j, self._channel_cols(a, j)] = self.channel_block(md, a, j, kern).T
        return J

    def normal(self, md: ModalModel, s: np.ndarray, W: np.ndarray, E: np.ndarray):
        """Return (J^T J, J^T r) of the weighted real residual r = [Re E; Im E], E = W (G_model - G).

        Formed channel by channel: channel (a, j) depends only on the poles, c[a], b[:, j] and
        D[a, j] (about 60 % of the parameters), so its Jacobian block is dense and the full
        (2 K p m, P) Jacobian, a quarter to a half zeros, is never built (about 3x fewer flops
        in the Gram matrix than the dense product). A complex block Z (Pc, K) viewed as real
        (Pc, 2K) interleaves Re and Im, so Re(Z Z^H) is one real product without a copy.
        """
        kern = self._kernels(md, s)
        P = self.nparams()
        JtJ = np.zeros((P, P))
        g = np.zeros(P)
        unit = bool(np.all(W == 1.0))
        for a in range(self.p):
            for j in range(self.m):
                cols = self._channel_cols(a, j)
                Z = self.channel_block(md, a, j, kern)
                Zf = Z.view(np.float64)                          # (Pc, 2K): Re, Im interleaved
                # Z * W with W real: each of Re and Im times W (what the complex product
                # computes, with W's zero imaginary part); nothing to do for unit weights
                if not unit:
                    Zf *= np.repeat(W[:, a, j], 2)[None, :]
                JtJ[np.ix_(cols, cols)] += Zf @ Zf.T
                g[cols] += Zf @ np.ascontiguousarray(E[:, a, j]).view(np.float64)
        return JtJ, g


def _solve_damped(JtJ, g, damp):
    """Return the step solving (J^T J + diag(damp)) step = -g (column-scaled Cholesky)."""
    d = np.sqrt(np.diag(JtJ) + damp)
    d[d == 0] = 1.0
    M = JtJ / np.outer(d, d) + np.diag(damp / d**2)
    try:
        L = np.linalg.cholesky(M)
        y = np.linalg.solve(L, -g / d)
        return np.linalg.solve(L.T, y) / d
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(M, -g / d, rcond=None)[0] / d


def _lm(fun, normal, x0, *, max_iter, ftol, xtol):
    """Return (x, cost0, cost, nfev, message): Levenberg-Marquardt with Marquardt scaling.

    ``fun(x)`` returns the residual vector r, ``normal(x, r)`` the pair (J^T J, J^T r) at x.
    Each iteration forms the normal equations once, so trial steps with a larger damping
    cost only a small P x P solve and a function call.
    Damping update of Nielsen (1999); stops on a relative cost decrease below ``ftol`` on
    three accepted steps in a row, a relative step below ``xtol``, or ``max_iter``.
    """
    x = x0.copy()
    r = fun(x)
    cost = 0.5 * float(r @ r)
    cost0 = cost
    nfev = 1
    JtJ, g = normal(x, r)
    dscale = None
    mu, nu = None, 2.0
    small = 0
    message = f"max_iter={max_iter} reached"
    for _ in range(max_iter):
        cn2 = np.sqrt(np.diag(JtJ))              # the column norms of J
        dscale = np.where(cn2 == 0, 1.0, cn2) if dscale is None else np.maximum(dscale, cn2)
        if mu is None:
            mu = 1e-3 * float(np.max(np.diag(JtJ) / dscale**2))
        accepted = False
        while True:
            step = _solve_damped(JtJ, g, mu * dscale**2)
            pred = -(g @ step) - 0.5 * float(step @ (JtJ @ step))
            xn = x + step
            rn = fun(xn)
            nfev += 1
            cn = 0.5 * float(rn @ rn)
            rho = (cost - cn) / pred if pred > 0 else -1.0
            if rho > 0 and np.isfinite(cn):
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                accepted = True
                break
            mu *= nu
            nu *= 2.0
            if mu > 1e30 or nu > 1e30:
                break
        if not accepted:
            message = "no further decrease of the cost"
            break
        rel = (cost - cn) / max(cost, 1e-300)
        dx = np.linalg.norm(dscale * step) / max(np.linalg.norm(dscale * x), 1e-300)
        x, r, cost = xn, rn, cn
        if cost == 0.0:
            message = "exact fit"
            break
        small = small + 1 if rel < ftol else 0
        if small >= 3:
            message = f"relative cost decrease below ftol={ftol:g}"
            break
        if dx < xtol:
            message = f"relative step below xtol={xtol:g}"
            break
        JtJ, g = normal(x, r)
    return x, cost0, cost, nfev, message


def refine(model: ModalModel, s_norm, G, W=None, *, feedthrough=True, max_iter=40,
           ftol=1e-6, xtol=1e-10) -> RefineResult:
    """Return the :class:`RefineResult` of the weighted LM refinement of ``model``.

    Parameters
    ----------
    model : ModalModel
        The start (normalized modal form, frequency scale w0 [rad/s]).
    s_norm : ndarray, shape (K,)
        Normalized Laplace points j w / w0 [-] of the data.
    G : ndarray, shape (K, p, m)
        The measured response [V/V].
    W : ndarray, shape (K, p, m), optional
        Least-squares weights [-] (default 1).
    feedthrough : bool
        Refine D too (else D = 0).
    max_iter : int
        Largest number of LM iterations.
    ftol, xtol : float
        Stop on a relative cost decrease below ``ftol`` on three accepted steps in a row, or a
        relative step below ``xtol``.

    Returns
    -------
    RefineResult
        The refined model (never of higher cost than the start; unstable poles reflected and
        counted in ``reflected``), the cost 0.5 ||W (G_model - G)||^2 before and after, the
        number of function evaluations and the stop reason.
    """
    s = np.asarray(s_norm, dtype=complex)
    G = np.asarray(G, dtype=complex)
    W = np.ones(G.shape) if W is None else np.asarray(W, dtype=float)
    pk = _Packer(model, feedthrough)
    x0 = pk.pack(pk.ref)

    def fun(x):
        E = (pk.unpack(x).frf(s) - G) * W
        return np.concatenate([E.real.ravel(), E.imag.ravel()])

    def normal(x, r):
        n = r.size // 2
        return pk.normal(pk.unpack(x), s, W, (r[:n] + 1j * r[n:]).reshape(G.shape))

    if x0.size == 0:
        r0 = fun(x0)
        c0 = 0.5 * float(r0 @ r0)
        return RefineResult(pk.ref, c0, c0, 1, "nothing to refine", 0)
    x, cost0, cost1, nfev, message = _lm(fun, normal, x0, max_iter=max_iter, ftol=ftol, xtol=xtol)
    md = pk.unpack(x)
    if not cost1 <= cost0:  # never return a worse model than the start
        md, cost1 = pk.ref, cost0
    nref = int(np.sum(md.lam.real > 0) + np.sum(md.lam_r > 0))
    if nref:
        md = ModalModel(np.where(md.lam.real > 0, -np.conj(md.lam), md.lam), md.c, md.b,
                        -np.abs(md.lam_r), md.c_r, md.b_r, md.D, md.w0)
    return RefineResult(md, cost0, cost1, nfev, message, nref)
