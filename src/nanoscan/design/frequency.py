"""Frequency evaluation of LTI models for the design checks: FRFs, the analysis grid, the digital plant.

* ``FrfEvaluator`` / ``frf``: the frequency response of a (continuous or discrete) model,
  prepared once (eigendecomposition, or a Hessenberg form) for many evaluations.
* ``grid_hz``: the log grid every loop figure is computed on.
* ``digital_plant`` / ``DigitalPlant`` / ``loop_frf``: the plant as a digital controller sees it
  (ZOH equivalent times the computation delay z^-d), as a realization and as an FRF.

Verification (``nanoscan.design.verification``) builds on these; the old names stay importable
from there.
"""
from __future__ import annotations

import warnings

import control as ct
import numpy as np
import scipy.linalg as sla

from nanoscan.design.slycot_free import as_ss


#: A solve whose normwise backward error exceeds this is not backward stable at that point (a stable
#: one gives ~1e-16; the balanced Hessenberg solve of family seed 11's ZOH stage gives 0.64).
NORMWISE_OK = 1e-12
#: The modal form is checked against the solve path on this many log-spaced points at construction.
MODAL_PROBES = 24
MODAL_PROBE_RTOL = 1e-6
#: Above this many states the probe (dense LU, O(n^3) a point) is skipped: large models here are the
#: stages' own modal forms (block diagonal, exact eigenvectors), not ZOH equivalents.
MODAL_PROBE_MAX_STATES = 120


def _balance(A):
    """Return (A_balanced, scale) of scipy's diagonal balancing (no permutation).

    scipy 1.x casts its unused permutation vector with NaN entries for permute=False and warns
    ("invalid value encountered in cast"); the scaling itself is unaffected, so that warning is dropped.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="invalid value encountered in cast", category=RuntimeWarning)
        Ab, (sc, _) = sla.matrix_balance(A, permute=False, separate=True)
    return Ab, sc


class FrfEvaluator:
    """Frequency response of one LTI model, prepared once (eigendecomposition) for many evaluations.

    Modal evaluation, O(n) per frequency, when the eigenvectors are well conditioned (cond < 1e8)
    and the modal form agrees with the solve path on a probe grid (``_probe_modal``).
    Otherwise (defective or nearly defective A) a linear solve of (sI - A) X = B per frequency --
    batched dense LU for up to 24 states, above that a Hessenberg solve (O(n^2) per frequency) --
    with no orthogonal or modal transform of the original coordinates, so the LFT's low-frequency
    cancellations stay accurate. The solve is done twice, on the model as given and on its
    balanced form (a diagonal similarity in powers of 2, exact in floating point), and at each
    frequency the solution with the smaller componentwise (Oettli-Prager) backward error in the
    original coordinates is kept (a solve that is not normwise backward stable there is never
    kept over one that is). Neither is right everywhere (issue 11):

    * the notch design's generalized plant on family seed 28 y has entries of A from 0.9 to 4.5e18;
      the unbalanced LU was 60 % wrong on z1 <- u_h at its 4.3 kHz mode (backward error 0.99;
      balanced 7e-16 and exact to 1e-13), and the LFT sweep reported a false 20 % peak;
    * the ZOH equivalent of family seed 11's 38-state stage has entries of A down to 1.6e-44;
      balancing scales its states by up to 2e40 and the balanced Hessenberg solve put G_xy at
      -6.6e5 instead of -0.089 (the unbalanced one agrees with a dense LU and python-control).
    """

    def __init__(self, sys, *, allow_hessenberg: bool = True):
        if not isinstance(sys, ct.StateSpace):
            sys = as_ss(sys)
        self.A, self.B, self.C, self.D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (sys.A, sys.B, sys.C, sys.D))
        self.dt = float(sys.dt) if sys.dt else 0.0
        self.n = self.A.shape[0] if self.A.size else 0
        self.modal = None
        self.solvers = None
        self.allow_hessenberg = allow_hessenberg
        if self.n:
            lam, V = np.linalg.eig(self.A)
            self.modal_cond = float(np.linalg.cond(V))
            if self.modal_cond < 1e8:
                self.modal = (lam, self.C @ V, np.linalg.solve(V, self.B.astype(complex)))
                self._probe_modal(lam)
            else:
                self._prepare_solvers()

    def _probe_modal(self, lam):
        """Drop the modal form when it disagrees with the solve path on a probe grid (MODAL_PROBES points).

        A cond(V) under 1e8 does not make the modal sum right: on family seed 36's ZOH stage (30 states,
        clustered and repeated poles near z = 1, cond(V) 1.9e6) it gives Y = 20700 at 10 Hz where the
        exact value is 2.30; the rounding bound of the sum does not see it (the eigenvectors are wrong,
        not the sum).
        """
        if self.dt:
            f = np.geomspace(1e-4, 0.5, MODAL_PROBES) / self.dt
        else:
            mags = np.abs(lam[np.abs(lam) > 0]) if np.any(np.abs(lam) > 0) else np.array([1.0])
            f = np.geomspace(mags.min() / 10, mags.max() * 10, MODAL_PROBES) / (2 * np.pi)
        w = 2 * np.pi * f
        s = np.exp(1j * w * self.dt) if self.dt else 1j * w
        if self.n > MODAL_PROBE_MAX_STATES:
            return
        lamv, CV, VB = self.modal
        Rm = 1.0 / (s[:, None] - lamv[None, :])
        modal = np.einsum("fk,ik,kj->fij", Rm, CV, VB) + self.D[None]
        # The probe's reference: dense LU as given and balanced, the better per point (as ``_solve_chunk``).
        Ab, sc = _balance(self.A)
        dense = [(np.ones(self.n), self.A, self.B, None), (sc, Ab, self.B / sc[:, None], None)]
        exact = self.C[None] @ self._solve_chunk(s, dense) + self.D[None]
        # Error of each entry against that entry's largest value on the grid (a tiny value near a zero
        # may be off relatively without harm; seed 36's was off by 1e4 x the entry's peak).
        scale = np.maximum(np.max(np.abs(exact), axis=0, keepdims=True), 1e-300)
        if not np.all(np.isfinite(modal)) or np.max(np.abs(modal - exact) / scale) > MODAL_PROBE_RTOL:
            self.modal = None

    def _prepare_solvers(self):
        """The two solves of the non-modal path: (scale, A, B[, Hessenberg form]) as given and balanced."""
        Ab, sc = _balance(self.A)
        out = []
        for scale, A in ((np.ones(self.n), self.A), (sc, Ab)):
            B = self.B / scale[:, None]
            if self.n > 24 and self.allow_hessenberg:
                H, Q = sla.hessenberg(A, calc_q=True)
                out.append((scale, A, B, (H, Q)))
            else:
                out.append((scale, A, B, None))
        self.solvers = out

    def _solve(self, s):
        """Return X = (sI - A)^-1 B at the points ``s``, shape (len(s), n, nu), the better of the two solves."""
        n = self.n
        X = np.empty((s.size, n, self.B.shape[1]), dtype=complex)
        step = int(max(8, min(256, 4_000_000 // (n * n))))     # work arrays of at most ~64 MB
        for i0 in range(0, s.size, step):
            sl = slice(i0, i0 + step)
            X[sl] = self._solve_chunk(s[sl])
        return X

    def _solve_chunk(self, s, solvers=None):
        A0, B0, n = self.A, self.B, self.n
        M0 = s[:, None, None] * np.eye(n)[None] - A0[None]
        best, err = None, None
        for scale, A, B, hess in solvers or self.solvers:
            if hess is not None:
                H, Q = hess
                X = Q[None] @ _hessenberg_solve(H, Q.T @ B, s)
            else:
                M = s[:, None, None] * np.eye(n)[None] - A[None]
                X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (s.size,) + B.shape))
            X = X * scale[None, :, None]
            # Backward errors in the original coordinates, per point: normwise (a solve that is not
            # backward stable there is out), then componentwise (Oettli-Prager), the smaller wins.
            R = np.abs(M0 @ X - B0[None])
            e_norm = np.max(R, axis=(1, 2)) / (np.max(np.abs(M0), axis=(1, 2)) * np.max(np.abs(X), axis=(1, 2))
                                               + np.max(np.abs(B0)))
            den = np.abs(M0) @ np.abs(X) + np.abs(B0)[None]
            e_cw = np.max(R / np.maximum(den, 1e-300), axis=(1, 2))
            e = np.where(e_norm > NORMWISE_OK, 10.0 + e_norm, e_cw)
            e = np.where(np.all(np.isfinite(X), axis=(1, 2)), e, np.inf)
            if best is None:
                best, err = X, e
            else:
                take = e < err
                best[take], err[take] = X[take], e[take]
        return best

    def __call__(self, f_hz):
        """Return the response at ``f_hz`` [Hz]: shape (n, ny, nu)."""
        w = 2 * np.pi * np.atleast_1d(np.asarray(f_hz, dtype=float))
        s = np.exp(1j * w * self.dt) if self.dt else 1j * w
        D = self.D
        if self.n == 0:
            return np.broadcast_to(D.astype(complex), (w.size,) + D.shape).copy()
        if self.modal is not None:
            lam, CV, VB = self.modal
            R = 1.0 / (s[:, None] - lam[None, :])
            out = np.empty((w.size,) + D.shape, dtype=complex)
            for i in range(D.shape[0]):
                for j in range(D.shape[1]):
                    out[:, i, j] = R @ (CV[i] * VB[:, j]) + D[i, j]
            if np.all(np.isfinite(out)):
                return out
        if self.solvers is None:
            self._prepare_solvers()
        return self.C[None] @ self._solve(s) + D[None]


def _hessenberg_solve(H, b, s):
    """Return X[f] = (s_f I - H)^-1 b for an upper Hessenberg H, vectorized over the points s (O(n^2) each).

    Gaussian elimination of the single subdiagonal with partial pivoting between rows k and k+1
    (chosen per frequency), then back substitution.
    """
    n = H.shape[0]
    F = s.size
    M = np.broadcast_to(-H.astype(complex), (F, n, n)).copy()
    idx = np.arange(n)
    M[:, idx, idx] += s[:, None]
    R = np.broadcast_to(b.astype(complex), (F,) + b.shape).copy()
    for k in range(n - 1):
        swap = np.abs(M[:, k + 1, k]) > np.abs(M[:, k, k])
        if np.any(swap):
            rk, rk1 = M[swap, k, k:].copy(), M[swap, k + 1, k:].copy()
            M[swap, k, k:], M[swap, k + 1, k:] = rk1, rk
            bk, bk1 = R[swap, k].copy(), R[swap, k + 1].copy()
            R[swap, k], R[swap, k + 1] = bk1, bk
        piv = M[:, k, k]
        piv = np.where(piv == 0, 1e-300, piv)
        lk = M[:, k + 1, k] / piv
        M[:, k + 1, k:] -= lk[:, None] * M[:, k, k:]
        R[:, k + 1] -= lk[:, None] * R[:, k]
    X = np.empty_like(R)
    for k in range(n - 1, -1, -1):
        acc = R[:, k] - np.einsum("fj,fjm->fm", M[:, k, k + 1:], X[:, k + 1:]) if k < n - 1 else R[:, k]
        X[:, k] = acc / M[:, k, k][:, None]
    return X


def frf(sys, f_hz):
    """Return the complex frequency response of ``sys`` at ``f_hz``.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        Continuous or discrete (``dt`` in seconds) LTI model.
    f_hz : array_like
        Frequencies [Hz].

    Returns
    -------
    numpy.ndarray
        Complex response, shape (len(f_hz), ny, nu).
    """
    return FrfEvaluator(sys)(f_hz)


def grid_hz(fs_hz=None, f_hi=None, n=3000):
    """Return the analysis grid: log-spaced from 0.1 Hz to 0.999 Nyquist (or to ``f_hi``).

    Parameters
    ----------
    fs_hz : float, optional
        Sample rate [Hz]; the grid ends at 0.999 fs_hz / 2.
    f_hi : float, optional
        Top of the grid [Hz] when no sample rate is given (default 1e5 Hz).
    n : int
        Number of points.

    Returns
    -------
    numpy.ndarray
        Frequencies [Hz], increasing.
    """
    top = 0.999 * fs_hz / 2 if fs_hz else (f_hi or 1e5)
    return np.logspace(-1, np.log10(top), n)


#: Modes refined in ``mode_refined_grid``: damping below this; points per mode and their span in
#: half-power half-widths (zeta f): +-MODE_SPAN half-widths, MODE_POINTS points.
MODE_MAX_DAMPING = 0.05
MODE_SPAN = 12.0
MODE_POINTS = 49


def mode_points_hz(poles_s, f_lo, f_hi):
    """Return the refinement points [Hz] across the lightly damped modes among continuous ``poles_s`` (rad/s).

    ``MODE_POINTS`` points over +-``MODE_SPAN`` half-power half-widths (zeta f) of every pole pair with
    damping < ``MODE_MAX_DAMPING`` whose frequency lies in (``f_lo``, ``f_hi``); only points inside.
    """
    p = np.asarray(poles_s, dtype=complex)
    p = p[p.imag > 0]
    wn = np.abs(p)
    zeta = -p.real / np.maximum(wn, 1e-300)
    fn = wn / (2 * np.pi)
    keep = (zeta < MODE_MAX_DAMPING) & (fn > f_lo) & (fn < f_hi)
    if not np.any(keep):
        return np.zeros(0)
    u = np.linspace(-MODE_SPAN, MODE_SPAN, MODE_POINTS)
    f = np.concatenate([f0 * (1 + max(z, 1e-4) * u) for f0, z in zip(fn[keep], zeta[keep])])
    return f[(f >= f_lo) & (f <= f_hi)]


def mode_refined_grid(G, fs_hz, n=3000):
    """Return ``grid_hz(fs_hz, n=n)`` with points added across every lightly damped mode of ``G`` below Nyquist.

    The log grid's step (0.43 % at 3,000 points) is wider than a mode of damping 0.002 (half-power
    half-width 0.2 %): a phase crossover of a loop that notches such a mode fell between two points
    (family seed 28 x: GM 8.0 dB on the grid, 4.2 dB on a 20,000-point one). Each mode with damping
    < ``MODE_MAX_DAMPING`` gets ``MODE_POINTS`` points over +-``MODE_SPAN`` half-widths (zeta f).

    Parameters
    ----------
    G : LTI
        Continuous plant.
    fs_hz : float
        Sample rate [Hz].
    n : int
        Points of the underlying log grid.

    Returns
    -------
    numpy.ndarray
        Frequencies [Hz], increasing, unique.
    """
    base = grid_hz(fs_hz, n=n)
    extra = mode_points_hz(as_ss(G).poles(), base[0], base[-1])
    return np.unique(np.concatenate([base, extra])) if extra.size else base


def _delay_line(n, delay_samples, dt_s):
    """Return the discrete ``StateSpace`` of z^-delay_samples on ``n`` channels (a shift register)."""
    A = np.zeros((delay_samples * n, delay_samples * n))
    for j in range(1, delay_samples):
        A[j * n:(j + 1) * n, (j - 1) * n:j * n] = np.eye(n)
    B = np.zeros((delay_samples * n, n))
    B[:n] = np.eye(n)
    C = np.zeros((n, delay_samples * n))
    C[:, (delay_samples - 1) * n:] = np.eye(n)
    return ct.ss(A, B, C, np.zeros((n, n)), dt_s)


def digital_plant(G, fs_hz=None, delay_samples=0):
    """Return the discrete plant seen by a digital controller: ZOH of ``G`` times z^-delay_samples.

    Parameters
    ----------
    G : LTI
        Continuous plant (any number of inputs and outputs).
    fs_hz : float
        Sample rate [Hz].
    delay_samples : int
        Computation delay [samples], >= 0.

    Returns
    -------
    control.StateSpace
        Discrete (dt = 1/fs_hz) realization.
    """
    Gd = ct.c2d(as_ss(G), 1.0 / fs_hz, method="zoh")
    if delay_samples:
        Gd = ct.series(_delay_line(G.ninputs, delay_samples, 1.0 / fs_hz), Gd)
    return Gd


def loop_frf(G, K, f_hz, *, fs_hz=None, delay_samples: int = 0):
    """Return ``(Gf, Kf)``: FRFs of the plant as the controller sees it and of the controller at ``f_hz``.

    Digital loop (``fs_hz`` given): Gf is the ZOH equivalent of ``G`` times e^{-j w T d} (the computation
    delay), Kf the discrete controller on the unit circle. Closed-loop FRFs are formed from these
    (S = (I + Gf Kf)^-1, ...), never from a closed-loop realization whose pole-zero cancellations
    make modal evaluation ill conditioned.

    Parameters
    ----------
    G, K : LTI
        Continuous plant and controller (discrete at 1/fs_hz when ``fs_hz`` is given).
    f_hz : array_like
        Frequencies [Hz].
    fs_hz : float, optional
        Sample rate of the digital loop [Hz]; None: a continuous loop.
    delay_samples : int
        Computation delay [samples].

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Gf and Kf, shapes (len(f_hz), ny, nu) and (len(f_hz), nu, ny).
    """
    f = np.asarray(f_hz, dtype=float)
    if fs_hz:
        Gd = ct.c2d(as_ss(G), 1.0 / fs_hz, method="zoh")
        Gf = frf(Gd, f) * np.exp(-2j * np.pi * f * delay_samples / fs_hz)[:, None, None]
    else:
        Gf = frf(G, f)
    return Gf, frf(K, f)


class DigitalPlant:
    """A plant prepared once for many loop evaluations: ZOH + delay realization and its FRF on a grid.

    Parameters
    ----------
    G : LTI
        Continuous SISO (or MIMO) plant.
    fs_hz : float
        Sample rate [Hz].
    delay_samples : int
        Computation delay [samples].
    f_hz : array_like, optional
        Grid [Hz] of the stored FRF ``Gf`` (default ``mode_refined_grid(G, fs_hz)``: ``grid_hz``
        plus points across every lightly damped mode).
    """

    def __init__(self, G, fs_hz=None, delay_samples=0, f_hz=None):
        self.G = as_ss(G)
        self.fs_hz, self.delay_samples = fs_hz, int(delay_samples)
        self.fs_hz = fs_hz
        self.f = np.asarray(f_hz if f_hz is not None else mode_refined_grid(self.G, fs_hz), dtype=float)
        self.Gd = digital_plant(self.G, fs_hz, delay_samples)
        self._Gz = FrfEvaluator(ct.c2d(self.G, 1.0 / fs_hz, method="zoh"))
        self.Gf = self.eval(self.f)

    def eval(self, f_hz):
        """Return the plant's digital FRF (ZOH, times the computation delay) at ``f_hz``."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        return self._Gz(f) * np.exp(-2j * np.pi * f * self.delay_samples / self.fs_hz)[:, None, None]
