"""Frequency-domain subspace identification (McKelvey, Akcay & Ljung, IEEE TAC 41(7), 1996).

Continuous time through the bilinear map. With a frequency scale ``w0`` [rad/s] and
``s_norm = j w / w0``, each measured point is mapped to the unit circle,

    z_k = (1 + s_k) / (1 - s_k)          (|z_k| = 1; s = (z - 1)/(z + 1) in units of w0),

where the rational G(s) becomes the discrete G_d(z) = G(s(z)) of the same order. The steps
(the paper's Algorithm 1 for arbitrary frequency points, with real and imaginary parts
stacked so that the realization comes out real):

1. Data matrices with q block rows: ``Y`` (q p x K m) with block column k
   [G_k; z_k G_k; ...; z_k^(q-1) G_k] and ``U`` (q m x K m) with [I; z_k I; ...; z_k^(q-1) I],
   so that Y = O_q X + Gamma_q U (O_q the extended observability matrix of (A_d, C_d)).
   Optional per-input-column weights scale matching columns of Y and U alike.
2. Real stacking: Y_r = [Re Y, Im Y], U_r = [Re U, Im U].
3. QR (an LQ factorization) of [U_r; Y_r] = L Q^T; L_22 spans Y_r projected onto the
   orthogonal complement of the row space of U_r.
4. SVD of M^-1 L_22 = U_s S V^T, with M M^T the covariance of the noise in the rows of Y_r
   (block Toeplitz; from the weights W = 1/sigma, uniform if none): the singular values S
   (printed, plotted) reveal the order n; O_q is estimated by the first n columns of M U_s.
5. C_d = first block row of O_q; A_d from the shift invariance O_up A_d = O_down
   (least squares).
6. Back to continuous time: A = (A_d - I)(A_d + I)^-1, C = C_d (A_d + I)^-1 (units of w0;
   a scalar factor of C is a state scaling and is dropped).
7. Modal coordinates; any unstable pole is reflected into the left half plane
   (sigma -> -sigma) and reported.
8. B and D by weighted linear least squares on the data, in continuous time
   (equivalent to the discrete step since G_d(z_k) = G(s_k) exactly).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nanoscan.ident.modal import ModalModel, modal_from_ac, solve_b_d


@dataclass
class SubspaceFit:
    """Result of :func:`subspace_fit`: the modal model, singular values and notes."""

    model: ModalModel
    singular_values: np.ndarray
    order: int
    block_rows: int
    w0: float
    reflected: int = 0
    order_errors: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)


def default_block_rows(order: int) -> int:
    """Return the number of block rows q used for ``order`` states: q = n + max(5, n // 2)."""
    return order + max(5, order // 2)


def min_points(block_rows: int, m: int = 2, p: int = 2) -> int:
    """Return the fewest frequency points the QR step needs: 2 K m >= q (m + p)."""
    return int(np.ceil(block_rows * (m + p) / (2 * m)))


def noise_weight(z, wcol, sig2, q, p):
    """Return the lower Cholesky factor M of the noise covariance of the rows of [Re Y, Im Y].

    The noise e_kj on column j of G_k (covariance diag(sig2[k, :, j])) enters column (k, j) of Y
    as W_q(z_k) (x) e_kj, W_q(z) = [1, z, ..., z^(q-1)]^T; summed over the real-stacked columns
    (scaled by wcol) its covariance is K = sum_kj wcol_kj^2 Re[W_q W_q^H (x) diag(sig2_kj)],
    block Toeplitz since |z_k| = 1: K[(i, a), (i', a)] = sum_k Re(z_k^(i - i')) s_ka.
    """
    s_ka = np.einsum("kj,kaj->ka", wcol**2, sig2)                 # (K, p)
    d = np.arange(-(q - 1), q)
    c = np.real(z[None, :] ** d[:, None]) @ s_ka                  # (2q - 1, p)
    i = np.arange(q)
    Kc = np.zeros((q, p, q, p))
    lag = i[:, None] - i[None, :] + q - 1                         # (q, q)
    for a in range(p):
        Kc[:, a, :, a] = c[lag, a]
    Kc = Kc.reshape(q * p, q * p)
    return np.linalg.cholesky(Kc / np.max(np.diag(Kc)))


def _lq_singular(z, G, wcol, q, sig2=None):
    """Return (basis, sv): the weighted left singular basis M U_s of L22 and its singular values.

    Steps 1-4. The SVD is taken of M^-1 L22 with M M^T the noise covariance of the rows
    (:func:`noise_weight`, McKelvey et al.'s weighting that makes the estimate consistent
    under frequency-dependent noise); the observability basis is M U_s. Falls back to M = I
    when the covariance is not positive definite (too few distinct points).
    """
    K, p, m = G.shape
    # Powers z^0..z^(q-1): (q, K)
    zp = z[None, :] ** np.arange(q)[:, None]
    # Y block (i, a) x (k, j): z_k^i G_k[a, j] * w[k, j]
    Y = zp[:, None, :, None] * G.transpose(1, 0, 2)[None, :, :, :] * wcol[None, None, :, :]
    Y = Y.reshape(q * p, K * m)
    eye = np.eye(m)
    Uc = zp[:, None, :, None] * eye[None, :, None, :] * wcol[None, None, :, :]
    Uc = Uc.reshape(q * m, K * m)
    H = np.concatenate([np.concatenate([Uc.real, Uc.imag], axis=1),
                        np.concatenate([Y.real, Y.imag], axis=1)], axis=0)
    R = np.linalg.qr(H.T, mode="r")
    L = R.T
    L22 = L[q * m:, q * m:]
    if sig2 is None:
        sig2 = np.ones(G.shape)
    try:
        M = noise_weight(z, wcol, sig2, q, p)
    except np.linalg.LinAlgError:
        M = np.eye(q * p)
    Us, sv, _ = np.linalg.svd(np.linalg.solve(M, L22))
    return M @ Us, sv


def _sig2(W):
    """Return the noise variances 1/W^2 implied by the least-squares weights (zeros floored)."""
    W = np.maximum(W, 1e-12 * np.max(W))
    return 1.0 / W**2


def _realize(Us, n, p):
    Ob = Us[:, :n]
    Cd = Ob[:p]
    Ad = np.linalg.lstsq(Ob[:-p], Ob[p:], rcond=None)[0]
    I = np.eye(n)
    Mi = np.linalg.inv(Ad + I)
    A = (Ad - I) @ Mi
    C = Cd @ Mi
    return A, C


def _model_from_ac(A, C, s, G, W, w0):
    lam, c, lam_r, c_r = modal_from_ac(A, C, w0)
    nref = int(np.sum(lam.real > 0) + np.sum(lam_r > 0))
    lam = np.where(lam.real > 0, -np.conj(lam), lam)
    lam_r = -np.abs(lam_r)
    return solve_b_d(lam, c, lam_r, c_r, s, G, W, w0), nref


def order_threshold(sv: np.ndarray) -> float:
    """Return the singular-value threshold of the "auto" rule: max(3 floor, 1e-8 sigma_1).

    floor = median of the second quarter of the singular values (indices len/4 .. len/2):
    past the signal, before the tail that falls off when the frequency points cover only an
    arc of the unit circle (a narrow band makes the powers z^i nearly collinear).
    """
    sv = np.asarray(sv, dtype=float)
    lo, hi = sv.size // 4, max(sv.size // 2, sv.size // 4 + 1)
    # 1e-8: the round-off level of the noise-weighted SVD (cond(M) eps) on noise-free data.
    return max(3.0 * float(np.median(sv[lo:hi])), 1e-8 * float(sv[0]))


def signal_order(sv: np.ndarray, max_order: int) -> int:
    """Return the number of singular values above the noise floor (the "auto" order rule).

    The order is the smallest n with sigma_(n+1) below :func:`order_threshold`, capped at
    ``max_order``. On noise-free data of a rational system the floor is round-off and n is
    its exact order.
    """
    sv = np.asarray(sv, dtype=float)
    thr = order_threshold(sv)
    below = np.nonzero(sv < thr)[0]
    n = int(below[0]) if below.size else sv.size
    return int(min(max(n, 1), max_order))


def weighted_error(model: ModalModel, s, G, W) -> float:
    """Return the weighted relative error ||W (G_model - G)|| / ||W G||."""
    E = (model.frf(s) - G) * W
    return float(np.linalg.norm(E) / np.linalg.norm(G * W))


@dataclass
class SubspaceBasis:
    """Steps 1-4 done once: the weighted observability basis and singular values at one (q, w0).

    ``s`` are the normalized Laplace points j w / w0, ``basis`` the columns M U_s, ``sv`` the
    singular values; any order n < q is realized from it by :func:`fit_from_basis`.
    """

    s: np.ndarray
    basis: np.ndarray
    singular_values: np.ndarray
    block_rows: int
    w0: float


def subspace_basis(omega, G, *, W=None, w0=None, block_rows: int) -> SubspaceBasis:
    """Return the :class:`SubspaceBasis` of the FRF ``G`` (K, p, m) at ``omega`` [rad/s] (one QR, one SVD)."""
    omega = np.asarray(omega, dtype=float)
    G = np.asarray(G, dtype=complex)
    W = np.ones(G.shape) if W is None else np.asarray(W, dtype=float)
    if w0 is None:
        w0 = float(np.mean(omega))
    s = 1j * omega / w0
    z = (1 + s) / (1 - s)
    # Column weights for the subspace step: the rms over outputs of the LS weights.
    wcol = np.sqrt(np.mean(W**2, axis=1))
    wcol = wcol / np.max(wcol)
    Us, sv = _lq_singular(z, G, wcol, block_rows, _sig2(W))
    return SubspaceBasis(s, Us, sv, int(block_rows), float(w0))


def fit_from_basis(basis: SubspaceBasis, n: int, G, W, *, error_weight=None) -> SubspaceFit:
    """Return the :class:`SubspaceFit` of order ``n`` from ``basis`` (steps 5-8).

    ``order_errors`` holds {n: :func:`weighted_error`} with ``error_weight`` (default 1).
    """
    G = np.asarray(G, dtype=complex)
    A, C = _realize(basis.basis, n, G.shape[1])
    mdl, nref = _model_from_ac(A, C, basis.s, G, W, basis.w0)
    ew = np.ones(G.shape) if error_weight is None else error_weight
    fit = SubspaceFit(mdl, basis.singular_values, n, basis.block_rows, basis.w0, nref,
                      {n: weighted_error(mdl, basis.s, G, ew)})
    if nref:
        fit.warnings.append(f"subspace fit: {nref} unstable pole(s) reflected into the left half plane")
    return fit


def subspace_fits(omega, G, orders, *, W=None, w0=None, block_rows):
    """Return {n: SubspaceFit} for several orders from one QR and SVD (same q and w0)."""
    W = np.ones(np.shape(G)) if W is None else np.asarray(W, dtype=float)
    basis = subspace_basis(omega, G, W=W, w0=w0, block_rows=block_rows)
    return {n: fit_from_basis(basis, n, G, W) for n in orders}


def subspace_fit(omega, G, *, order, W=None, w0=None, block_rows=None, max_order=None):
    """Return a :class:`SubspaceFit` of the p x m FRF ``G`` (K, p, m) at ``omega`` [rad/s].

    Parameters
    ----------
    omega : ndarray, shape (K,)
        Angular frequencies [rad/s].
    G : ndarray, shape (K, p, m)
        The response [V/V].
    order : int or "auto"
        Number of states, or :func:`signal_order` of the singular values (at most ``max_order``).
    W : ndarray, shape (K, p, m), optional
        Least-squares weights [-] (default 1).
    w0 : float, optional
        Bilinear frequency scale [rad/s] (default: the mean of ``omega``, which spreads a
        linear grid over the unit circle).
    block_rows : int, optional
        Block rows q (default :func:`default_block_rows`; for "auto", max_order + 1).
    max_order : int, optional
        Largest order of "auto" (default 32).

    Returns
    -------
    SubspaceFit
        The modal model (unstable poles reflected, counted in ``reflected``), the singular
        values, the order, q, w0 and notes.
    """
    G = np.asarray(G, dtype=complex)
    W = np.ones(G.shape) if W is None else np.asarray(W, dtype=float)
    if order == "auto":
        max_order = 32 if max_order is None else max_order
        basis = subspace_basis(omega, G, W=W, w0=w0, block_rows=block_rows or (max_order + 1))
        return fit_from_basis(basis, signal_order(basis.singular_values, max_order), G, W)
    n = int(order)
    basis = subspace_basis(omega, G, W=W, w0=w0, block_rows=block_rows or default_block_rows(n))
    return fit_from_basis(basis, n, G, W, error_weight=W)
