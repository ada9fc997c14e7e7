"""Disk margins (Seiler, Packard & Gahinet 2020) and classical margins of the 2x2 digital loop.

Symmetric disk (skew sigma = 0): a loop tolerates every simultaneous gain-and-phase change
f = (1 + delta alpha/2) / (1 - delta alpha/2), |delta| < 1, with alpha < 1 / ||S - I/2||_inf for
one loop. For the 2x2 loop, the *multiloop* margin lets both channels vary independently at once
(f = diag(f_1, f_2)): alpha = 1 / max_w mu(S - I/2) over diagonal complex perturbations; for two
1x1 complex blocks the D-scaling bound min_d sigma_max(D M D^-1) equals mu exactly. The
*loop-at-a-time* margin varies one channel, the other closed: alpha_i = 1 / max_w |S_ii - 1/2|.
The disk gives gain margin (1 + alpha/2) / (1 - alpha/2) (both ways, in dB) and phase margin
2 atan(alpha/2). S = (I + K P)^-1 at the plant input, (I + P K)^-1 at the plant output, on the
discrete loop of ``nanoscan.sim.loop`` at z = e^{j w T}, over a grid to fs/2.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nanoscan.design.verification import disk_gain_db
from nanoscan.sim.loop import controller_ss, discrete_plant


@dataclass(frozen=True)
class DiskMargin:
    """A symmetric disk margin: alpha, the gain margin [dB], phase margin [deg], worst frequency [Hz]."""

    alpha: float
    gain_db: float
    phase_deg: float
    freq_hz: float

    def to_dict(self) -> dict:
        """Return the JSON form."""
        return {"alpha": self.alpha, "gain_db": self.gain_db, "phase_deg": self.phase_deg, "freq_hz": self.freq_hz}


def disk_from_alpha(alpha: float, freq_hz: float = math.nan) -> DiskMargin:
    """Return the :class:`DiskMargin` of a symmetric disk of size ``alpha`` (>= 2: unbounded gain margin)."""
    return DiskMargin(alpha, disk_gain_db(alpha), math.degrees(2 * math.atan(alpha / 2)), freq_hz)


def freq_response(sys, freq_hz, fs_hz: float) -> np.ndarray:
    """Return the (n, p, m) response of a discrete (A, B, C, D) at z = e^{j 2 pi f / fs_hz}."""
    return response_function(sys, fs_hz)(freq_hz)


def response_function(sys, fs_hz: float):
    """Return freq_hz -> the (n, p, m) response of :func:`freq_response`, its factorisation done once."""
    A, B, C, D = sys
    # One eigen-decomposition (diagonalizable in practice) instead of a solve per frequency;
    # fall back to direct solves when the eigenvectors are ill-conditioned.
    lam, V = np.linalg.eig(A)
    n = A.shape[0]
    if np.linalg.cond(V) < 1e8:
        Bt = np.linalg.solve(V, B)
        Ct = C @ V

        def at(freq_hz):
            z = np.exp(2j * np.pi * np.asarray(freq_hz, dtype=float) / fs_hz)
            return np.einsum("pk,nk,km->npm", Ct, 1.0 / (z[:, None] - lam[None, :]), Bt) + D[None]
        return at

    def at_solved(freq_hz):
        z = np.exp(2j * np.pi * np.asarray(freq_hz, dtype=float) / fs_hz)
        return np.array([C @ np.linalg.solve(zi * np.eye(n) - A, B) + D for zi in z])
    return at_solved


def frequency_grid(fs_hz: float, n: int = 4000) -> np.ndarray:
    """Return a log grid from 1 Hz (or fs/1e5) to just below fs/2 [Hz]."""
    return np.geomspace(min(1.0, fs_hz / 1e5), 0.4999 * fs_hz, n)


def mu_diag2(M: np.ndarray) -> np.ndarray:
    """Return mu of each (n, 2, 2) matrix over two 1x1 complex blocks (= min_d sigma_max(D M D^-1))."""
    def smax(x):
        d = np.exp(x)[:, None]
        Ms = M.copy()
        Ms[:, 0, 1] = M[:, 0, 1] * d[:, 0]
        Ms[:, 1, 0] = M[:, 1, 0] / d[:, 0]
        return np.linalg.svd(Ms, compute_uv=False)[:, 0]

    xs = np.linspace(-12, 12, 49)
    vals = np.array([smax(np.full(M.shape[0], x)) for x in xs])
    best = xs[np.argmin(vals, axis=0)]
    lo, hi = best - 0.5, best + 0.5
    g = (math.sqrt(5) - 1) / 2
    for _ in range(40):   # golden section on the convex function of log d
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        left = smax(a) < smax(b)
        hi = np.where(left, b, hi)
        lo = np.where(left, lo, a)
    return np.minimum(smax(0.5 * (lo + hi)), vals.min(axis=0))


def sensitivities(stage, controller, freq_hz) -> dict:
    """Return S at the plant input and output, each (n, 2, 2), on the grid ``freq_hz`` [Hz]."""
    P = freq_response(discrete_plant(stage), freq_hz, stage.fs_hz)
    K = freq_response(controller_ss(controller), freq_hz, stage.fs_hz)
    eye = np.eye(2)[None]
    return {"input": np.linalg.inv(eye + K @ P), "output": np.linalg.inv(eye + P @ K)}


def _peak(values: np.ndarray, freq_hz: np.ndarray) -> tuple:
    i = int(np.argmax(values))
    return float(values[i]), float(freq_hz[i])


def _refined_peak(fn, freq_hz: np.ndarray) -> tuple:
    """Return (peak, f_peak) of ``fn(freq) -> (n,)`` on the grid, refined around the grid's peak."""
    vals = fn(freq_hz)
    i = int(np.argmax(vals))
    lo, hi = freq_hz[max(i - 1, 0)], freq_hz[min(i + 1, freq_hz.size - 1)]
    fine = np.linspace(lo, hi, 201)
    v2 = fn(fine)
    j = int(np.argmax(v2))
    return (float(v2[j]), float(fine[j])) if v2[j] > vals[i] else (float(vals[i]), float(freq_hz[i]))


def disk_margins(stage, controller, *, freq_hz=None) -> dict:
    """Return the multiloop and loop-at-a-time disk margins at the plant input and output.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.formats.Controller
    freq_hz : array, optional
        Frequency grid [Hz] (default :func:`frequency_grid`); the peak is refined around its
        grid point.

    Returns
    -------
    dict
        ``{"input": {"multiloop": DiskMargin, "loop_at_a_time": {"x": DiskMargin, "y": ...}},
        "output": {...}}``.
    """
    f = frequency_grid(stage.fs_hz) if freq_hz is None else np.asarray(freq_hz, dtype=float)
    out = {}
    for side in ("input", "output"):
        def mu_of(fr, side=side):
            return mu_diag2(sensitivities(stage, controller, fr)[side] - 0.5 * np.eye(2)[None])

        peak, fp = _refined_peak(mu_of, f)
        lat = {}
        for i, ax in enumerate(("x", "y")):
            def mag(fr, side=side, i=i):
                return np.abs(sensitivities(stage, controller, fr)[side][:, i, i] - 0.5)

            p_i, f_i = _refined_peak(mag, f)
            lat[ax] = disk_from_alpha(1.0 / p_i, f_i)
        out[side] = {"multiloop": disk_from_alpha(1.0 / peak, fp), "loop_at_a_time": lat}
    return out


def classical_margins(stage, controller, *, freq_hz=None) -> dict:
    """Return loop-at-a-time gain and phase margins (the other loop closed) at the plant input.

    Parameters
    ----------
    stage, controller, freq_hz
        As :func:`disk_margins`.

    Returns
    -------
    dict
        Per axis: ``gain_margin_db`` (the smallest |dB| gain change to a -1 crossing),
        ``phase_margin_deg`` (smallest over the unity-gain crossings) and their frequencies [Hz].
    """
    f = frequency_grid(stage.fs_hz) if freq_hz is None else np.asarray(freq_hz, dtype=float)
    S = sensitivities(stage, controller, f)["input"]
    out = {}
    for i, ax in enumerate(("x", "y")):
        loop = 1.0 / S[:, i, i] - 1.0          # the SISO loop seen by channel i, the other closed
        mag, ph = np.abs(loop), np.angle(loop)
        gm, gm_f, pm, pm_f = math.inf, math.nan, math.inf, math.nan
        for k in np.nonzero(np.diff(np.signbit(loop.imag)))[0]:
            if loop.real[k] < 0:
                g = abs(20 * math.log10(mag[k]))
                if g < gm:
                    gm, gm_f = g, float(f[k])
        for k in np.nonzero(np.diff(np.signbit(mag - 1.0)))[0]:
            p = abs(math.degrees(math.remainder(ph[k] - math.pi, 2 * math.pi)))
            if p < pm:
                pm, pm_f = p, float(f[k])
        out[ax] = {"gain_margin_db": gm, "gain_margin_hz": gm_f, "phase_margin_deg": pm, "phase_margin_hz": pm_f}
    return out
