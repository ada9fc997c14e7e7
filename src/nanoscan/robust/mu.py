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
M^H D M + j (G M - M^H G) - beta^2 D <= 0. Here D and G are diagonal (a subset of the allowed
scalings, so still an upper bound), beta^2 = min over (log D, G) of the largest generalized
eigenvalue of (M^H D M + j (G M - M^H G), D), found by L-BFGS with the analytic gradient.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize

from nanoscan import progress
from nanoscan.robust.margins import freq_response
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

    def to_dict(self) -> dict:
        """Return the JSON form (peak, peak_hz, the normalisation ranges, the guaranteed box scale 1/peak)."""
        return {"peak": self.peak, "peak_hz": self.peak_hz, "ranges": self.ranges, "blocks": self.blocks,
                "guaranteed_box_scale": (1.0 / self.peak) if self.peak > 0 else math.inf}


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


def closed_loop_m(stage, controller, freq_hz, *, f1_range: float = 0.1, gain_range: float = 0.1):
    """Return (M, blocks): M (n, k, k) from w to z with the loop closed, per frequency [Hz]."""
    A, Bw, Bu, Cz, Dzw, Dzu, C, Dw, D, delay_s, blocks = uncertain_plant(stage, f1_range=f1_range, gain_range=gain_range)
    f = np.asarray(freq_hz, dtype=float)
    s = 2j * np.pi * f
    T = 1.0 / stage.fs
    c = stage.converters.computation_delay_samples
    Kd = freq_response(controller_ss(controller), f, stage.fs)
    hold = np.where(f > 0, (1 - np.exp(-s * T)) / np.where(f > 0, s * T, 1.0), 1.0)
    out = []
    n = A.shape[0]
    for i, si in enumerate(s):
        R = np.linalg.solve(si * np.eye(n) - A, np.hstack([Bw, Bu]))
        k = Bw.shape[1]
        Pzw, Pzu = Cz @ R[:, :k] + Dzw, Cz @ R[:, k:] + Dzu
        Sd = np.diag(np.exp(-si * delay_s))
        Pvw, Pvu = Sd @ (C @ R[:, :k] + Dw), Sd @ (C @ R[:, k:] + D)
        Kc = Kd[i] * np.exp(-si * c * T) * hold[i]        # controller, computation delay, hold
        # u = -Kc v,  v = Pvw w + Pvu u  ->  u = -(I + Kc Pvu)^-1 Kc Pvw w
        U = -np.linalg.solve(np.eye(2) + Kc @ Pvu, Kc @ Pvw)
        out.append(Pzw + Pzu @ U)
    return np.array(out), blocks


def _dg_value(p: np.ndarray, M: np.ndarray, X0: np.ndarray):
    """Return (lambda_max, gradient) of the generalized eigenproblem of the D-G bound."""
    k = M.shape[0]
    x, g = p[:k], p[k:]
    d = np.exp(x)
    DM = d[:, None] * M
    X = M.conj().T @ DM + 1j * (g[:, None] * M - M.conj().T * g[None, :])
    X = 0.5 * (X + X.conj().T)
    lam, V = sla.eigh(X, np.diag(d), subset_by_index=[k - 1, k - 1])
    v = V[:, 0]                               # normalised v^H D v = 1
    Mv = M @ v
    grad_x = d * (np.abs(Mv) ** 2 - lam[0] * np.abs(v) ** 2)
    grad_g = -2.0 * np.imag(np.conj(v) * Mv)
    return float(lam[0]), np.concatenate([grad_x, grad_g])


def mu_upper_dg(M: np.ndarray, start: np.ndarray | None = None) -> tuple:
    """Return (upper bound of mu for real scalar blocks, optimal scaling parameters) of one matrix ``M``.

    Parameters
    ----------
    M : (k, k) complex array
    start : array, optional
        Initial [log D, G] (length 2k), e.g. the previous frequency's optimum.

    Returns
    -------
    tuple
        (beta, p): beta >= mu(M) for any real diagonal (repeated or not) uncertainty.
    """
    k = M.shape[0]
    p0 = np.zeros(2 * k) if start is None else np.asarray(start, dtype=float)
    bounds = [(-25.0, 25.0)] * k + [(-1e4, 1e4)] * k
    res = minimize(_dg_value, p0, args=(M, None), jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": 200, "ftol": 1e-10, "gtol": 1e-9})
    lam = min(res.fun, _dg_value(p0, M, None)[0])
    smax = float(np.linalg.norm(M, 2))
    return min(math.sqrt(max(lam, 0.0)), smax), res.x


def mu_bound(stage, controller, *, f1_range: float = 0.1, gain_range: float = 0.1, freq_hz=None) -> MuResult:
    """Return the :class:`MuResult` of the D-G upper bound over a frequency grid.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.controller.Controller
    f1_range, gain_range : float
        Relative ranges of the first-mode frequency and input gains that delta = +-1 stands for
        (default +-10 %); mu < 1 means robust stability over that box, 1/mu scales the box to the
        largest one the bound guarantees.
    freq_hz : array, optional
        Grid [Hz] (default 300 log-spaced points from 10 Hz to fs/2, refined around the peak).

    Returns
    -------
    MuResult
    """
    f = np.geomspace(10.0, 0.4999 * stage.fs, 300) if freq_hz is None else np.asarray(freq_hz, dtype=float)
    M, blocks = closed_loop_m(stage, controller, f, f1_range=f1_range, gain_range=gain_range)
    ub = np.zeros(f.size)
    p = None
    with progress.task("mu upper bound", total=f.size + (41 if freq_hz is None else 0), unit="frequencies") as t:
        for i in range(f.size):
            ub[i], p = mu_upper_dg(M[i], p)
            t.advance()
        i = int(np.argmax(ub))
        if freq_hz is None:
            fine = np.linspace(f[max(i - 1, 0)], f[min(i + 1, f.size - 1)], 41)
            Mf, _ = closed_loop_m(stage, controller, fine, f1_range=f1_range, gain_range=gain_range)
            uf = np.zeros(fine.size)
            for j, Mk in enumerate(Mf):
                uf[j] = mu_upper_dg(Mk, p)[0]
                t.advance()
    if freq_hz is None:
        f, ub = np.concatenate([f, fine]), np.concatenate([ub, uf])
        order = np.argsort(f)
        f, ub = f[order], ub[order]
        i = int(np.argmax(ub))
    return MuResult(peak=float(ub[i]), peak_hz=float(f[i]), freq_hz=f, upper=ub,
                    ranges={"f1_scale": f1_range, "gain_scale": gain_range}, blocks=blocks)
