"""The float32 error bound of the exported modal delta-form step.

A first-order running error bound (Wilkinson's running error analysis, Higham, *Accuracy
and Stability of Numerical Algorithms*, ch. 3) evaluated along the float64 trajectory:

* every dot product of m terms with float32-rounded coefficients has error at most
  ``gamma_{m+1} * sum |term|`` with ``gamma_m = m u / (1 - m u)``, ``u = 2^-24``;
* the float32 inputs r, v (rounded from double) and ``e = r - v`` add ``u (|r| + |v| + |e|)``;
* the compensated accumulation ``x + dx`` adds at most ``2 u |dx|`` to the state and the
  uncompensated read of ``x`` at most ``u |x|`` to the output;
* an error injected into block b at sample k reaches the output at sample k + 1 + m
  through ``C_b A_b^m``, and ``||A_b^m||_2 = |z_b|^m`` exactly for a 1x1 block and for a
  2x2 block ``[[s, w], [-w, s]]`` (a scaled rotation). So the accumulated error of block b
  is the scalar recursion ``acc[k+1] = |z_b| acc[k] + eps_b[k]``.

The bound holds to first order in u (terms in u^2 dropped) while no output saturates.
For an integrator (|z| = 1) the accumulated error grows with time; in closed loop the
feedback removes it like any other disturbance at the integrator.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal as sps

U32 = 2.0 ** -24


def _gamma(m: int) -> float:
    return m * U32 / (1.0 - m * U32)


def linear_trajectory(real, e):
    """Return (x, y): float64 states (N, n) before each step and linear outputs (N, 2)."""
    e = np.asarray(e, float)
    N = e.shape[0]
    n = real.n
    if n == 0:
        return np.zeros((N, 0)), e @ real.D.T
    A = real.Ad + np.eye(n)
    _, y, x = sps.dlsim((A, real.B, real.C, real.D, 1.0 / real.fs_hz), e)
    return x, y


def running_error_bound(real, r, v) -> np.ndarray:
    """Return the (N, 2) first-order bound [V] on |u_float32 - u_exact| for inputs r, v (N, 2)."""
    r = np.asarray(r, float)
    v = np.asarray(v, float)
    e = r - v
    de = U32 * (np.abs(r) + np.abs(v) + np.abs(e))
    X, Y = linear_trajectory(real, e)
    N, n = X.shape
    Ad, B, C, D = real.Ad, real.B, real.C, real.D
    absX, absE = np.abs(X), np.abs(e)
    dX = X @ Ad.T + e @ B.T
    bound = np.zeros((N, 2))
    for b in real.blocks:
        sl = slice(b.start, b.start + b.size)
        nb = int(np.count_nonzero(np.any(B[sl] != 0, axis=0)))
        g = _gamma(b.size + nb + 1)
        eps = (g * (absX[:, sl] @ np.abs(Ad[sl, sl]).T + absE @ np.abs(B[sl]).T)
               + de @ np.abs(B[sl]).T + 2.0 * U32 * np.abs(dX[:, sl]))
        eps_b = np.sqrt(np.sum(eps ** 2, axis=1))
        Ab = Ad[sl, sl] + np.eye(b.size)
        rho = float(np.linalg.norm(Ab, 2)) if b.size > 2 or not _is_scaled_rotation(Ab) else float(abs(b.poles[0]))
        acc = sps.lfilter([0.0, 1.0], [1.0, -rho], eps_b)   # acc[k] = sum_{j<k} rho^(k-1-j) eps_b[j]
        bound += np.outer(acc, np.linalg.norm(C[:, sl], axis=1))
    for j in range(2):
        nterms = int(np.count_nonzero(C[j])) + int(np.count_nonzero(D[j]))
        g = _gamma(nterms + 1)
        mag = absX @ np.abs(C[j]) + absE @ np.abs(D[j])
        bound[:, j] += g * mag + de @ np.abs(D[j]) + U32 * (absX @ np.abs(C[j])) + U32 * np.abs(Y[:, j])
    return bound


def _is_scaled_rotation(M) -> bool:
    if M.shape == (1, 1):
        return True
    return M.shape == (2, 2) and M[0, 0] == M[1, 1] and M[0, 1] == -M[1, 0]


@dataclass(frozen=True)
class FloatErrorBound:
    """The float32 bound for a reference scenario, and the poles' float32 displacement."""

    bound_v: tuple            # max over the scenario of the bound per output [V]
    range_v: tuple            # output range per axis [V]
    scenario: str
    max_pole_shift_hz: float  # largest continuous-equivalent pole displacement from float32 rounding

    @property
    def relative(self) -> float:
        """Largest bound as a fraction of the output range."""
        return max(b / r for b, r in zip(self.bound_v, self.range_v))

    def lines(self) -> list:
        """Return the header-comment lines describing the bound."""
        return [
            "float32 error bound (first-order running error analysis, see nanoscan.export.bounds):",
            f"  {self.scenario}:",
            f"  |u32 - u_exact| <= {self.bound_v[0]:.3g} V (x), {self.bound_v[1]:.3g} V (y)"
            f" = {self.relative:.2e} of the output range",
            f"  largest pole displacement from rounding the coefficients to float32: {self.max_pole_shift_hz:.3g} Hz",
        ]


def pole_shift_hz(real) -> float:
    """Return the largest displacement [Hz] of a pole when the block coefficients are rounded to float32."""
    worst = 0.0
    for b in real.blocks:
        sl = slice(b.start, b.start + b.size)
        Ab = real.Ad[sl, sl]
        q = Ab.astype(np.float32).astype(float)
        z0 = np.sort_complex(np.linalg.eigvals(Ab + np.eye(b.size)))
        z1 = np.sort_complex(np.linalg.eigvals(q + np.eye(b.size)))
        with np.errstate(divide="ignore"):
            s0 = np.log(z0.astype(complex)) * real.fs_hz
            s1 = np.log(z1.astype(complex)) * real.fs_hz
        d = np.abs(s1 - s0) / (2 * np.pi)
        d = d[np.isfinite(d)]
        if d.size:
            worst = max(worst, float(d.max()))
    return worst


def float32_error_bound(real, u_min, u_max, *, seconds: float = 1.0, seed: int = 3) -> FloatErrorBound:
    """Return the ``FloatErrorBound`` for a reference scenario.

    Scenario: white random r and v for ``seconds``, scaled so that the linear output peaks
    at 80 % of the smaller output limit (the same rule as the exported test vectors).
    """
    N = max(16, int(round(seconds * real.fs_hz)))
    rng = np.random.default_rng(seed)
    r = rng.standard_normal((N, 2))
    v = rng.standard_normal((N, 2))
    _, y = linear_trajectory(real, r - v)
    peak = np.max(np.abs(y), axis=0)
    room = 0.8 * np.minimum(np.abs(np.asarray(u_min)), np.abs(np.asarray(u_max)))
    scale = float(np.min(np.where(peak > 0, room / np.where(peak > 0, peak, 1.0), 1.0)))
    bound = running_error_bound(real, r * scale, v * scale)
    rng_v = tuple(float(h - l) for h, l in zip(u_max, u_min))
    return FloatErrorBound(bound_v=tuple(float(b) for b in bound.max(axis=0)), range_v=rng_v,
                           scenario=f"white r, v over {seconds:g} s ({N} samples), linear output peak 80 % of the limit",
                           max_pole_shift_hz=pole_shift_hz(real))
