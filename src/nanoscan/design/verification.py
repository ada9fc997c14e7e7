"""Verification of a design, run on every design (it cannot be skipped).

* ``verify``: the closed-loop H-infinity norm of the lower LFT F_l(P, K), computed twice and
  independently of the synthesis (Bruinsma-Steinbuch level set ``hinf_norm`` on the closed-loop
  realization, and a refined frequency sweep ``lft_sweep_norm`` of the LFT formed from the FRFs of
  P and K), must equal the claimed gamma within ``rtol`` (1 %): above it
  means the controller does not achieve what is claimed, below the proven-infeasible level means
  the bisection was wrong. The closed loop must be internally stable.
* ``siso_loop`` / ``mimo_loop``: the digital loop (plant discretized with ZOH, the computation
  delay z^-d, the discrete controller) or a continuous loop: closed-loop stability, gain, phase and
  delay margins, peaks of |S|, |T|, |KS|, and the bandwidths (|S| crossing -3 dB; |T| falling
  to -3 dB). Loop conventions: e = r - v, u = K e, L = G K, S = 1/(1 + L), T = L S.

A failing check raises ``DesignError`` naming the check and the figures.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nanoscan.design.hinfnorm import hinf_norm
from nanoscan.errors import DesignError


@dataclass(frozen=True)
class LoopFigures:
    """Figures of one closed loop (SISO, or one axis of a 2x2 loop)."""

    name: str
    stable: bool
    pole_margin: float            # discrete: 1 - max|z|; continuous: -max Re(s) [rad/s]
    gain_margin_db: float         # inf when the phase never crosses -180 deg
    gain_margin_hz: float
    phase_margin_deg: float
    crossover_hz: float
    delay_margin_s: float
    s_peak_db: float
    t_peak_db: float
    ks_peak_db: float
    s_bandwidth_hz: float         # |S| first rises to -3 dB
    t_bandwidth_hz: float         # |T| first falls below -3 dB
    s_at_first_resonance_db: float = float("nan")

    def to_dict(self) -> dict:
        """Return the figures as a JSON-able dict (inf and nan as None)."""
        out = {}
        for k, v in self.__dict__.items():
            if isinstance(v, float) and not np.isfinite(v):
                v = None
            out[k] = bool(v) if isinstance(v, (bool, np.bool_)) else v
        return out


@dataclass(frozen=True)
class Verification:
    """Result of ``verify``: the independently computed closed-loop norm and the loop figures."""

    gamma: float
    achieved_norm: float          # Bruinsma-Steinbuch
    achieved_norm_sweep: float    # refined frequency sweep
    peak_hz: float
    closed_loop_pole_margin: float
    loops: dict = field(default_factory=dict)      # name -> LoopFigures

    def to_dict(self) -> dict:
        """Return a JSON-able dict."""
        return {"gamma": self.gamma, "achieved_norm": self.achieved_norm,
                "achieved_norm_sweep": self.achieved_norm_sweep, "peak_hz": self.peak_hz,
                "closed_loop_pole_margin": self.closed_loop_pole_margin,
                "loops": {k: v.to_dict() for k, v in self.loops.items()}}


class FrfEvaluator:
    """Frequency response of one LTI model, prepared once (eigendecomposition) for many evaluations.

    Modal evaluation, O(n) per frequency, when the eigenvectors are well conditioned (cond < 1e8);
    otherwise (defective or nearly defective A) batched dense LU solves of (sI - A) X = B for up to
    24 states -- no similarity transform, so the LFT's low-frequency cancellations stay accurate --
    and, above, a Hessenberg solve (O(n^2) per frequency) after balancing.
    """

    def __init__(self, sys, *, allow_hessenberg: bool = True):
        import control as ct

        if not isinstance(sys, ct.StateSpace):
            sys = ct.ss(sys)
        self.A, self.B, self.C, self.D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (sys.A, sys.B, sys.C, sys.D))
        self.dt = float(sys.dt) if sys.dt else 0.0
        self.n = self.A.shape[0] if self.A.size else 0
        self.modal = None
        self.hess = None
        if self.n:
            lam, V = np.linalg.eig(self.A)
            if np.linalg.cond(V) < 1e8:
                self.modal = (lam, self.C @ V, np.linalg.solve(V, self.B.astype(complex)))
            elif self.n > 24 and allow_hessenberg:
                import scipy.linalg as sla

                # Balance first (diagonal similarity in powers of 2): an orthogonal Hessenberg
                # reduction of a badly scaled A (entries 1e-2 .. 1e13) loses the small entries.
                Ab, (sc, _) = sla.matrix_balance(self.A, permute=False, separate=True)
                H, Q = sla.hessenberg(Ab, calc_q=True)
                self.hess = (H, Q.T @ (self.B / sc[:, None]), (self.C * sc[None, :]) @ Q)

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
        if self.hess is not None:
            H, QB, CQ = self.hess
            out = np.empty((w.size,) + D.shape, dtype=complex)
            for i0 in range(0, w.size, 512):   # chunks keep the work arrays small
                sl = slice(i0, i0 + 512)
                X = _hessenberg_solve(H, QB, s[sl])
                out[sl] = CQ[None] @ X + D[None]
            return out
        A, B, C, n = self.A, self.B, self.C, self.n
        out = np.empty((w.size,) + D.shape, dtype=complex)
        for i0 in range(0, w.size, 256):       # chunks keep the batched solve's memory small
            sl = slice(i0, i0 + 256)
            M = s[sl, None, None] * np.eye(n)[None] - A[None]
            X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (M.shape[0],) + B.shape))
            out[sl] = C[None] @ X + D[None]
        return out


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
    """Return the complex frequency response of ``sys`` at ``f_hz`` [Hz]: shape (n, ny, nu)."""
    return FrfEvaluator(sys)(f_hz)


def _first_crossing(f, mag_db, level, rising):
    """Return the first frequency where ``mag_db`` crosses ``level`` upward (or downward), log-interpolated."""
    above = mag_db >= level
    for i in range(1, f.size):
        if (rising and not above[i - 1] and above[i]) or (not rising and above[i - 1] and not above[i]):
            t = (level - mag_db[i - 1]) / (mag_db[i] - mag_db[i - 1])
            return float(np.exp(np.log(max(f[i - 1], 1e-12)) + t * (np.log(f[i]) - np.log(max(f[i - 1], 1e-12)))))
    return float("nan")


def grid_hz(fs=None, f_hi=None, n=3000):
    """Return the analysis grid: log-spaced from 0.1 Hz to 0.999 Nyquist (or ``f_hi``)."""
    top = 0.999 * fs / 2 if fs else (f_hi or 1e5)
    return np.logspace(-1, np.log10(top), n)


def margins(L, f):
    """Return (gm_db, gm_hz, pm_deg, wc_hz, dm_s) of the loop FRF ``L`` sampled at ``f`` (Hz)."""
    mag = np.abs(L)
    ph = np.unwrap(np.angle(L))
    gm, gm_f = np.inf, float("nan")
    # Phase crossovers: phase = -180 deg (mod 360).
    k = (ph + np.pi) / (2 * np.pi)
    for i in range(1, f.size):
        if np.floor(k[i - 1]) != np.floor(k[i]):
            t = (np.round(max(k[i - 1], k[i])) - k[i - 1]) / (k[i] - k[i - 1]) if k[i] != k[i - 1] else 0.0
            t = min(max(t, 0.0), 1.0)
            m = np.exp(np.log(mag[i - 1]) + t * (np.log(mag[i]) - np.log(mag[i - 1])))
            g = -20 * np.log10(m)
            if abs(g) < abs(gm):
                gm, gm_f = float(g), float(f[i - 1] + t * (f[i] - f[i - 1]))
    pm, wc, dm = np.inf, float("nan"), np.inf
    for i in range(1, f.size):
        if (mag[i - 1] - 1.0) * (mag[i] - 1.0) < 0:
            t = -np.log(mag[i - 1]) / (np.log(mag[i]) - np.log(mag[i - 1]))
            fc = f[i - 1] + t * (f[i] - f[i - 1])
            p = ph[i - 1] + t * (ph[i] - ph[i - 1])
            # Angular distance of the crossing to -180 deg, either way round the circle.
            pmi = abs(np.degrees(np.angle(np.exp(1j * (p + np.pi)))))
            if pmi < pm:
                pm, wc = float(pmi), float(fc)
            # Extra lag (delay) that would rotate this crossing onto -180 deg.
            lag = np.mod(p + np.pi, 2 * np.pi)
            dm = min(dm, lag / (2 * np.pi * fc))
    return gm, gm_f, pm, wc, float(dm)


def digital_plant(G, fs, delay_samples):
    """Return the discrete plant seen by a digital controller: ZOH of ``G`` times z^-delay_samples."""
    import control as ct

    Gd = ct.c2d(ct.ss(G), 1.0 / fs, method="zoh")
    if delay_samples:
        n = G.ninputs
        Dz = ct.ss(np.zeros((delay_samples * n, delay_samples * n)), np.zeros((delay_samples * n, n)),
                   np.zeros((n, delay_samples * n)), np.zeros((n, n)), 1.0 / fs)
        A = np.zeros((delay_samples * n, delay_samples * n))
        for j in range(1, delay_samples):
            A[j * n:(j + 1) * n, (j - 1) * n:j * n] = np.eye(n)
        B = np.zeros((delay_samples * n, n))
        B[:n] = np.eye(n)
        C = np.zeros((n, delay_samples * n))
        C[:, (delay_samples - 1) * n:] = np.eye(n)
        Dz = ct.ss(A, B, C, np.zeros((n, n)), 1.0 / fs)
        Gd = ct.series(Dz, Gd)
    return Gd


def _poles_margin(sys):
    p = sys.poles()
    if p.size == 0:
        return True, 1.0 if sys.dt else np.inf
    if sys.dt:
        m = 1.0 - float(np.max(np.abs(p)))
    else:
        m = -float(np.max(p.real))
    return m > 0, m


def loop_frf(G, K, f_hz, *, fs=None, delay_samples: int = 0):
    """Return (Gf, Kf): FRFs of the plant as the controller sees it and of the controller at ``f_hz``.

    Digital loop (``fs`` given): Gf is the ZOH equivalent of ``G`` times e^{-j w T d} (the computation
    delay), Kf the discrete controller on the unit circle. Closed-loop FRFs are formed from these
    (S = (I + Gf Kf)^-1, ...), never from a closed-loop realization whose pole-zero cancellations
    make modal evaluation ill conditioned.
    """
    import control as ct

    f = np.asarray(f_hz, dtype=float)
    if fs:
        Gd = ct.c2d(ct.ss(G), 1.0 / fs, method="zoh")
        Gf = frf(Gd, f) * np.exp(-2j * np.pi * f * delay_samples / fs)[:, None, None]
    else:
        Gf = frf(G, f)
    return Gf, frf(K, f)


class DigitalPlant:
    """A plant prepared once for many loop evaluations: ZOH + delay realization and its FRF on a grid."""

    def __init__(self, G, fs, delay_samples, f_hz=None):
        import control as ct

        self.G = ct.ss(G)
        self.fs, self.delay_samples = fs, int(delay_samples)
        self.f = np.asarray(f_hz if f_hz is not None else grid_hz(fs), dtype=float)
        self.Gd = digital_plant(self.G, fs, delay_samples)
        self._Gz = FrfEvaluator(ct.c2d(self.G, 1.0 / fs, method="zoh"))
        self.Gf = self.eval(self.f)

    def eval(self, f_hz):
        """Return the plant's digital FRF (ZOH, times the computation delay) at ``f_hz``."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        return self._Gz(f) * np.exp(-2j * np.pi * f * self.delay_samples / self.fs)[:, None, None]


def siso_loop(G, K, *, fs=None, delay_samples: int = 0, name: str = "loop", first_resonance_hz=None,
              f_hz=None) -> LoopFigures:
    """Return the ``LoopFigures`` of the SISO loop G, K (digital when ``fs`` is given and K discrete).

    ``G`` may be a ``DigitalPlant`` prepared with the same ``fs`` and ``delay_samples`` (faster when
    many controllers are checked on one plant).
    """
    import control as ct

    K = ct.ss(K)
    if fs and not K.dt:
        raise ValueError("a digital loop needs a discrete controller (dt = 1/fs)")
    if isinstance(G, DigitalPlant):
        if not fs or G.fs != fs or G.delay_samples != delay_samples:
            raise ValueError("the DigitalPlant was prepared for another fs or delay")
        Gl, f0, Gf0 = G.Gd, G.f, G.Gf
    else:
        G = ct.ss(G)
        Gl = digital_plant(G, fs, delay_samples) if fs else G
        f0, Gf0 = None, None
    cl = ct.feedback(ct.series(K, Gl), 1, sign=-1)
    stable, pm_pole = _poles_margin(cl)
    if f0 is not None and f_hz is None:
        f, Gfv = f0, Gf0[:, 0, 0]
        Kfv = frf(K, f)[:, 0, 0]
        if first_resonance_hz and np.isfinite(first_resonance_hz):
            f = np.append(f, first_resonance_hz)
            Gfv = np.append(Gfv, G.eval([first_resonance_hz])[0, 0, 0])
            Kfv = np.append(Kfv, frf(K, [first_resonance_hz])[0, 0, 0])
    else:
        f = f_hz if f_hz is not None else grid_hz(fs, f_hi=None if fs else 1e5)
        if first_resonance_hz and np.isfinite(first_resonance_hz):
            f = np.append(f, first_resonance_hz)
        Gf, Kf = loop_frf(G.G if isinstance(G, DigitalPlant) else G, K, f, fs=fs, delay_samples=delay_samples)
        Gfv, Kfv = Gf[:, 0, 0], Kf[:, 0, 0]
    Lf = Gfv * Kfv
    S = 1.0 / (1.0 + Lf)
    T = Lf * S
    KS = Kfv * S
    s_res = float("nan")
    if first_resonance_hz and np.isfinite(first_resonance_hz):
        s_res = float(20 * np.log10(np.abs(S[-1])))
        f, Lf, S, T, KS = f[:-1], Lf[:-1], S[:-1], T[:-1], KS[:-1]
    gm, gmf, pm, wc, dm = margins(Lf, f)
    sdb = 20 * np.log10(np.abs(S))
    tdb = 20 * np.log10(np.abs(T))
    return LoopFigures(
        name=name, stable=bool(stable), pole_margin=float(pm_pole), gain_margin_db=gm, gain_margin_hz=gmf,
        phase_margin_deg=pm, crossover_hz=wc, delay_margin_s=dm, s_peak_db=float(sdb.max()),
        t_peak_db=float(tdb.max()), ks_peak_db=float(20 * np.log10(np.max(np.abs(KS)))),
        s_bandwidth_hz=_first_crossing(f, sdb, -3.0, rising=True),
        t_bandwidth_hz=_first_crossing(f, tdb, -3.0, rising=False), s_at_first_resonance_db=s_res)


def require_stable(fig: LoopFigures, *, discrete: bool = True):
    """Raise ``DesignError`` if the loop of ``fig`` is not stable (``discrete``: pole margin is 1 - max|z|)."""
    if fig.stable and fig.pole_margin > 0:
        return
    where = (f"largest closed-loop pole |z| = {1 - fig.pole_margin:.6f} >= 1" if discrete
             else f"closed-loop pole with real part {-fig.pole_margin:.4g} rad/s >= 0")
    raise DesignError(f"check 'closed-loop stability on {fig.name}' failed: {where} "
                      f"(phase margin {fig.phase_margin_deg:.1f} deg, gain margin {fig.gain_margin_db:.1f} dB)")


def lft_sweep_norm(P, K, nmeas: int = 1, ncon: int = 1, *, n_grid: int = 3000, refine: int = 8):
    """Return ``(norm, peak_hz)`` of F_l(P, K) from the FRFs of P and K, never from a closed-loop realization.

    T(jw) = P11 + P12 K (I - P22 K)^-1 P21 evaluated per frequency: the closed loop's own
    realization carries the pole-zero cancellations of the central controller (nearly defective
    A), which spoil a direct evaluation near the cancelled poles. Log grid over three decades
    beyond the poles of P and K, refined by bounded maximization around the highest peaks.
    """
    from scipy.optimize import minimize_scalar

    nz = P.noutputs - nmeas
    nw = P.ninputs - ncon
    dt = P.dt or 0

    # Dense LU for P when it is not diagonalizable: the LFT cancels P11 against P12 P22^-1 P21 at low
    # frequency, and an orthogonal (Hessenberg) reduction's rounding would be amplified by it.
    Pe, Ke = FrfEvaluator(P, allow_hessenberg=False), FrfEvaluator(K, allow_hessenberg=False)

    def sig(f_hz):
        f_hz = np.atleast_1d(np.asarray(f_hz, dtype=float))
        Pf = Pe(f_hz)
        Kf = Ke(f_hz)
        P11, P12, P21, P22 = Pf[:, :nz, :nw], Pf[:, :nz, nw:], Pf[:, nz:, :nw], Pf[:, nz:, nw:]
        M = np.eye(ncon)[None] - Kf @ P22
        T = P11 + P12 @ np.linalg.solve(M, Kf @ P21)
        return np.linalg.svd(T, compute_uv=False)[:, 0]

    if dt:
        f = np.concatenate([[0.0], np.logspace(np.log10(0.5 / dt) - 7, np.log10(0.5 / dt), n_grid)])
    else:
        mags = np.concatenate([np.abs(np.linalg.eigvals(np.asarray(M.A))) for M in (P, K) if M.nstates])
        mags = mags[mags > 0] if mags.size and np.any(mags > 0) else np.array([1.0])
        lo, hi = mags.min() * 1e-3 / (2 * np.pi), mags.max() * 1e3 / (2 * np.pi)
        extra = np.concatenate([np.abs(np.linalg.eigvals(np.asarray(M.A)).imag) for M in (P, K) if M.nstates]) / (2 * np.pi)
        # DC itself unless P or K has a pole there (the plant-side exact integrator); then just above it.
        allm = np.concatenate([np.abs(np.linalg.eigvals(np.asarray(M.A))) for M in (P, K) if M.nstates])
        dc = 0.0 if not allm.size or allm.min() > 1e-9 * allm.max() else lo * 1e-4
        f = np.unique(np.concatenate([[dc], np.logspace(np.log10(lo), np.log10(hi), n_grid), extra[extra > lo]]))
    v = sig(f)
    k = int(np.argmax(v))
    g, fp = float(v[k]), float(f[k])
    idx = [i for i in range(1, f.size - 1) if v[i] >= v[i - 1] and v[i] >= v[i + 1]]
    for i in sorted(idx, key=lambda i: -v[i])[:refine]:
        res = minimize_scalar(lambda x: -float(sig([x])[0]), bounds=(f[i - 1], f[i + 1]), method="bounded",
                              options={"xatol": max(1e-12, 1e-10 * f[i + 1])})
        if -res.fun > g:
            g, fp = float(-res.fun), float(res.x)
    return g, fp


def verify(P, K, gamma: float, *, nmeas: int = 1, ncon: int = 1, gamma_lower: float = 0.0, rtol: float = 0.01,
           loops=None) -> Verification:
    """Return the ``Verification`` of controller ``K`` on generalized plant ``P`` claiming ``gamma``.

    Raises ``DesignError`` when the closed loop F_l(P, K) is unstable, when its H-infinity norm
    (two independent computations, which must agree to 0.1 %) differs from ``gamma`` by more than
    ``rtol`` (relative), is below the proven-infeasible level ``gamma_lower``, or when a loop in
    ``loops`` is unstable. ``loops`` is a list of dicts with keys ``G``, ``K``, ``fs``,
    ``delay_samples``, ``name`` (and optional ``first_resonance_hz``) passed to ``siso_loop``.
    """
    from nanoscan.design.synth import lft_lower

    if not (np.isfinite(gamma) and gamma > 0):
        raise ValueError(f"gamma must be a finite number > 0; got {gamma!r}")
    cl = lft_lower(P, K, nmeas, ncon)
    stable, pmargin = _poles_margin(cl)
    if not stable:
        p = cl.poles()
        worst = p[np.argmax(np.abs(p) if cl.dt else p.real)]
        raise DesignError(f"check 'closed-loop stability of F_l(P, K)' failed: pole at {worst.real:.4g}{worst.imag:+.4g}j "
                          f"(claimed gamma {gamma:.4g})")
    n_bs, w_bs = hinf_norm(cl)
    n_sw, _ = lft_sweep_norm(P, K, nmeas, ncon)
    if abs(n_bs - n_sw) > 1e-3 * max(n_bs, n_sw):
        raise DesignError(f"check 'norm cross-check' failed: level-set norm {n_bs:.6g} and sweep norm {n_sw:.6g} "
                          f"differ by {100 * abs(n_bs - n_sw) / max(n_bs, n_sw):.3g} % (> 0.1 %)")
    achieved = max(n_bs, n_sw)
    if achieved > gamma * (1.0 + rtol):
        raise DesignError(f"check 'achieved norm <= gamma' failed: closed-loop H-inf norm {achieved:.6g} is "
                          f"{100 * (achieved / gamma - 1):.3g} % above the claimed gamma {gamma:.6g} (tolerance "
                          f"{100 * rtol:g} %): the synthesis result cannot be trusted (badly scaled plant?)")
    if achieved < gamma * (1.0 - rtol):
        raise DesignError(f"check 'achieved norm = gamma' failed: closed-loop H-inf norm {achieved:.6g} is "
                          f"{100 * (1 - achieved / gamma):.3g} % below the claimed gamma {gamma:.6g} (tolerance "
                          f"{100 * rtol:g} %): gamma is not the level this controller was synthesized at")
    if gamma_lower and achieved < gamma_lower * (1.0 - rtol):
        raise DesignError(f"check 'achieved norm >= infeasible level' failed: {achieved:.6g} is below gamma "
                          f"{gamma_lower:.6g}, proven infeasible; the bisection is inconsistent")
    figs = {}
    for spec in loops or []:
        fig = siso_loop(spec["G"], spec["K"], fs=spec.get("fs"), delay_samples=spec.get("delay_samples", 0),
                        name=spec["name"], first_resonance_hz=spec.get("first_resonance_hz"))
        require_stable(fig, discrete=bool(spec.get("fs")))
        figs[fig.name] = fig
    return Verification(gamma=float(gamma), achieved_norm=float(n_bs), achieved_norm_sweep=float(n_sw),
                        peak_hz=float(w_bs / (2 * np.pi)) if np.isfinite(w_bs) else float(w_bs),
                        closed_loop_pole_margin=float(pmargin), loops=figs)
