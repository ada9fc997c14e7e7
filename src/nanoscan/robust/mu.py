"""An upper bound of the structured singular value for real parametric uncertainty of the loop.

Uncertainty (normalised, each delta real in [-1, 1]): the first-mode frequencies scale by
1 + r_f delta_f (every first-mode oscillator's rows of [A B] scale, a repeated real scalar),
the plant's X and Y input gains by 1 + r_g delta_x, 1 + r_g delta_y. As an LFT of the continuous
chain (``nanoscan.sim.loop.chain``), with u_p = u + w_g the plant input:

    x'  = A x + E w_f + B u_p,   z_f = r_f (A_R x + B_R u_p),   z_g = r_g u,   v = C x + D u_p

At each frequency the loop is closed through the sampled controller K(e^{jwT}), the computation
delay e^{-jwcT}, the hold (1 - e^{-jwT}) / (jwT) and the sensor delays e^{-jw tau}: the
*emulation* approximation of the sampled-data loop (aliases of the plant above fs/2 dropped),
which is why the bound is compared with the exact eigenvalue bisection (``docs/robustness.md``).

Bound (Fan, Tits & Doyle 1991; Young, Newlin & Doyle 1995, the D-G scaling): mu(M) <= beta if
there are D > 0 and G = G^H, both commuting with the structure, with
M^H D M + j (G M - M^H G) - beta^2 D <= 0, converged per frequency by ``nanoscan.robust.mu_dg``
and certified there (the LMI recomputed at the returned D, G). The grid is screened with diagonal
D and G (a subset of the allowed scalings, so still an upper bound); then, where the peak can be,
with full Hermitian D and G on the repeated f1 block (``dg_bound_full``; ``scalings="full"``, the
default). The repeated block is where the diagonal set loses: on yong2009's D-K controller of the
f1 +-30 % box the diagonal bound peaks at 1.015 (1937 Hz), the full one at 0.690, equal to the
real-mu lower bound there to 1e-4, and at 1937 Hz it is 0.116 (the lower bound 0.115).

The grid. Real mu is non-zero only near the frequencies where a pole can cross, so a converged
bound on a plain grid misses the peak (``nanoscan.robust.crossings``). The grid therefore holds,
besides 300 log-spaced points, the exact crossing frequency of every ray of the box (each
parameter alone and each vertex, walked on the discrete loop) and the emulation model's crossing
along the same ray. The reported peak is the larger of the grid's bound and the exact lower bound
1/t_e of those rays, so 1/peak never exceeds a stability edge found along them; a ray stable to
the walk's end (scales 0.2 .. 5) caps the guaranteed box scale there. Points are screened: each
gets the Osborne-balanced sigma_max first, then the crossings are converged, then the others in
decreasing order of their screen, each stopped as soon as it is certified below the running peak.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nanoscan import progress
from nanoscan.robust.margins import response_function
from nanoscan.robust.crossings import Crossing, directions, emulation_crossing, ray_crossing
from nanoscan.errors import ConfigError
from nanoscan.robust.mu_dg import dg_bound, dg_bound_full, osborne, real_lower
from nanoscan.sim.loop import chain, controller_ss
from nanoscan.robust.vary import first_modes


@dataclass(frozen=True)
class MuResult:
    """Peak of the mu upper bound over the grid, the curves, and the structure used."""

    peak: float
    peak_hz: float
    freq_hz: np.ndarray
    upper: np.ndarray
    ranges: dict
    blocks: dict
    lower: np.ndarray | None = None
    converged: np.ndarray | None = None
    peak_lower: float = math.nan
    crossings: tuple = ()
    grid_peak: float = math.nan
    scalings: str = "full"

    @property
    def guaranteed_box_scale(self) -> float:
        """Return 1/peak, capped by the walk's end on any ray that stayed stable to it."""
        cap = min((c.t_checked for c in self.crossings), default=math.inf)
        return min((1.0 / self.peak) if self.peak > 0 else math.inf, cap)

    def to_dict(self) -> dict:
        """Return the JSON form (peak, peak_hz, the best lower bound, the ranges, the rays, the guaranteed box scale)."""
        return {"peak": self.peak, "peak_hz": self.peak_hz, "ranges": self.ranges, "blocks": self.blocks,
                "grid_peak": None if math.isnan(self.grid_peak) else self.grid_peak,
                "peak_lower": None if math.isnan(self.peak_lower) else self.peak_lower,
                "crossings": [c.to_dict() for c in self.crossings], "scalings": self.scalings,
                "guaranteed_box_scale": self.guaranteed_box_scale}


def uncertain_plant(stage, *, f1_range: float, gain_range: float):
    """Return (A, Bw, Bu, Cz, Dzw, Dzu, C, Dw, D, sizes) of the LFT in the module docstring.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    f1_range, gain_range : float
        r_f, r_g: the relative ranges that delta = +-1 stands for (0 drops that block).
    """
    ch = chain(stage)
    rows = [r for name in first_modes(stage) for pair in ch.mode_states.get(name, []) for r in pair] if f1_range else []
    n = ch.A.shape[0]
    nf, ng = len(rows), (2 if gain_range else 0)
    E = np.zeros((n, nf))
    E[rows, np.arange(nf)] = 1.0
    G = np.eye(2)[:, :ng]                     # w_g enters as u_p = u + w_g
    Bw = np.hstack([E, ch.B @ G])
    Cz = np.vstack([f1_range * ch.A[rows], np.zeros((ng, n))])
    Dzw = np.zeros((nf + ng, nf + ng))
    Dzw[:nf, nf:] = f1_range * ch.B[rows] @ G
    Dzu = np.vstack([f1_range * ch.B[rows], gain_range * np.eye(2)[:ng]])
    Dw = np.hstack([np.zeros((2, nf)), ch.D @ G])
    return ch.A, Bw, ch.B, Cz, Dzw, Dzu, ch.C, Dw, ch.D, ch.delay_s, {"f1": nf, "gain": ng}


def loop_m(stage, controller, *, f1_range: float = 0.1, gain_range: float = 0.1):
    """Return (m_at, blocks): m_at(freq_hz) -> M (n, k, k) of :func:`closed_loop_m`, the plant built once.

    For callers that evaluate M many times (the grid, the emulation crossings' bisections).
    """
    A, Bw, Bu, Cz, Dzw, Dzu, C, Dw, D, delay_s, blocks = uncertain_plant(stage, f1_range=f1_range, gain_range=gain_range)
    T = 1.0 / stage.fs_hz
    c = stage.converters.computation_delay_samples
    Kd_at = response_function(controller_ss(controller), stage.fs_hz)
    Bwu = np.hstack([Bw, Bu])
    n, k = A.shape[0], Bw.shape[1]

    def m_at(freq_hz) -> np.ndarray:
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        s = 2j * np.pi * f
        hold = np.where(f > 0, (1 - np.exp(-s * T)) / np.where(f > 0, s * T, 1.0), 1.0)
        R = np.linalg.solve(s[:, None, None] * np.eye(n) - A, np.broadcast_to(Bwu, (f.size,) + Bwu.shape))
        Pzw, Pzu = Cz @ R[:, :, :k] + Dzw, Cz @ R[:, :, k:] + Dzu
        sd = np.exp(-s[:, None] * delay_s[None, :])[:, :, None]             # the sensor delays
        Pvw, Pvu = sd * (C @ R[:, :, :k] + Dw), sd * (C @ R[:, :, k:] + D)
        Kc = Kd_at(f) * (np.exp(-s * c * T) * hold)[:, None, None]        # controller, computation delay, hold
        # u = -Kc v,  v = Pvw w + Pvu u  ->  u = -(I + Kc Pvu)^-1 Kc Pvw w
        U = -np.linalg.solve(np.eye(2) + Kc @ Pvu, Kc @ Pvw)
        return Pzw + Pzu @ U

    return m_at, blocks


def closed_loop_m(stage, controller, freq_hz, *, f1_range: float = 0.1, gain_range: float = 0.1):
    """Return (M, blocks): M (n, k, k) from w to z with the loop closed, per frequency [Hz]."""
    m_at, blocks = loop_m(stage, controller, f1_range=f1_range, gain_range=gain_range)
    return m_at(freq_hz), blocks


def mu_upper_dg(M: np.ndarray, start=None) -> tuple:
    """Return (beta, DGBound): the converged, certified D-G bound of one matrix (real scalar channels)."""
    r = dg_bound(M, start=start)
    return r.beta, r


def _screened_bounds(M: np.ndarray, param: np.ndarray, t, first=(), floor: float = 0.0) -> tuple:
    """Return (upper, converged, lower) over the frequencies of M (n, k, k).

    Every point first gets the complex-mu bound of its Osborne-balanced matrix (sigma_max, D only:
    a valid but loose upper bound). The points ``first`` (the crossings) are converged, then the
    others in decreasing order of their screen until the next screen is below the running peak;
    each of those stops as soon as it is certified below the running peak (``stop_below``), and
    counts as converged only if it did not stop there. ``floor`` starts the running peak.
    """
    n = M.shape[0]
    x = osborne(M)                             # every matrix balanced on its own, in one pass
    s = np.exp(x)
    upper = np.linalg.svd(s[:, :, None] * M / s[:, None, :], compute_uv=False)[:, 0]
    t.advance(n)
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
                     stop_below=0.0 if i in first else best, log_scale=x[i])
        upper[i], sol[i] = min(upper[i], r.beta), r
        conv[i] = i in first or upper[i] > best
        if conv[i]:
            lower[i] = real_lower(M[i], param).value
        best = max(best, upper[i])
    return upper, conv, lower, sol


def _refine_full(M: np.ndarray, param: np.ndarray, upper, conv, lower, sol: dict, t, floor: float = 0.0) -> None:
    """Lower ``upper`` (in place) by the full-block D-G bound wherever it could hold the peak.

    The points are taken in decreasing order of their diagonal bound until the next one is below
    the running peak, which starts at the best real-mu lower bound found (``floor``, ``lower``):
    the peak cannot be below it, so each point stops as soon as it is certified there. A point
    only screened so far (not in ``sol``) gets its diagonal bound first. ``conv`` and ``lower``
    follow the points that ran to convergence.
    """
    best = max([floor] + [float(v) for v in lower[np.isfinite(lower)]])
    for i in np.argsort(-upper):
        i = int(i)
        if upper[i] <= best:
            break
        start = sol.get(i)
        if start is None:
            start = dg_bound(M[i], rel_tol=1e-4, stop_below=best)
            upper[i] = min(upper[i], start.beta)
            if upper[i] <= best:
                continue
        r = dg_bound_full(M[i], param, start=start, rel_tol=1e-4, stop_below=best)
        upper[i] = min(upper[i], r.beta)
        conv[i] = upper[i] > best
        if conv[i] and not np.isfinite(lower[i]):
            lower[i] = real_lower(M[i], param).value
        best = max(best, upper[i], float(lower[i]) if np.isfinite(lower[i]) else 0.0)
        t.advance(0)


def _param_labels(blocks: dict) -> np.ndarray:
    """Return the real parameter of each channel: 0 for the repeated f1 block, 1, 2 the gains."""
    return np.array([0] * blocks["f1"] + list(range(1, 1 + blocks["gain"])))


def box_crossings(stage, controller, *, f1_range: float, gain_range: float, blocks: dict) -> tuple:
    """Return the :class:`~nanoscan.robust.crossings.Crossing` of every ray of the box (module docstring)."""
    active = tuple(p for p, on in ((0, blocks["f1"] > 0), (1, blocks["gain"] > 0), (2, blocks["gain"] > 0)) if on)
    r = (f1_range, gain_range, gain_range)
    ctrl = controller_ss(controller)
    return tuple(ray_crossing(stage, ctrl, v, r) for v in directions(active))


def _crossing_freqs(stage, m_at, crossings, param) -> np.ndarray:
    """Return the exact and the emulation crossing frequencies [Hz] of the rays that reached an edge."""
    out = []
    for c in crossings:
        if not math.isinf(c.t_edge) and 0 < c.freq_hz < 0.5 * stage.fs_hz:
            out += [c.freq_hz, emulation_crossing(m_at, param, c)]
    f = np.asarray([x for x in out if 0 < x < 0.5 * stage.fs_hz], dtype=float)
    return np.unique(np.round(f, 9))


def mu_bound(stage, controller, *, f1_range: float = 0.1, gain_range: float = 0.1, freq_hz=None,
             scalings: str = "full") -> MuResult:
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
    scalings : {"full", "diagonal"}
        ``"full"`` (default): full Hermitian D and G on the repeated f1 block where the peak can
        be (``mu_dg.dg_bound_full``), diagonal elsewhere; ``"diagonal"``: diagonal everywhere
        (the bound before issue 24's last step: looser, about 2x faster).

    Returns
    -------
    MuResult
        ``upper`` holds a certified bound at every frequency: converged (``converged``) wherever it
        could hold the peak, screened elsewhere; ``lower`` a real-mu lower bound where converged;
        ``peak`` = max(grid peak, 1/t_e of the rays), ``crossings`` the rays.
    """
    if scalings not in ("full", "diagonal"):
        raise ConfigError(f"scalings: must be 'full' or 'diagonal', got {scalings!r}")
    m_at, blocks = loop_m(stage, controller, f1_range=f1_range, gain_range=gain_range)
    param = _param_labels(blocks)
    cross = box_crossings(stage, controller, f1_range=f1_range, gain_range=gain_range, blocks=blocks)
    if freq_hz is None:
        fc = _crossing_freqs(stage, m_at, cross, param)
        f = np.unique(np.concatenate([np.geomspace(10.0, 0.4999 * stage.fs_hz, 300), fc]))
        first = np.searchsorted(f, fc)
    else:
        f, first = np.asarray(freq_hz, dtype=float), np.array([], int)
    M = m_at(f)
    with progress.task("mu upper bound", total=f.size + (41 if freq_hz is None else 0), unit="frequencies") as t:
        ub, conv, lb, sol = _screened_bounds(M, param, t, first=set(first.tolist()))
        if scalings == "full":
            _refine_full(M, param, ub, conv, lb, sol, t)
        if freq_hz is None:
            i = int(np.argmax(ub))
            fine = np.linspace(f[max(i - 1, 0)], f[min(i + 1, f.size - 1)], 41)
            Mf = m_at(fine)
            uf, cf, lf, sf = _screened_bounds(Mf, param, t, floor=float(ub.max()))
            if scalings == "full":
                _refine_full(Mf, param, uf, cf, lf, sf, t, floor=float(np.nanmax(np.append(lb, 0.0))))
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
                    crossings=cross, grid_peak=float(ub[i]), scalings=scalings)
