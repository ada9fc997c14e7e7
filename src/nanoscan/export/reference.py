"""A Python model of the generated step, sample by sample (saturation and anti-windup included).

It is the source of the expected outputs in the exported test vectors and the oracle for
the anti-windup tests. In the linear region (no saturation) it equals the design's own
discrete controller, which the equivalence tests check independently with scipy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReferenceRun:
    """Outputs ``u`` (N, 2) [V], saturation masks ``sat`` (N,) and the final state ``x``."""

    u: np.ndarray
    sat: np.ndarray
    x: np.ndarray


def run_reference(real, r, v, u_min, u_max, x0=None) -> ReferenceRun:
    """Return the ``ReferenceRun`` of the exported float64 step over inputs ``r``, ``v`` (N, 2).

    Implements exactly the difference equation written in the generated header.
    """
    r = np.asarray(r, dtype=float)
    v = np.asarray(v, dtype=float)
    if r.shape != v.shape or r.ndim != 2 or r.shape[1] != 2:
        raise ValueError(f"r and v must both have shape (N, 2); got {r.shape} and {v.shape}")
    n = real.n
    Ad, B, C, D = real.Ad, real.B, real.C, real.D
    lo = np.asarray(u_min, float)
    hi = np.asarray(u_max, float)
    x = np.zeros(n) if x0 is None else np.array(x0, dtype=float)
    integ = [np.array(b.integrator_states) for b in real.blocks if b.integrator]
    N = r.shape[0]
    U = np.empty((N, 2))
    S = np.zeros(N, dtype=np.int8)
    E = r - v
    for k in range(N):
        e = E[k]
        if not np.all(np.isfinite(e)):
            U[k] = np.clip(0.0, lo, hi)
            S[k] = -1
            continue
        y = C @ x + D @ e
        u = np.clip(y, lo, hi)
        direction = np.where(y > hi, 1, np.where(y < lo, -1, 0))
        own = Ad @ x
        inp = B @ e
        dx = own + inp
        if direction.any():
            for idx in integ:
                du = C[:, idx] @ inp[idx]
                if np.any((direction > 0) & (du > 0)) or np.any((direction < 0) & (du < 0)):
                    dx[idx] = own[idx]
        x = x + dx
        U[k] = u
        S[k] = int(direction[0] != 0) | (int(direction[1] != 0) << 1)
    return ReferenceRun(u=U, sat=S, x=x)
