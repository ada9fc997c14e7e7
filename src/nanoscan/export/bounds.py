"""The float32 error bound of the exported modal delta-form step.

A first-order running error bound (Wilkinson's running error analysis, Higham, *Accuracy
and Stability of Numerical Algorithms*, ch. 3) evaluated along the float64 trajectory:

* every dot product of m terms with float32-rounded coefficients has error at most
  ``gamma_{m+1} * sum |term|`` with ``gamma_m = m u / (1 - m u)``, ``u = 2^-24``;
* the float32 inputs r, v (rounded from double) and ``e = r - v`` add ``u (|r| + |v| + |e|)``;
* the compensated accumulation ``x + dx`` adds at most ``2 u |dx|`` to the state and the
  uncompensated read of ``x`` at most ``u |x|`` to the output;
* an error vector injected into block b at sample k reaches output j at sample k + 1 + m
  through ``C_jb A_b^m``, so output j's share is ``sum_k ||C_jb A_b^m||_2 eps_b[k]``
  (a convolution; ``||C_jb A_b^m|| = |C_jb| |z_b|^m`` exactly for a 1x1 block and for a
  2x2 block ``[[s, w], [-w, s]]``, a scaled rotation; other blocks are powered out).

The bound holds to first order in u (terms in u^2 dropped) while no output saturates.
For an integrator (|z| = 1) the accumulated error grows with time; in closed loop the
feedback removes it like any other disturbance at the integrator.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal as sps
from nanoscan.errors import ArgumentError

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


def running_error_bound(real, r, v, *, part: str = "all", trajectory=None) -> np.ndarray:
    """Return the (N, 2) first-order bound [V] on |u_float32 - u_exact| for inputs r, v (N, 2).

    Parameters
    ----------
    real : Realization
        The exported modal realization.
    r, v : array_like, shape (N, 2)
        Reference and sensor readings [V] (linear region: no saturation).
    part : {"all", "stable", "integrators"}
        "stable": the output rounding and the blocks without integrator states; "integrators":
        the blocks holding integrator states (the share that grows with time).
    trajectory : tuple, optional
        The (x, y) of ``linear_trajectory(real, r - v)`` when already computed.

    Returns
    -------
    ndarray, shape (N, 2)
        The bound per sample and output [V].

    Raises
    ------
    ValueError
        An unknown ``part``.
    """
    if part not in ("all", "stable", "integrators"):
        raise ArgumentError(f"part must be 'all', 'stable' or 'integrators'; got {part!r}")
    r = np.asarray(r, float)
    v = np.asarray(v, float)
    e = r - v
    de = U32 * (np.abs(r) + np.abs(v) + np.abs(e))
    X, Y = linear_trajectory(real, e) if trajectory is None else trajectory
    N, n = X.shape
    Ad, B, C, D = real.Ad, real.B, real.C, real.D
    absX, absE = np.abs(X), np.abs(e)
    dX = X @ Ad.T + e @ B.T
    bound = np.zeros((N, 2))
    for b in real.blocks:
        if (part == "stable" and b.integrator) or (part == "integrators" and not b.integrator):
            continue
        sl = slice(b.start, b.start + b.size)
        nb = int(np.count_nonzero(np.any(B[sl] != 0, axis=0)))
        g = _gamma(b.size + nb + 1)
        eps = (g * (absX[:, sl] @ np.abs(Ad[sl, sl]).T + absE @ np.abs(B[sl]).T)
               + de @ np.abs(B[sl]).T + 2.0 * U32 * np.abs(dX[:, sl]))
        eps_b = np.sqrt(np.sum(eps ** 2, axis=1))
        # g_j[m] = ||C_jb A_b^m||_2: the largest output j error from a unit error vector in
        # block b m samples earlier (exactly |C_jb| |z|^m for 1x1 and scaled-rotation blocks)
        Ab = Ad[sl, sl] + np.eye(b.size)
        g = np.empty((N, 2))
        row = C[:, sl].copy()
        if _is_scaled_rotation(Ab):
            rho = float(abs(b.poles[0]))
            with np.errstate(under="ignore"):
                g[:] = np.linalg.norm(row, axis=1)[None, :] * rho ** np.arange(N)[:, None]
        else:
            # rows C_b A_b^m for m = 0..N-1 by doubling: R[k:2k] = R[0:k] A_b^k
            R = row[None, :, :]                       # (m, 2, size)
            P = Ab.copy()
            while R.shape[0] < N:
                R = np.concatenate([R, R @ P], axis=0)
                P = P @ P
            g[:] = np.linalg.norm(R[:N], axis=2)
        for j in range(2):
            acc = sps.fftconvolve(eps_b, g[:, j])[:N] if N > 1 else np.zeros(1)
            bound[1:, j] += np.maximum(acc[:-1], 0.0)      # an error at sample k shows from k + 1 on
    for j in range(2 if part != "integrators" else 0):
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
    """The float32 bound for a reference scenario, split into its stable and integrator shares."""

    bound_v: tuple            # max over the scenario of the whole bound per output [V]
    stable_v: tuple           # output rounding + blocks without integrators [V]
    integrator_v: tuple       # blocks with integrator states, at the end of the scenario [V]
    range_v: tuple            # output range per axis [V]
    scenario: str
    seconds: float
    max_pole_shift_hz: float  # largest continuous-equivalent pole displacement from float32 rounding

    @property
    def relative(self) -> float:
        """Largest whole bound as a fraction of the output range."""
        return max(b / r for b, r in zip(self.bound_v, self.range_v))

    @property
    def stable_relative(self) -> float:
        """Largest stable-part bound as a fraction of the output range."""
        return max(b / r for b, r in zip(self.stable_v, self.range_v))

    def lines(self) -> list:
        """Return the header-comment lines describing the bound."""
        return [
            "float32 error bound (first-order running error analysis, see nanoscan.export.bounds):",
            f"  {self.scenario}:",
            f"  |u32 - u_exact| <= {self.bound_v[0]:.3g} V (x), {self.bound_v[1]:.3g} V (y)"
            f" = {self.relative:.2e} of the output range, of which",
            f"  stable modes and output rounding {self.stable_v[0]:.3g} V (x), {self.stable_v[1]:.3g} V (y)"
            f" = {self.stable_relative:.2e} of the range, and the",
            f"  integrators' open-loop accumulation {self.integrator_v[0]:.3g} V (x), {self.integrator_v[1]:.3g} V (y)"
            f" after {self.seconds:g} s (worst case, linear in time; the feedback removes it in closed loop)",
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

    Parameters
    ----------
    real : Realization
        The exported modal realization.
    u_min, u_max : sequence of 2 floats
        Output limits [V].
    seconds : float
        Length of the scenario [s].
    seed : int
        Seed of the random inputs.

    Returns
    -------
    FloatErrorBound
        Worst bound per output [V], its stable and integrator shares, the output ranges.
    """
    N = max(16, int(round(seconds * real.fs_hz)))
    rng = np.random.default_rng(seed)
    r = rng.standard_normal((N, 2))
    v = rng.standard_normal((N, 2))
    _, y = linear_trajectory(real, r - v)
    peak = np.max(np.abs(y), axis=0)
    room = 0.8 * np.minimum(np.abs(np.asarray(u_min)), np.abs(np.asarray(u_max)))
    scale = float(np.min(np.where(peak > 0, room / np.where(peak > 0, peak, 1.0), 1.0)))
    r, v = r * scale, v * scale
    traj = linear_trajectory(real, r - v)
    stable = running_error_bound(real, r, v, part="stable", trajectory=traj)
    integ = running_error_bound(real, r, v, part="integrators", trajectory=traj)
    bound = stable + integ
    rng_v = tuple(float(h - l) for h, l in zip(u_max, u_min))
    return FloatErrorBound(bound_v=tuple(float(b) for b in bound.max(axis=0)),
                           stable_v=tuple(float(b) for b in stable.max(axis=0)),
                           integrator_v=tuple(float(b) for b in integ[-1]), range_v=rng_v,
                           scenario=f"white r, v over {seconds:g} s ({N} samples), linear output peak 80 % of the limit",
                           seconds=float(seconds), max_pole_shift_hz=pole_shift_hz(real))
