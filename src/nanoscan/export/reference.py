"""A Python model of the generated step, sample by sample (saturation and anti-windup included).

It is the source of the expected outputs in the exported test vectors and the oracle for
the anti-windup tests. In the linear region (no saturation) it equals the design's own
discrete controller, which the equivalence tests check independently with scipy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from nanoscan.errors import ArgumentError


@dataclass(frozen=True)
class ReferenceRun:
    """Outputs ``u`` (N, 2) [V], saturation masks ``sat`` (N,) and the final state ``x``."""

    u: np.ndarray
    sat: np.ndarray
    x: np.ndarray


def check_inputs(r, v) -> tuple:
    """Return ``r``, ``v`` as float arrays of shape (N, 2); raise ValueError otherwise."""
    r = np.asarray(r, dtype=float)
    v = np.asarray(v, dtype=float)
    if r.shape != v.shape or r.ndim != 2 or r.shape[1] != 2:
        raise ArgumentError(f"r and v must both have shape (N, 2); got {r.shape} and {v.shape}")
    return r, v


def sample_loop(r, v, u_min, u_max, output, update) -> tuple:
    """Return (u (N, 2) [V], sat (N,)): the generated step's sample loop around one realization.

    Each sample: ``e = r - v``; a non-finite ``e`` gives ``u = 0`` clipped to the limits and
    the mask -1, state kept; otherwise ``y = output(e)``, ``u`` is ``y`` clipped to
    ``[u_min, u_max]``, ``update(e, direction)`` advances the state (``direction`` per output:
    +1 above, -1 below the limits, 0 inside, for the anti-windup), and the mask has bit j set
    where output j saturated. Both exported forms (modal ``ss`` and ``sos``) run through it.
    """
    E = r - v
    N = E.shape[0]
    lo = np.asarray(u_min, float)
    hi = np.asarray(u_max, float)
    U = np.empty((N, 2))
    S = np.zeros(N, dtype=np.int8)
    for k in range(N):
        e = E[k]
        if not np.all(np.isfinite(e)):
            U[k] = np.clip(0.0, lo, hi)
            S[k] = -1
            continue
        y = output(e)
        U[k] = np.clip(y, lo, hi)
        direction = np.where(y > hi, 1, np.where(y < lo, -1, 0))
        update(e, direction)
        S[k] = int(direction[0] != 0) | (int(direction[1] != 0) << 1)
    return U, S


def run_reference(real, r, v, u_min, u_max, x0=None) -> ReferenceRun:
    """Return the ``ReferenceRun`` of the exported float64 step over inputs ``r``, ``v``.

    Implements exactly the difference equation written in the generated header.

    Parameters
    ----------
    real : Realization
        The modal delta-form realization.
    r, v : array_like, shape (N, 2)
        Reference and sensor readings [V].
    u_min, u_max : sequence of 2 floats
        Output limits [V] (``-inf``/``inf`` for none).
    x0 : array_like, optional
        Initial state (realization coordinates); zero by default.

    Returns
    -------
    ReferenceRun
        Outputs, saturation masks and the final state.

    Raises
    ------
    ValueError
        ``r`` and ``v`` not both of shape (N, 2).
    """
    r, v = check_inputs(r, v)
    Ad, B, C, D = real.Ad, real.B, real.C, real.D
    x = np.zeros(real.n) if x0 is None else np.array(x0, dtype=float)
    integ = [np.array(b.integrator_states) for b in real.blocks if b.integrator]

    def output(e):
        return C @ x + D @ e

    def update(e, direction):
        nonlocal x
        own = Ad @ x
        inp = B @ e
        dx = own + inp
        if direction.any():
            for idx in integ:
                du = C[:, idx] @ inp[idx]
                if np.any((direction > 0) & (du > 0)) or np.any((direction < 0) & (du < 0)):
                    dx[idx] = own[idx]
        x = x + dx

    U, S = sample_loop(r, v, u_min, u_max, output, update)
    return ReferenceRun(u=U, sat=S, x=x)
