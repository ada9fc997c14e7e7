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

import control as ct
import numpy as np

# The frequency evaluation moved to nanoscan.design.frequency; its names stay importable from here.
from nanoscan.design.frequency import DigitalPlant, FrfEvaluator, _hessenberg_solve, digital_plant, frf, grid_hz, loop_frf, mode_points_hz
from nanoscan.design.hinfnorm import hinf_norm, refine_peaks
from nanoscan.design.slycot_free import as_ss
from nanoscan.design.synth import lft_lower
from nanoscan.errors import ArgumentError, DesignError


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
    disk_margin_db: float = float("nan")  # symmetric disk gain margin: alpha = 1 / max|S - 1/2| (Seiler et al. 2020)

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


def _first_crossing(f, mag_db, level, rising):
    """Return the first frequency where ``mag_db`` crosses ``level`` upward (or downward), log-interpolated."""
    above = mag_db >= level
    for i in range(1, f.size):
        if (rising and not above[i - 1] and above[i]) or (not rising and above[i - 1] and not above[i]):
            t = (level - mag_db[i - 1]) / (mag_db[i] - mag_db[i - 1])
            return float(np.exp(np.log(max(f[i - 1], 1e-12)) + t * (np.log(f[i]) - np.log(max(f[i - 1], 1e-12)))))
    return float("nan")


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


def disk_gain_margin_db(S) -> float:
    """Return the symmetric (sigma = 0) disk gain margin [dB] of a SISO loop from its sensitivity ``S`` on a grid.

    The loop tolerates every gain and phase change f in the disk centred on 1 with
    |(f - 1) / (f + 1)| < alpha / 2, alpha = 1 / max|S - 1/2| (Seiler, Packard & Gahinet, IEEE
    CSM 2020, Eq. 9 with sigma = 0); its gain part is [(1 - alpha/2) / (1 + alpha/2), (1 + alpha/2) /
    (1 - alpha/2)], inf for alpha >= 2. The grid's largest |S - 1/2|, so an upper bound on the margin
    between grid points; ``nanoscan.robust.margins`` computes the 2x2 loop's on a refined grid.
    """
    return disk_gain_db(1.0 / float(np.max(np.abs(np.asarray(S) - 0.5))))


def disk_gain_db(alpha: float) -> float:
    """Return the gain margin [dB] of a symmetric disk of size ``alpha``: 20 log10((1 + a/2) / (1 - a/2)), inf for a >= 2."""
    return float(20 * np.log10((1 + alpha / 2) / (1 - alpha / 2))) if alpha < 2 else float("inf")


def _poles_margin(sys):
    p = sys.poles()
    if p.size == 0:
        return True, 1.0 if sys.dt else np.inf
    if sys.dt:
        m = 1.0 - float(np.max(np.abs(p)))
    else:
        m = -float(np.max(p.real))
    return m > 0, m


def _controller_mode_points(K, f_lo, f_hi):
    """Return ``mode_points_hz`` of the controller's lightly damped poles (discrete ones mapped by s = ln(z)/T)."""
    if not K.nstates:
        return np.zeros(0)
    p = np.asarray(K.poles(), dtype=complex)
    if K.dt:
        p = p[np.abs(p) > 0]
        p = np.log(p) / K.dt
    return mode_points_hz(p, f_lo, f_hi)


def _loop_response(G, K, fs_hz, delay_samples, first_resonance_hz, f_hz):
    """Return (f, Gf, Kf): the grid [Hz] and the SISO FRFs of the loop, ``first_resonance_hz`` appended last."""
    f1 = first_resonance_hz if first_resonance_hz and np.isfinite(first_resonance_hz) else None
    if isinstance(G, DigitalPlant) and f_hz is None:
        f, Gfv = G.f, G.Gf[:, 0, 0]
        # The plant's grid is refined across its own lightly damped modes; the controller's are
        # added here (a notching controller's own resonance sits beside the plant's: family seed 28 x,
        # 4357 Hz against the mode at 4333 Hz, carried a phase crossover).
        extra = _controller_mode_points(K, f[0], f[-1])
        if extra.size:
            f = np.concatenate([f, extra])
            Gfv = np.concatenate([Gfv, G.eval(extra)[:, 0, 0]])
            order = np.argsort(f, kind="stable")
            f, Gfv = f[order], Gfv[order]
        Kfv = frf(K, f)[:, 0, 0]
        if f1 is not None:
            f = np.append(f, f1)
            Gfv = np.append(Gfv, G.eval([f1])[0, 0, 0])
            Kfv = np.append(Kfv, frf(K, [f1])[0, 0, 0])
        return f, Gfv, Kfv
    f = f_hz if f_hz is not None else grid_hz(fs_hz, f_hi=None if fs_hz else 1e5)
    if f1 is not None:
        f = np.append(f, f1)
    Gf, Kf = loop_frf(G.G if isinstance(G, DigitalPlant) else G, K, f, fs_hz=fs_hz, delay_samples=delay_samples)
    return f, Gf[:, 0, 0], Kf[:, 0, 0]


def siso_loop(G, K, *, fs_hz=None, delay_samples: int = 0, name: str = "loop", first_resonance_hz=None,
              f_hz=None) -> LoopFigures:
    """Return the ``LoopFigures`` of the SISO loop G, K (digital when ``fs_hz`` is given and K discrete).

    Parameters
    ----------
    G : LTI or DigitalPlant
        Continuous SISO plant u [V] -> v [V], or a ``DigitalPlant`` prepared with the same
        ``fs_hz`` and ``delay_samples`` (faster when many controllers are checked on one plant).
    K : LTI
        Controller u = K e; discrete at 1/fs_hz for a digital loop.
    fs_hz : float, optional
        Sample rate of the digital loop [Hz]; None: a continuous loop.
    delay_samples : int
        Computation delay [samples] of the digital loop.
    name : str
        Name of the loop in the figures and messages.
    first_resonance_hz : float, optional
        Where |S| is also reported (``s_at_first_resonance_db``) [Hz].
    f_hz : array_like, optional
        Analysis grid [Hz]; default ``grid_hz(fs_hz)``.

    Returns
    -------
    LoopFigures
        Stability, margins, peaks and bandwidths of the loop.

    Raises
    ------
    ValueError
        A continuous controller for a digital loop, or a ``DigitalPlant`` prepared for another
        sample rate or delay.
    """
    K = as_ss(K)
    if fs_hz and not K.dt:
        raise ArgumentError("a digital loop needs a discrete controller (dt = 1/fs_hz)")
    if isinstance(G, DigitalPlant):
        if not fs_hz or G.fs_hz != fs_hz or G.delay_samples != delay_samples:
            raise ArgumentError("the DigitalPlant was prepared for another fs_hz or delay")
        Gl = G.Gd
    else:
        G = as_ss(G)
        Gl = digital_plant(G, fs_hz, delay_samples) if fs_hz else G
    stable, pm_pole = _poles_margin(ct.feedback(ct.series(K, Gl), 1, sign=-1))
    f, Gfv, Kfv = _loop_response(G, K, fs_hz, delay_samples, first_resonance_hz, f_hz)
    last_is_f1 = bool(first_resonance_hz and np.isfinite(first_resonance_hz))
    if f_hz is None:
        f, Gfv, Kfv = _refine_crossings(G, K, fs_hz, delay_samples, f, Gfv, Kfv, last_is_f1)
    return _figures(name, stable, pm_pole, f, Gfv, Kfv, last_is_f1)


#: Points of the local patch ``_refine_crossings`` puts between the grid neighbours of each crossing.
CROSSING_PATCH_POINTS = 33


def _refine_crossings(G, K, fs_hz, delay_samples, f, Gfv, Kfv, last_is_f1):
    """Return the loop's grid and FRFs with a dense patch across the gain- and phase-margin crossings and
    the |S| peak of the first pass (linear interpolation between 0.43 % grid steps misplaced a phase
    crossover by 0.2 dB of gain margin: family seed 34 x, 6.85 dB on the grid, 6.65 dB on 40,000 points)."""
    n = f.size - 1 if last_is_f1 else f.size
    fg, L = f[:n], Gfv[:n] * Kfv[:n]
    _, gmf, _, wc, _ = margins(L, fg)
    targets = [x for x in (gmf, wc, float(fg[np.argmax(np.abs(1.0 / (1.0 + L)))])) if np.isfinite(x)]
    patch = []
    for x in targets:
        k = int(np.clip(np.searchsorted(fg, x), 1, n - 1))
        lo, hi = fg[max(k - 2, 0)], fg[min(k + 1, n - 1)]
        if hi > lo > 0:
            patch.append(np.geomspace(lo, hi, CROSSING_PATCH_POINTS)[1:-1])
    if not patch:
        return f, Gfv, Kfv
    extra = np.concatenate(patch)
    if isinstance(G, DigitalPlant):
        Ge, Ke = G.eval(extra)[:, 0, 0], frf(K, extra)[:, 0, 0]
    else:
        Gx, Kx = loop_frf(G, K, extra, fs_hz=fs_hz, delay_samples=delay_samples)
        Ge, Ke = Gx[:, 0, 0], Kx[:, 0, 0]
    fa, Ga, Ka = np.concatenate([fg, extra]), np.concatenate([Gfv[:n], Ge]), np.concatenate([Kfv[:n], Ke])
    order = np.argsort(fa, kind="stable")
    fa, Ga, Ka = fa[order], Ga[order], Ka[order]
    if last_is_f1:
        fa, Ga, Ka = np.append(fa, f[-1]), np.append(Ga, Gfv[-1]), np.append(Ka, Kfv[-1])
    return fa, Ga, Ka


def _figures(name, stable, pm_pole, f, Gfv, Kfv, last_is_f1) -> LoopFigures:
    """Return the ``LoopFigures`` from the loop's FRFs (the last point the first resonance when ``last_is_f1``)."""
    Lf = Gfv * Kfv
    S = 1.0 / (1.0 + Lf)
    T = Lf * S
    KS = Kfv * S
    s_res = float("nan")
    if last_is_f1:
        s_res = float(20 * np.log10(np.abs(S[-1])))
        f, Lf, S, T, KS = f[:-1], Lf[:-1], S[:-1], T[:-1], KS[:-1]
    gm, gmf, pm, wc, dm = margins(Lf, f)
    sdb = 20 * np.log10(np.abs(S))
    tdb = 20 * np.log10(np.abs(T))
    return LoopFigures(disk_margin_db=disk_gain_margin_db(S),
        name=name, stable=bool(stable), pole_margin=float(pm_pole), gain_margin_db=gm, gain_margin_hz=gmf,
        phase_margin_deg=pm, crossover_hz=wc, delay_margin_s=dm, s_peak_db=float(sdb.max()),
        t_peak_db=float(tdb.max()), ks_peak_db=float(20 * np.log10(np.max(np.abs(KS)))),
        s_bandwidth_hz=_first_crossing(f, sdb, -3.0, rising=True),
        t_bandwidth_hz=_first_crossing(f, tdb, -3.0, rising=False), s_at_first_resonance_db=s_res)


def controller_stability(Kd, n_integrators: int = 1) -> dict:
    """Return the controller's own stability: ``controller_stable`` and ``controller_max_pole_abs``.

    Parameters
    ----------
    Kd : control.StateSpace
        Discrete controller.
    n_integrators : int
        Number of poles at z = 1 that are the controller's intended integrators (one per input);
        they are set aside.

    Returns
    -------
    dict
        ``controller_max_pole_abs``: the largest |z| of the other poles (0 when there are none);
        ``controller_stable``: whether that is < 1.
    """
    p = np.asarray(Kd.poles(), dtype=complex)
    for _ in range(min(n_integrators, p.size)):
        k = int(np.argmin(np.abs(p - 1.0)))
        if abs(p[k] - 1.0) > 1e-8:
            break
        p = np.delete(p, k)
    m = float(np.max(np.abs(p))) if p.size else 0.0
    return {"controller_stable": bool(m < 1.0), "controller_max_pole_abs": m}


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
    nz = P.noutputs - nmeas
    nw = P.ninputs - ncon
    dt_s = P.dt or 0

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

    if dt_s:
        f = np.concatenate([[0.0], np.logspace(np.log10(0.5 / dt_s) - 7, np.log10(0.5 / dt_s), n_grid)])
    else:
        mags = np.concatenate([np.abs(np.linalg.eigvals(np.asarray(M.A))) for M in (P, K) if M.nstates])
        mags = mags[mags > 0] if mags.size and np.any(mags > 0) else np.array([1.0])
        lo, hi = mags.min() * 1e-3 / (2 * np.pi), mags.max() * 1e3 / (2 * np.pi)
        extra = np.concatenate([np.abs(np.linalg.eigvals(np.asarray(M.A)).imag) for M in (P, K) if M.nstates]) / (2 * np.pi)
        # DC itself unless P or K has a pole there (the plant-side exact integrator); then just above it.
        allm = np.concatenate([np.abs(np.linalg.eigvals(np.asarray(M.A))) for M in (P, K) if M.nstates])
        dc = 0.0 if not allm.size or allm.min() > 1e-9 * allm.max() else lo * 1e-4
        f = np.unique(np.concatenate([[dc], np.logspace(np.log10(lo), np.log10(hi), n_grid), extra[extra > lo]]))
    return refine_peaks(sig, f, refine=refine)


def _check_norm(achieved, gamma, gamma_lower, rtol, at_floor):
    """Raise ``DesignError`` unless the achieved norm matches the claimed ``gamma`` (see ``verify``)."""
    if achieved > gamma * (1.0 + rtol):
        raise DesignError(f"check 'achieved norm <= gamma' failed: closed-loop H-inf norm {achieved:.6g} is "
                          f"{100 * (achieved / gamma - 1):.3g} % above the claimed gamma {gamma:.6g} (tolerance "
                          f"{100 * rtol:g} %): the synthesis result cannot be trusted (badly scaled plant?)")
    if achieved < gamma * (1.0 - rtol) and not at_floor:
        raise DesignError(f"check 'achieved norm = gamma' failed: closed-loop H-inf norm {achieved:.6g} is "
                          f"{100 * (1 - achieved / gamma):.3g} % below the claimed gamma {gamma:.6g} (tolerance "
                          f"{100 * rtol:g} %): gamma is not the level this controller was synthesized at")
    if gamma_lower and achieved < gamma_lower * (1.0 - rtol):
        raise DesignError(f"check 'achieved norm >= infeasible level' failed: {achieved:.6g} is below gamma "
                          f"{gamma_lower:.6g}, proven infeasible; the bisection is inconsistent")


def verify(P, K, gamma: float, *, nmeas: int = 1, ncon: int = 1, gamma_lower: float = 0.0, rtol: float = 0.01,
           loops=None, at_floor: bool = False) -> Verification:
    """Return the ``Verification`` of controller ``K`` on generalized plant ``P`` claiming ``gamma``.

    Parameters
    ----------
    P : control.StateSpace
        Generalized plant, inputs (w, u), outputs (z, y), u and y last.
    K : control.StateSpace
        Controller u = K y, on the same time base as ``P``.
    gamma : float
        The level claimed for K (> 0).
    nmeas, ncon : int
        Number of measurements y and of control inputs u.
    gamma_lower : float
        Largest gamma proven infeasible (0: none); the achieved norm may not be below it.
    rtol : float
        Relative tolerance of the achieved norm against ``gamma`` (0.01: 1 %).
    loops : list of dict, optional
        Digital or continuous loops that must be stable: dicts with keys ``G``, ``K``, ``fs_hz`` (or
        ``fs_hz``) [Hz], ``delay_samples``, ``name`` and optional ``first_resonance_hz``, passed to
        ``siso_loop``.
    at_floor : bool
        The synthesis stopped at its lower gamma bound (``SynthesisResult.at_floor``): the optimum
        is not bracketed from below, so the achieved norm need only be <= gamma (it may be far below).

    Returns
    -------
    Verification
        The independently computed norms and the loop figures.

    Raises
    ------
    DesignError
        The closed loop F_l(P, K) is unstable; its H-infinity norm (two independent computations,
        which must agree to 0.1 %) is above ``gamma`` by more than ``rtol``, below it by more than
        ``rtol`` (unless ``at_floor``), or below ``gamma_lower``; or a loop in ``loops`` is unstable.
    ValueError
        ``gamma`` not a finite number > 0.
    """
    if not (np.isfinite(gamma) and gamma > 0):
        raise ArgumentError(f"gamma must be a finite number > 0; got {gamma!r}")
    cl = lft_lower(P, K, nmeas, ncon)
    stable, pmargin = _poles_margin(cl)
    if not stable:
        p = cl.poles()
        worst = p[np.argmax(np.abs(p) if cl.dt else p.real)]
        raise DesignError(f"check 'closed-loop stability of F_l(P, K)' failed: pole at {worst.real:.4g}{worst.imag:+.4g}j "
                          f"(claimed gamma {gamma:.4g})")
    n_bs, w_bs = hinf_norm(cl)
    n_sw, _ = lft_sweep_norm(P, K, nmeas, ncon)
    # At the floor both norms may be at rounding level (1e-16 against 1e-9): compare them absolutely there.
    tol = 1e-3 * max(n_bs, n_sw, 1e-3 * gamma if at_floor else 0.0)
    if abs(n_bs - n_sw) > tol:
        raise DesignError(f"check 'norm cross-check' failed: level-set norm {n_bs:.6g} and sweep norm {n_sw:.6g} "
                          f"differ by {100 * abs(n_bs - n_sw) / max(n_bs, n_sw):.3g} % (> 0.1 %)")
    _check_norm(max(n_bs, n_sw), gamma, gamma_lower, rtol, at_floor)
    return Verification(gamma=float(gamma), achieved_norm=float(n_bs), achieved_norm_sweep=float(n_sw),
                        peak_hz=float(w_bs / (2 * np.pi)) if np.isfinite(w_bs) else float(w_bs),
                        closed_loop_pole_margin=float(pmargin), loops=_stable_loops(loops))


def _stable_loops(loops):
    """Return {name: LoopFigures} of the loop specs of ``verify``; an unstable one raises ``DesignError``."""
    figs = {}
    for spec in loops or []:
        fs_hz = spec.get("fs_hz", spec.get("fs"))
        fig = siso_loop(spec["G"], spec["K"], fs_hz=fs_hz, delay_samples=spec.get("delay_samples", 0), name=spec["name"],
                        first_resonance_hz=spec.get("first_resonance_hz"))
        require_stable(fig, discrete=bool(fs_hz))
        figs[fig.name] = fig
    return figs
