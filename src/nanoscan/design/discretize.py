"""Discretization of a continuous controller at the stage's sample rate.

* ``"tustin"``: bilinear map pre-warped at ``prewarp_hz`` (the first resonance by default in
  ``hinf_axis``), so the controller's notch/peak at the resonance lands at the same frequency
  in discrete time: s = (w_p / tan(w_p T / 2)) (z - 1)/(z + 1).
* ``"zoh"``: zero-order-hold equivalent (matrix exponential).

Both keep an exact integrator exactly at z = 1. The discrete loop is verified with the
computation delay by the caller (``nanoscan.design.verification.siso_loop``).
"""
from __future__ import annotations

import control as ct
import numpy as np
import scipy.linalg as sla

from nanoscan.design.slycot_free import as_ss
from nanoscan.errors import ArgumentError


def discretize(K, fs_hz: float, *, method: str = "tustin", prewarp_hz: float | None = None):
    """Return the discrete ``StateSpace`` of continuous ``K`` at ``fs_hz`` (``dt = 1/fs_hz``).

    Parameters
    ----------
    K : LTI
        Continuous controller.
    fs_hz : float
        Sample rate [Hz], > 0.
    method : {"tustin", "zoh"}
        Bilinear map (pre-warped at ``prewarp_hz`` when given) or zero-order hold.
    prewarp_hz : float, optional
        Pre-warp frequency of the Tustin map [Hz], in (0, fs_hz/2).

    Returns
    -------
    control.StateSpace
        Discrete controller, dt = 1/fs_hz; an exact integrator stays exactly at z = 1.

    Raises
    ------
    ValueError
        A non-positive rate, a discrete K, an unknown method or a pre-warp outside (0, fs_hz/2).
    """
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise ArgumentError(f"fs_hz must be > 0; got {fs_hz!r}")
    K = as_ss(K)
    if K.dt:
        raise ArgumentError("discretize needs a continuous-time controller (dt = 0)")
    T = 1.0 / fs_hz
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (K.A, K.B, K.C, K.D))
    n = A.shape[0] if A.size else 0
    if n == 0:
        return ct.ss([], [], [], D, T)
    if method == "zoh":
        M = np.zeros((n + B.shape[1], n + B.shape[1]))
        M[:n, :n], M[:n, n:] = A * T, B * T
        E = sla.expm(M)
        return ct.ss(E[:n, :n], E[:n, n:], C, D, T)
    if method != "tustin":
        raise ArgumentError(f"method must be 'tustin' or 'zoh'; got {method!r}")
    if prewarp_hz is None:
        c = 2.0 / T
    else:
        if not (0 < prewarp_hz < fs_hz / 2):
            raise ArgumentError(f"prewarp_hz must be in (0, fs/2 = {fs_hz / 2:g}); got {prewarp_hz!r}")
        wp = 2 * np.pi * prewarp_hz
        c = wp / np.tan(wp * T / 2)
    # s = c (z - 1)/(z + 1): Ad = (cI - A)^-1 (cI + A), Bd = sqrt(2c) (cI - A)^-1 B, Cd = sqrt(2c) C (cI - A)^-1,
    # Dd = D + C (cI - A)^-1 B  (a balanced form of the bilinear map).
    Ic = c * np.eye(n)
    Minv_A = np.linalg.solve(Ic - A, Ic + A)
    Minv_B = np.linalg.solve(Ic - A, B)
    Ad = Minv_A
    Bd = np.sqrt(2 * c) * Minv_B
    Cd = np.sqrt(2 * c) * np.linalg.solve((Ic - A).T, C.T).T
    Dd = D + C @ Minv_B
    return ct.ss(Ad, Bd, Cd, Dd, T)
