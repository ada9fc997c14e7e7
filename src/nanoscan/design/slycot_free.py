"""Realizations the design controls: the same numbers whether or not slycot is installed.

python-control 0.10.2 switches ``ss(tf)``/``tf2ss`` (SLICOT TD04AD: a minimal realization in other
coordinates) and ``StateSpace.zeros`` (AB08ND) to slycot whenever it is importable. A
different realization of the same transfer function is the same model, but near-optimal
H-infinity controllers and the modal reductions of models with coincident poles are sensitive
to it: with slycot the paper design came out at gamma_x 1.857 with an unstable controller pole
instead of 1.909 (issue 15, item 11). Every transfer function entering the design is realized
here by ``scipy.signal.tf2ss`` (controller canonical form, python-control's own choice without
slycot), and zeros are computed by scipy's QZ on the Rosenbrock pencil.
"""
from __future__ import annotations

import control as ct
import numpy as np
import scipy.linalg as sla
import scipy.signal as sig
from nanoscan.errors import ArgumentError


def _siso_tf2ss(num, den, dt_s):
    num = np.atleast_1d(np.squeeze(np.asarray(num, dtype=float)))
    den = np.trim_zeros(np.atleast_1d(np.squeeze(np.asarray(den, dtype=float))), "f")
    if den.size == 1:                     # a static gain (python-control: D = num[0] / den[0])
        return ct.ss([], [], [], [[float(num[0] / den[0])]], dt_s)
    A, B, C, D = sig.tf2ss(num, den)
    return ct.ss(A, B, C, D, dt_s)


def as_ss(sys):
    """Return ``sys`` as a ``StateSpace``, realizing a transfer function by ``scipy.signal.tf2ss``.

    Parameters
    ----------
    sys : control.StateSpace, control.TransferFunction or number
        A state-space model is returned as it is; a transfer function (SISO, or MIMO entry by
        entry, stacked) gets scipy's controller canonical form; a number a static gain.

    Returns
    -------
    control.StateSpace
        The same model, realized without slycot whatever is installed.
    """
    if isinstance(sys, ct.StateSpace):
        return sys
    if isinstance(sys, (int, float, np.integer, np.floating)):
        return ct.ss([], [], [], [[float(sys)]])
    if not isinstance(sys, ct.TransferFunction):
        return ct.ss(sys)
    dt_s = sys.dt
    if sys.ninputs == 1 and sys.noutputs == 1:
        return _siso_tf2ss(sys.num[0][0], sys.den[0][0], dt_s)
    # MIMO: one realization per entry, u_j -> y_i, summed over j (not minimal; exact).
    blocks = [[_siso_tf2ss(sys.num[i][j], sys.den[i][j], dt_s) for j in range(sys.ninputs)]
              for i in range(sys.noutputs)]
    flat = [b for row in blocks for b in row]
    A = sla.block_diag(*[np.asarray(b.A) for b in flat]) if any(b.nstates for b in flat) else np.zeros((0, 0))
    n = A.shape[0]
    B = np.zeros((n, sys.ninputs))
    C = np.zeros((sys.noutputs, n))
    D = np.zeros((sys.noutputs, sys.ninputs))
    k = 0
    for i in range(sys.noutputs):
        for j in range(sys.ninputs):
            b = blocks[i][j]
            m = b.nstates
            B[k:k + m, j] = np.asarray(b.B)[:, 0]
            C[i, k:k + m] = np.asarray(b.C)[0, :]
            D[i, j] = float(np.asarray(b.D)[0, 0])
            k += m
    return ct.ss(A, B, C, D, dt_s)


def tf2ss(num, den):
    """Return the ``StateSpace`` of num(s)/den(s) by ``scipy.signal.tf2ss`` (coefficients, highest power first).

    Parameters
    ----------
    num, den : array_like
        Polynomial coefficients, highest power first.

    Returns
    -------
    control.StateSpace
        Continuous SISO realization (controller canonical form).
    """
    return _siso_tf2ss(num, den, 0)


def zeros(sys) -> np.ndarray:
    """Return the finite transmission zeros of a square ``sys`` by QZ on the Rosenbrock pencil (scipy).

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        Square model (as many inputs as outputs).

    Returns
    -------
    numpy.ndarray
        Complex zeros (python-control's algorithm without slycot: finite generalized eigenvalues
        of ([A B; C D], [I 0; 0 0])).
    """
    s = as_ss(sys)
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (s.A, s.B, s.C, s.D))
    if not s.nstates:
        return np.array([], dtype=complex)
    if C.shape[0] != D.shape[1]:
        raise ArgumentError(f"zeros: the model must be square; got {C.shape[0]} outputs x {D.shape[1]} inputs")
    L = np.block([[A, B], [C, D]])
    M = np.pad(np.eye(A.shape[0]), ((0, C.shape[0]), (0, B.shape[1])), "constant")
    ev = sla.eigvals(L, M)
    return np.array([x for x in ev if not np.isinf(x)], dtype=complex)
