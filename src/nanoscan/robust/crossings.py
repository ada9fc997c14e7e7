"""Where the loop loses stability along rays of the mu box: the frequencies the mu grid must hold.

Real mu on a frequency grid is non-zero only near a frequency where a closed-loop pole can cross
the unit circle (for one real scalar, or a repeated one, it is non-zero at isolated frequencies
only: ``det(I - M delta) = 0`` needs a real eigenvalue of M). A converged upper bound follows it
down between those frequencies, so a plain grid misses the peak (yong2009's paper design, gains
+-10 % only: 0.0072 on a 341-point grid against >= 0.0905 at the gain edge x 2.106, 1686 Hz).

The rays: each parameter of the box alone (both signs) and every vertex direction. Along a ray
``v`` (normalised deltas, one per parameter: f1, X gain, Y gain) the stage is
``vary_stage(f1_scale=1 + r_f v_f t, gain_x_scale=1 + r_g v_x t, ...)``: the very parametrisation
of the LFT in ``nanoscan.robust.mu``. The walk is ``boundary``'s (steps of 0.03 in the largest
|log scale|, then bisection on the discrete loop's spectral radius, to 1e-9 in |log scale|: the full-block
bound of ``mu`` is tight enough that 1e-4 (``boundary``'s) put the ray's edge past the exact one,
random_stage(0)'s f1 edge by 6e-4 of t) up to scales 0.2 .. 5.
At the edge t_e the eigenvalue on the unit circle gives the *exact* crossing frequency; 1/t_e is
an exact lower bound of the sampled-data loop's mu over the box (a destabilising Delta in the
box scaled by t_e). The LFT of ``mu`` is the emulation approximation, whose crossing along the
same ray lies a little off: ``emulation_crossing`` finds it (the frequency where M diag(v) has
the real eigenvalue nearest 1/t_e), and the mu grid holds both.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from nanoscan.robust.boundary import RHO_STABLE, _edge
from nanoscan.robust.vary import vary_stage
from nanoscan.sim.loop import closed_loop_a, discrete_plant

PARAM_NAMES = ("f1_scale", "gain_x_scale", "gain_y_scale")
U_MAX = math.log(5.0)          # the walk stops at scales 0.2 .. 5 (the f1 bracket of ``boundary``)
EDGE_TOL = 1e-9                # bisection tolerance in |log scale| (module docstring)


@dataclass(frozen=True)
class Crossing:
    """One ray of the box: direction (per parameter label), edge t (inf: stable to the walk's end), frequency."""

    direction: tuple
    t_edge: float
    t_checked: float
    freq_hz: float

    def to_dict(self) -> dict:
        """Return the JSON form."""
        return {"direction": list(self.direction), "t_edge": None if math.isinf(self.t_edge) else self.t_edge,
                "t_checked": self.t_checked, "freq_hz": None if math.isnan(self.freq_hz) else self.freq_hz}


def directions(active: tuple) -> list:
    """Return the rays: each active label alone (+ and -), then every vertex (if two or more are active)."""
    out = []
    for p in active:
        for s in (1.0, -1.0):
            v = [0.0] * len(PARAM_NAMES)
            v[p] = s
            out.append(tuple(v))
    if len(active) >= 2:
        for signs in itertools.product((1.0, -1.0), repeat=len(active)):
            v = [0.0] * len(PARAM_NAMES)
            for p, s in zip(active, signs):
                v[p] = s
            out.append(tuple(v))
    return out


def _t_of_u(u: float, v: tuple, r: tuple) -> float:
    """Return the ray parameter t at which the largest |log scale| over the parameters is u."""
    ts = [((math.exp(u) - 1.0) if vp > 0 else (1.0 - math.exp(-u))) / (rp * abs(vp))
          for vp, rp in zip(v, r) if vp != 0 and rp > 0]
    return min(ts)


def _values(v: tuple, r: tuple, t: float) -> dict:
    return {name: 1.0 + rp * vp * t for name, vp, rp in zip(PARAM_NAMES, v, r) if vp != 0 and rp > 0}


def _eigs(stage, ctrl, values: dict) -> np.ndarray:
    return np.linalg.eigvals(closed_loop_a(discrete_plant(vary_stage(stage, **values)), ctrl))


def ray_crossing(stage, ctrl, v: tuple, r: tuple) -> Crossing:
    """Return the :class:`Crossing` of ray ``v`` (ranges ``r`` per label) of ``ctrl`` (controller_ss) on ``stage``."""
    at = lambda u: float(np.max(np.abs(_eigs(stage, ctrl, _values(v, r, _t_of_u(u, v, r)))))) < RHO_STABLE  # noqa: E731
    u_e, limited = _edge(at, 0.0, U_MAX, 0.03, False, EDGE_TOL)
    if limited:
        return Crossing(v, math.inf, _t_of_u(U_MAX, v, r), math.nan)
    lam = _eigs(stage, ctrl, _values(v, r, _t_of_u(u_e + 1e-4, v, r)))
    z = lam[np.argmax(np.abs(lam))]
    return Crossing(v, _t_of_u(u_e, v, r), _t_of_u(u_e, v, r), abs(math.atan2(z.imag, z.real)) * stage.fs_hz / (2 * math.pi))


def emulation_crossing(m_at, labels: np.ndarray, c: Crossing, *, span: float = 0.04, n: int = 33) -> float:
    """Return the frequency [Hz] near ``c.freq_hz`` where M(f) diag(v) has a real eigenvalue near 1/t_e.

    ``m_at(freq_hz array) -> (n, k, k)`` gives the LFT's M; ``labels`` the parameter label of
    each channel. Falls back to ``c.freq_hz`` when no sign change of the imaginary part is found.
    """
    if math.isinf(c.t_edge) or not c.freq_hz > 0:
        return math.nan
    scale = np.asarray(c.direction)[labels]
    target = 1.0 / c.t_edge

    def im(f):
        lam = np.linalg.eigvals(m_at(np.atleast_1d(f)) * scale[None, None, :])
        j = np.argmin(np.abs(lam - target), axis=1)
        return lam[np.arange(lam.shape[0]), j].imag

    f = c.freq_hz * np.linspace(1 - span, 1 + span, n)
    g = im(f)
    k = np.nonzero(np.diff(np.signbit(g)))[0]
    if k.size == 0:
        return c.freq_hz
    k = int(k[np.argmin(np.abs(f[k] - c.freq_hz))])
    a, b, ga = f[k], f[k + 1], g[k]
    for _ in range(40):
        mid = 0.5 * (a + b)
        gm = im(mid)[0]
        if np.signbit(gm) == np.signbit(ga):
            a, ga = mid, gm
        else:
            b = mid
        if b - a < 1e-9 * mid:
            break
    return 0.5 * (a + b)
