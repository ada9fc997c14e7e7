"""Continuous-time MIMO models in complex modal (pole-residue, rank-one) form.

A model of order n = 2 * (number of pairs) + (number of real poles) is

    G(s) = D + sum_i [ c_i b_i^T / (s - lam_i) + conj(c_i) conj(b_i)^T / (s - conj(lam_i)) ]
             + sum_j c_j b_j^T / (s - lam_j)                                (lam_j real)

with c_i in C^p, b_i in C^m. Frequencies are normalized: ``s_norm = s / w0`` with
``w0`` [rad/s] stored on the model, so poles and residues are O(1) numbers. This is
a state-space model (the real block-diagonal realization is :meth:`ModalModel.to_ss`),
so the order is preserved; it is the parameterization of the nonlinear refinement.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ModalModel:
    """A p x m continuous model in normalized modal form (see the module docstring).

    ``lam``: (npair,) complex poles with Im > 0 (normalized by ``w0``); ``c``: (p, npair)
    complex; ``b``: (npair, m) complex; ``lam_r``: (nreal,) real poles; ``c_r``: (p, nreal);
    ``b_r``: (nreal, m); ``D``: (p, m); ``w0``: frequency scale [rad/s].
    """

    lam: np.ndarray
    c: np.ndarray
    b: np.ndarray
    lam_r: np.ndarray
    c_r: np.ndarray
    b_r: np.ndarray
    D: np.ndarray
    w0: float

    @property
    def order(self) -> int:
        """Number of states."""
        return 2 * self.lam.size + self.lam_r.size

    def poles(self) -> np.ndarray:
        """Return all poles [rad/s] (pairs with positive imaginary part first, then real)."""
        return np.concatenate([self.lam, np.conj(self.lam), self.lam_r.astype(complex)]) * self.w0

    def frf(self, s_norm: np.ndarray) -> np.ndarray:
        """Return the (K, p, m) response at normalized Laplace points ``s_norm`` (K,)."""
        s = np.asarray(s_norm, dtype=complex)[:, None]
        p, m = self.D.shape
        G = np.broadcast_to(self.D.astype(complex).ravel(), (s.shape[0], p * m)).copy()
        if self.lam.size:
            # Residue matrices c_i b_i^T as rows (npair, p m): one matrix product per sum.
            T = (self.c.T[:, :, None] * self.b[:, None, :]).reshape(self.lam.size, p * m)
            G += (1.0 / (s - self.lam[None, :])) @ T
            G += (1.0 / (s - np.conj(self.lam)[None, :])) @ np.conj(T)
        if self.lam_r.size:
            Tr = (self.c_r.T[:, :, None] * self.b_r[:, None, :]).reshape(self.lam_r.size, p * m)
            G += (1.0 / (s - self.lam_r[None, :])) @ Tr
        return G.reshape(s.shape[0], p, m)

    def to_ss(self):
        """Return (A, B, C, D) of the real block-diagonal realization in rad/s.

        Pair i gives the block [[sigma, omega], [-omega, sigma]] (lam = sigma + j omega),
        C columns [Re c, Im c] and B rows [2 Re b, -2 Im b]; real poles give 1x1 blocks.
        """
        n, p, m = self.order, self.D.shape[0], self.D.shape[1]
        A = np.zeros((n, n))
        B = np.zeros((n, m))
        C = np.zeros((p, n))
        w0 = self.w0
        for i, lam in enumerate(self.lam):
            k = 2 * i
            A[k:k + 2, k:k + 2] = w0 * np.array([[lam.real, lam.imag], [-lam.imag, lam.real]])
            C[:, k] = self.c[:, i].real
            C[:, k + 1] = self.c[:, i].imag
            B[k] = 2 * w0 * self.b[i].real
            B[k + 1] = -2 * w0 * self.b[i].imag
        k0 = 2 * self.lam.size
        for j, lam in enumerate(self.lam_r):
            A[k0 + j, k0 + j] = w0 * lam
            C[:, k0 + j] = self.c_r[:, j]
            B[k0 + j] = w0 * self.b_r[j]
        return A, B, C, self.D.copy()

    def normalized(self) -> "ModalModel":
        """Return the same model with each b_i scaled so its largest entry is real positive and
        |c_i| = |b_i| (a unique representative of the rank-one factor pair)."""
        c, b = self.c.copy(), self.b.copy()
        for i in range(self.lam.size):
            j = int(np.argmax(np.abs(b[i])))
            if abs(b[i, j]) == 0:
                continue
            beta = b[i, j] / abs(b[i, j])
            scale = np.sqrt(np.linalg.norm(c[:, i]) / max(np.linalg.norm(b[i]), 1e-300))
            if scale == 0:
                scale = 1.0
            b[i] = b[i] / beta * scale
            c[:, i] = c[:, i] * beta / scale
        c_r, b_r = self.c_r.copy(), self.b_r.copy()
        for i in range(self.lam_r.size):
            j = int(np.argmax(np.abs(b_r[i])))
            if b_r[i, j] == 0:
                continue
            sgn = np.sign(b_r[i, j])
            scale = np.sqrt(np.linalg.norm(c_r[:, i]) / max(np.linalg.norm(b_r[i]), 1e-300)) or 1.0
            b_r[i] = b_r[i] * sgn * scale
            c_r[:, i] = c_r[:, i] * sgn / scale
        return ModalModel(self.lam.copy(), c, b, self.lam_r.copy(), c_r, b_r, self.D.copy(), self.w0)


def modal_from_ac(A: np.ndarray, C: np.ndarray, w0: float, *, imag_tol: float = 1e-9):
    """Return (lam, c, lam_r, c_r) of a normalized continuous pair (A, C) in modal coordinates.

    ``A`` is already in normalized units (s / w0). Complex eigenvalues with Im > 0 represent
    their pairs (their eigenvectors scale C); eigenvalues with |Im| <= imag_tol * (1 + |lam|)
    are taken as real.
    """
    ev, V = np.linalg.eig(A)
    cv = C @ V
    is_real = np.abs(ev.imag) <= imag_tol * (1.0 + np.abs(ev))
    upper = (~is_real) & (ev.imag > 0)
    lower = (~is_real) & (ev.imag < 0)
    if upper.sum() != lower.sum():
        # Numerically unpaired: treat the unmatched ones as real.
        is_real = np.abs(ev.imag) <= 1e-6 * (1.0 + np.abs(ev))
        upper = (~is_real) & (ev.imag > 0)
    lam = ev[upper]
    c = cv[:, upper]
    lam_r = ev[is_real].real
    # A real eigenvalue's eigenvector may come out complex-scaled: rotate it real.
    c_r = cv[:, is_real]
    if c_r.size:
        ph = np.exp(-1j * np.angle(c_r[np.argmax(np.abs(c_r), axis=0), np.arange(c_r.shape[1])]))
        c_r = (c_r * ph[None, :]).real
    else:
        c_r = np.zeros((C.shape[0], 0))
    order = np.argsort(np.abs(lam))
    order_r = np.argsort(np.abs(lam_r))
    return lam[order], c[:, order], lam_r[order_r], c_r[:, order_r]


def solve_b_d(lam, c, lam_r, c_r, s_norm, G, W, w0, *, feedthrough=True) -> ModalModel:
    """Return the ModalModel with poles and C fixed and (b, D) by weighted linear least squares.

    Minimizes sum_k,a,j W[k,a,j]^2 |G_model[k,a,j] - G[k,a,j]|^2; the problem separates per
    input column j. ``feedthrough=False`` fixes D = 0.
    """
    K, p, m = G.shape
    npair, nreal = lam.size, lam_r.size
    s = s_norm[:, None]
    h = 1.0 / (s - lam[None, :]) if npair else np.zeros((K, 0), complex)
    hb = 1.0 / (s - np.conj(lam)[None, :]) if npair else np.zeros((K, 0), complex)
    hr = 1.0 / (s - lam_r[None, :]) if nreal else np.zeros((K, 0), complex)
    # Regressors for output a: Re b_i -> c_a h + conj(c_a) hb; Im b_i -> j (c_a h - conj(c_a) hb).
    cols_re = c[None, :, :] * h[:, None, :] + np.conj(c)[None, :, :] * hb[:, None, :]     # (K, p, npair)
    cols_im = 1j * (c[None, :, :] * h[:, None, :] - np.conj(c)[None, :, :] * hb[:, None, :])
    cols_r = c_r[None, :, :] * hr[:, None, :]                                              # (K, p, nreal)
    blocks = [cols_re, cols_im, cols_r]
    if feedthrough:
        blocks.append(np.broadcast_to(np.eye(p)[None, :, :], (K, p, p)).astype(complex))
    Phi = np.concatenate(blocks, axis=2)  # (K, p, nparam)
    nparam = Phi.shape[2]
    b = np.zeros((npair, m), complex)
    b_r = np.zeros((nreal, m))
    D = np.zeros((p, m))
    for j in range(m):
        w = W[:, :, j][:, :, None]
        X = (Phi * w).reshape(K * p, nparam)
        y = (G[:, :, j] * W[:, :, j]).reshape(K * p)
        Xr = np.concatenate([X.real, X.imag])
        yr = np.concatenate([y.real, y.imag])
        # Column scaling for conditioning.
        sc = np.linalg.norm(Xr, axis=0)
        sc[sc == 0] = 1.0
        theta = np.linalg.lstsq(Xr / sc, yr, rcond=None)[0] / sc
        b[:, j] = theta[:npair] + 1j * theta[npair:2 * npair]
        b_r[:, j] = theta[2 * npair:2 * npair + nreal]
        if feedthrough:
            D[:, j] = theta[2 * npair + nreal:]
    return ModalModel(lam, c, b, lam_r, c_r, b_r, D, w0)
