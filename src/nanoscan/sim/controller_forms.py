"""Controllers as the C core runs them: per-axis modal form (ns_modal) or Hessenberg state space (ns_ss).

``controller_tuples`` turns what ``simulate`` accepts (None, ``{"x": Kx, "y": Ky}``, a 2x2
discrete ``StateSpace``, a ``nanoscan.formats.Controller``) into the tuples
``nanoscan._core.sim_run`` reads. A SISO pair goes into real modal form when its
eigenvector basis is well conditioned and the transformed impulse response agrees with the
original's (``modal_form``), else into upper Hessenberg form; a 2x2 controller always into
Hessenberg form. Both forms keep the input-output map to rounding.

python-control is imported lazily, where a controller object is looked at: it takes about
0.6 s to import (with matplotlib), and an open-loop simulation (``measure-frf``) has none.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from nanoscan.formats.controller_json import Controller
from nanoscan.errors import ConfigError

MODAL_COND_MAX = 1e8     # eigenvector condition number accepted for the modal form
MODAL_CHECK_RTOL = 1e-9   # impulse-response agreement (relative to its peak) demanded of it
MODAL_CHECK_SAMPLES = 2000


def as_discrete_ss(K, name: str, dt_s: float, shape: tuple):
    """Return (A, B, C, D) of a discrete python-control system ``K`` with period ``dt`` [s].

    Parameters
    ----------
    K : control.StateSpace or control.TransferFunction
        The controller; ``K.dt`` must equal ``dt`` (python-control carries the period).
    name : str
        Its name in error messages (``"controller['x']"``).
    dt_s : float
        Sample period of the stage [s].
    shape : tuple of int
        (outputs, inputs) demanded.

    Returns
    -------
    tuple of numpy.ndarray
        C-contiguous float64 A (nx, nx), B (nx, nu), C (ny, nx), D (ny, nu).

    Raises
    ------
    ConfigError
        Wrong type, shape or period, or a non-finite coefficient.
    """
    import control as ct  # imported lazily: see the module docstring

    if isinstance(K, ct.TransferFunction):
        K = ct.ss(K)
    if not isinstance(K, ct.StateSpace):
        raise ConfigError(f"{name} must be a discrete python-control StateSpace or TransferFunction; "
                          f"got {type(K).__name__}")
    if (K.noutputs, K.ninputs) != shape:
        raise ConfigError(f"{name} must have {shape[1]} input(s) and {shape[0]} output(s) ({shape[0]}x{shape[1]}); "
                          f"got {K.noutputs}x{K.ninputs}")
    if K.dt is None or K.dt is True or K.dt == 0:
        raise ConfigError(f"{name} must be discrete time with dt = stage.dt = {dt_s:g} s; got dt = {K.dt!r}")
    if not math.isclose(float(K.dt), dt_s, rel_tol=1e-9):
        raise ConfigError(f"{name} must have dt = stage.dt = {dt_s:g} s; got dt = {float(K.dt):g} s")
    mats = []
    for m in "ABCD":
        M = np.asarray(getattr(K, m))
        if M.dtype.kind not in "biuf":
            raise ConfigError(f"{name}.{m} must hold real numbers; got dtype {M.dtype}")
        M = np.ascontiguousarray(M, dtype=float)
        if not np.all(np.isfinite(M)):
            raise ConfigError(f"{name}.{m} has a non-finite coefficient")
        mats.append(M)
    nx = mats[0].shape[0]
    return (mats[0].reshape(nx, nx), mats[1].reshape(nx, shape[1]), mats[2].reshape(shape[0], nx),
            mats[3].reshape(shape))


def ss_tuple(A, B, C, D) -> tuple:
    """Return ("ss", nx, nu, ny, A, B, C, D, hess) for ``_core.sim_run``, Hessenberg when nx > 2."""
    nx, nu, ny = A.shape[0], B.shape[1], C.shape[0]
    hess = False
    if nx > 2:
        # Orthogonal similarity: same input-output map to rounding, about half the
        # multiply-adds per step in C (ns_ss_init_hessenberg).
        with np.errstate(all="ignore"):
            H, Q = sla.hessenberg(A, calc_q=True)
            A, B, C = np.triu(H, -1), Q.T @ B, C @ Q
        hess = True
    return ("ss", int(nx), int(nu), int(ny), np.ascontiguousarray(A), np.ascontiguousarray(B),
            np.ascontiguousarray(C), np.ascontiguousarray(D), hess)


def _impulse(A, B, C, n):
    """Return h[k] = C A^k B, k < n (SISO), by doubling: [B, AB, ..] grows by A^(2^j)."""
    X = B[:, :1].astype(float)
    P = A.astype(float)
    while X.shape[1] < n:
        X = np.hstack([X, P @ X])
        P = P @ P
    return (C[:1] @ X[:, :n]).ravel()


def _modal_basis(A, B, C):
    """Return (lam, real, cplx, Bm, Cm) of the real modal basis of balanced A, or None."""
    nx = A.shape[0]
    # Diagonal balancing first (companion forms from transfer functions are badly scaled).
    Ab0, (sc, _) = sla.matrix_balance(A, permute=False, separate=True)
    Bb0, Cb0 = B / sc[:, None], C * sc[None, :]
    lam, V = np.linalg.eig(Ab0)
    if not np.all(np.isfinite(lam)) or not np.all(np.isfinite(V)) or np.linalg.cond(V) > MODAL_COND_MAX:
        return None
    tol = 1e-12 * max(1.0, float(np.max(np.abs(lam))))
    real = [i for i in range(nx) if abs(lam[i].imag) <= tol]
    cplx = [i for i in range(nx) if lam[i].imag > tol]
    if len(real) + 2 * len(cplx) != nx:
        return None
    cols = [V[:, i].real / np.linalg.norm(V[:, i].real) for i in real]
    for i in cplx:
        cols += [V[:, i].real, V[:, i].imag]
    T = np.column_stack(cols)
    if np.linalg.cond(T) > MODAL_COND_MAX:
        return None
    return lam, real, cplx, np.linalg.solve(T, Bb0), Cb0 @ T


def modal_form(A, B, C, D):
    """Return ("modal", n1, n2, coef, d) of a SISO (A, B, C, D), or None if ill-conditioned.

    Real modal form by eigen-decomposition: real poles give 1x1 blocks, complex pairs
    sigma +- j omega give [[sigma, omega], [-omega, sigma]] blocks (basis Re v, Im v). Kept only
    if the eigenvector matrix (of the diagonally balanced A) has a condition number below
    MODAL_COND_MAX and the first 2000 impulse-response samples agree with the original's to
    MODAL_CHECK_RTOL of their peak; otherwise the caller keeps a Hessenberg realization.
    An unstable controller overflows in that check: it gets None too (no warning printed).
    """
    nx = A.shape[0]
    if nx == 0:
        return ("modal", 0, 0, np.zeros(0), float(D[0, 0]))
    with np.errstate(all="ignore"):
        try:
            basis = _modal_basis(A, B, C)
        except (np.linalg.LinAlgError, ValueError):
            return None
        if basis is None:
            return None
        lam, real, cplx, Bm, Cm = basis
        n1, n2 = len(real), len(cplx)
        # The blocks come from the eigenvalues themselves (exactly block diagonal); the impulse
        # check below measures what the transformation's rounding did to the input-output map.
        Ab = np.zeros((nx, nx))
        coef = []
        for i in range(n1):
            Ab[i, i] = lam[real[i]].real
            coef += [Ab[i, i], Bm[i, 0], Cm[0, i]]
        for j in range(n2):
            o = n1 + 2 * j
            sr, wi = lam[cplx[j]].real, lam[cplx[j]].imag
            Ab[o:o + 2, o:o + 2] = [[sr, wi], [-wi, sr]]
            coef += [sr, wi, -wi, sr, Bm[o, 0], Bm[o + 1, 0], Cm[0, o], Cm[0, o + 1]]
        h0 = _impulse(A, B, C, MODAL_CHECK_SAMPLES)
        h1 = _impulse(Ab, Bm, Cm, MODAL_CHECK_SAMPLES)
        err = np.max(np.abs(h1 - h0))
        if not np.isfinite(err) or err > MODAL_CHECK_RTOL * max(np.max(np.abs(h0)), 1e-300):
            return None
    return ("modal", n1, n2, np.ascontiguousarray(np.array(coef, dtype=float)), float(D[0, 0]))


_MODAL_CACHE: dict = {}


def _modal_cached(A, B, C, D):
    """``modal_form``, cached on the matrices' contents (a scan simulates the same controller often)."""
    key = (A.shape, A.tobytes(), B.tobytes(), C.tobytes(), D.tobytes())
    if key not in _MODAL_CACHE:
        if len(_MODAL_CACHE) > 64:
            _MODAL_CACHE.clear()
        _MODAL_CACHE[key] = modal_form(A, B, C, D)
    return _MODAL_CACHE[key]


def _per_axis(kx, ky) -> tuple:
    """Both in modal form when both allow it (ns_modal), else both Hessenberg ns_ss."""
    mx, my = _modal_cached(*kx), _modal_cached(*ky)
    if mx is not None and my is not None:
        return (mx, my)
    return (ss_tuple(*kx), ss_tuple(*ky))


def controller_tuples(controller, dt_s: float) -> tuple:
    """Return () / (kxy,) / (kx, ky): ``controller`` as the tuples ``_core.sim_run`` reads.

    Parameters
    ----------
    controller : None, dict, control.StateSpace or nanoscan.formats.Controller
        None (open loop), ``{"x": Kx, "y": Ky}`` (discrete SISO), a 2x2 discrete system, or a
        ``Controller`` (its ``fs_hz`` must be the stage's sample rate).
    dt_s : float
        Sample period of the stage [s].

    Returns
    -------
    tuple
        Empty for open loop, one ("ss", ...) tuple for a 2x2 controller, two ("modal", ...)
        or two ("ss", ...) tuples for a SISO pair.

    Raises
    ------
    ConfigError
        Any other type, a wrong shape or sample rate, or a non-finite coefficient.
    """
    if controller is None:
        return ()
    if isinstance(controller, Controller):
        if not math.isclose(controller.fs_hz * dt_s, 1.0, rel_tol=1e-9):
            raise ConfigError(f"controller.fs_hz must equal the stage's sample rate {1 / dt_s:g} Hz; "
                              f"got {controller.fs_hz:g} Hz")
        if controller.is_mimo:
            return (ss_tuple(*as_discrete_ss(controller.xy, "controller.xy", dt_s, (2, 2))),)
        return _per_axis(as_discrete_ss(controller.x, "controller.x", dt_s, (1, 1)),
                         as_discrete_ss(controller.y, "controller.y", dt_s, (1, 1)))
    if isinstance(controller, dict):
        if set(controller) != {"x", "y"}:
            raise ConfigError(f"controller dict must have exactly the keys 'x' and 'y'; got {sorted(map(str, controller))}")
        return _per_axis(as_discrete_ss(controller["x"], "controller['x']", dt_s, (1, 1)),
                         as_discrete_ss(controller["y"], "controller['y']", dt_s, (1, 1)))
    import control as ct  # imported lazily: see the module docstring

    if isinstance(controller, (ct.StateSpace, ct.TransferFunction)):
        return (ss_tuple(*as_discrete_ss(controller, "controller", dt_s, (2, 2))),)
    raise ConfigError("controller must be None, {'x': Kx, 'y': Ky} (SISO), a 2x2 discrete StateSpace, "
                      f"or a nanoscan.formats.Controller; got {type(controller).__name__}")
