"""Realizations of a discrete controller that stay accurate at 40 kHz with poles near z = 1.

The exported controller is a 2-input (e_x, e_y), 2-output (u_x, u_y) state space in

* **modal coordinates**: the state matrix is block diagonal, one 1x1 block per real pole
  and one 2x2 block ``[[s, w], [-w, s]]`` per complex pole pair ``z = s +- jw``, so each
  pole is stored exactly as one or two numbers and the step costs O(n), not O(n^2);
* **delta form**: the update is written ``x <- x + (Ad x + B e)`` with ``Ad = A - I``
  stored, never ``A`` itself. A slow pole ``z = 1 - d`` is stored as ``-d`` (relative
  error 2^-24 in float32) instead of ``1 - d`` (absolute error 2^-24, i.e. a relative
  error of 2^-24/d in the pole's distance from 1: 6 % for a 1 Hz pole at 40 kHz);
* **integrators kept separate**: a real pole with ``|ln z| fs / 2 pi <= integrator_hz``
  is an integrator block, and the anti-windup acts on these blocks only. A pole exactly
  at z = 1 is stored as ``Ad = 0`` exactly, so it stays at z = 1 after rounding; a
  shifted integrator ``z = 1 - d`` keeps its ``-d`` (the export never moves a pole).

Per-axis controllers are transformed axis by axis, so the x and y states never mix. When
the eigenvector basis is ill-conditioned (repeated or clustered poles) the realization
falls back to an orthogonal real Schur basis split into an integrator group and a rest
group decoupled by one Sylvester equation; those groups become dense blocks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from nanoscan.errors import DesignError

#: Largest condition number of the modal basis accepted before the Schur fallback.
MODAL_COND_MAX = 1e6


@dataclass(frozen=True)
class Block:
    """One diagonal block of the realization: states ``start .. start + size - 1``."""

    start: int
    size: int
    poles: tuple            # eigenvalues (z-plane) of this block
    integrator: bool        # True: every pole within integrator_hz of z = 1 (anti-windup acts here)
    axis: str               # "x", "y" or "xy": which controller the block belongs to

    def describe(self, fs_hz: float) -> str:
        """Return a one-line description (pole, continuous frequency and damping)."""
        parts = []
        for z in self.poles:
            if z.imag < 0:
                continue
            s = np.log(complex(z)) * fs_hz if z != 0 else complex(-np.inf)
            wn = abs(s)
            f = wn / (2 * math.pi)
            if abs(z.imag) > 0:
                zeta = -s.real / wn if wn > 0 else float("nan")
                parts.append(f"z = {z.real:.9g} +- {z.imag:.9g}j ({f:.6g} Hz, zeta {zeta:.4g})")
            else:
                parts.append(f"z = {z.real:.12g} ({f:.6g} Hz)")
        kind = "integrator" if self.integrator else "mode"
        return f"{kind} ({self.axis}): " + "; ".join(parts)


@dataclass(frozen=True)
class Realization:
    """The exported 2x2 controller ``u = C x + D e``, ``x <- x + Ad x + B e`` (delta form).

    ``T`` maps realization states to the original controller's stacked states
    (``x_original = T @ x``); ``cond_T`` is the 2-norm condition number of its non-diagonal
    part (the eigenvector or Schur basis after exact power-of-two diagonal balancing).
    """

    fs_hz: float
    Ad: np.ndarray          # (n, n) block diagonal, A - I
    B: np.ndarray           # (n, 2)
    C: np.ndarray           # (2, n)
    D: np.ndarray           # (2, 2)
    blocks: tuple
    T: np.ndarray
    cond_T: float
    mimo: bool
    integrator_hz: float
    basis: str = "modal"    # "modal" or "schur" (fallback) per controller, joined by ","
    meta: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of states."""
        return self.Ad.shape[0]

    @property
    def A(self) -> np.ndarray:
        """The state matrix ``Ad + I``."""
        return self.Ad + np.eye(self.n)

    @property
    def integrator_states(self) -> list:
        """Indices of the states that belong to integrator blocks."""
        return [i for b in self.blocks if b.integrator for i in range(b.start, b.start + b.size)]


def _is_integrator(z: complex, fs_hz: float, integrator_hz: float) -> bool:
    if abs(z.imag) > 0 or z.real <= 0:
        return False
    return abs(math.log(z.real)) * fs_hz / (2 * math.pi) <= integrator_hz


def _pow2(x: float) -> float:
    """Return the power of two nearest to x > 0 (scaling by it is exact in binary floats)."""
    return 2.0 ** round(math.log2(x)) if x > 0 and math.isfinite(x) else 1.0


def _modal(A, B, C, fs_hz, integrator_hz):
    """Return (T, blocks) with T^-1 A T real block diagonal (1x1 and 2x2 blocks), or None."""
    n = A.shape[0]
    w, V = np.linalg.eig(A)
    # order: integrators, other real poles by frequency, complex pairs by frequency
    def key(k):
        z = w[k]
        integ = _is_integrator(z, fs_hz, integrator_hz)
        f = abs(np.log(z)) if z != 0 else np.inf
        return (0 if integ else (1 if z.imag == 0 else 2), f, -z.imag)
    # treat numerically real eigenvalues as real
    w = np.where(np.abs(w.imag) <= 1e-14 * np.maximum(1.0, np.abs(w)), w.real + 0j, w)
    cols, blocks, used = [], [], set()
    order = sorted(range(n), key=key)
    for k in order:
        if k in used:
            continue
        z = w[k]
        if z.imag == 0:
            used.add(k)
            v = V[:, k].real
            cols.append(v / np.linalg.norm(v))
            blocks.append((1, (complex(z.real, 0.0),)))
        else:
            # find its conjugate partner
            partner = min((j for j in range(n) if j not in used and j != k),
                          key=lambda j: abs(w[j] - np.conj(z)), default=None)
            if partner is None or abs(w[partner] - np.conj(z)) > 1e-8 * max(1.0, abs(z)):
                return None
            used.update((k, partner))
            v = V[:, k] if z.imag > 0 else V[:, partner]
            zp = z if z.imag > 0 else w[partner]
            nv = np.linalg.norm(np.concatenate([v.real, v.imag]))
            cols.extend([v.real / nv, v.imag / nv])
            blocks.append((2, (complex(zp), complex(np.conj(zp)))))
    T = np.column_stack(cols) if cols else np.zeros((0, 0))
    if n and np.linalg.cond(T) > MODAL_COND_MAX:
        return None
    return T, blocks


def _schur_split(A, fs_hz, integrator_hz):
    """Return (T, blocks): orthogonal Schur basis, integrator group decoupled from the rest."""
    n = A.shape[0]
    sel = lambda re, im: (im == 0) & (re > 0) & (  # noqa: E731
        np.abs(np.log(np.where(re > 0, re, 1.0))) * fs_hz / (2 * math.pi) <= integrator_hz)
    S, Z, k = sla.schur(A, output="real", sort=sel)
    T = Z
    if 0 < k < n:
        # decouple: S = [[S11, S12], [0, S22]]; X solves S11 X - X S22 = -S12
        X = sla.solve_sylvester(S[:k, :k], -S[k:, k:], -S[:k, k:])
        W = np.eye(n)
        W[:k, k:] = X
        T = Z @ W
    blocks = []
    if k:
        blocks.append((k, tuple(complex(z) for z in np.linalg.eigvals(S[:k, :k]))))
    if n - k:
        blocks.append((n - k, tuple(complex(z) for z in np.linalg.eigvals(S[k:, k:]))))
    return T, blocks


def _realize_one(K, fs_hz, integrator_hz, axis):
    A, B, C, D = (np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D))
    n = A.shape[0]
    # exact (power-of-two) diagonal balancing first: companion forms from transfer functions
    # have coefficients spread over 30 decades, which would make any eigenbasis look singular
    if n:
        _, (sc, _) = sla.matrix_balance(A, permute=False, separate=True)
        Db = sc.astype(float)
    else:
        Db = np.ones(0)
    Ab = (A * Db[None, :]) / Db[:, None]          # diag(Db)^-1 A diag(Db), exact
    res = _modal(Ab, None, None, fs_hz, integrator_hz)
    basis = "modal"
    if res is None:
        res = _schur_split(Ab, fs_hz, integrator_hz)
        basis = "schur"
    Tb, raw_blocks = res
    cond_basis = float(np.linalg.cond(Tb)) if n else 1.0
    T = Db[:, None] * Tb if n else Tb
    if n:
        Tbi = np.linalg.inv(Tb)
        Am, Bm, Cm = Tbi @ Ab @ Tb, Tbi @ (B / Db[:, None]), (C * Db[None, :]) @ Tb
        # scale each block by a power of two so that |B rows| ~ |C columns| (exact in binary)
        start = 0
        S = np.ones(n)
        for size, _ in raw_blocks:
            sl = slice(start, start + size)
            nb, nc = np.linalg.norm(Bm[sl]), np.linalg.norm(Cm[:, sl])
            S[sl] = _pow2(math.sqrt(nb / nc)) if nb > 0 and nc > 0 else 1.0
            start += size
        T = T * S
        # a scalar scaling per block leaves Am unchanged
        Bm = Bm / S[:, None]
        Cm = Cm * S[None, :]
        Ad = Am - np.eye(n)
        # zero everything outside the diagonal blocks (it is rounding of exact zeros)
        mask = np.zeros((n, n), dtype=bool)
        start = 0
        for size, _ in raw_blocks:
            mask[start:start + size, start:start + size] = True
            start += size
        off = np.abs(Ad[~mask]).max(initial=0.0)
        if off > 1e-9 * max(1.0, np.abs(A).max()):
            raise DesignError(f"controller {axis!r}: block-diagonal realization failed (off-block residue {off:.2e})")
        Ad = np.where(mask, Ad, 0.0)
        # store the poles themselves: 1x1 blocks as z - 1, 2x2 blocks as [[s-1, w], [-w, s-1]]
        start = 0
        for size, poles in raw_blocks:
            if size == 1:
                Ad[start, start] = poles[0].real - 1.0
            elif size == 2 and basis == "modal":
                z = poles[0]
                Ad[start:start + 2, start:start + 2] = [[z.real - 1.0, z.imag], [-z.imag, z.real - 1.0]]
            start += size
    else:
        Ad, Bm, Cm, T = np.zeros((0, 0)), B.reshape(0, B.shape[1]), C.reshape(C.shape[0], 0), np.zeros((0, 0))
    blocks, start = [], 0
    for size, poles in raw_blocks:
        integ = all(_is_integrator(z, fs_hz, integrator_hz) for z in poles)
        blocks.append(Block(start=start, size=size, poles=poles, integrator=integ, axis=axis))
        start += size
    return Ad, Bm, Cm, D, T, blocks, basis, cond_basis


def realize(ctrl, *, integrator_hz: float = 0.5) -> Realization:
    """Return the modal delta-form ``Realization`` of a ``nanoscan.controller.Controller``.

    Parameters
    ----------
    ctrl : nanoscan.controller.Controller
        Discrete per-axis SISO or 2x2 controller.
    integrator_hz : float
        Real poles whose continuous-time equivalent ``|ln z| fs / 2 pi`` is at most this
        frequency are integrators: stored exactly at z = 1 and clamped by the anti-windup.
    """
    if not (math.isfinite(integrator_hz) and 0 <= integrator_hz < ctrl.fs_hz / 2):
        raise ValueError(f"integrator_hz must be in [0, fs/2 = {ctrl.fs_hz / 2:g}); got {integrator_hz!r}")
    if ctrl.is_mimo:
        Ad, B, C, D, T, blocks, basis, cond = _realize_one(ctrl.xy, ctrl.fs_hz, integrator_hz, "xy")
        n = Ad.shape[0]
    else:
        rx = _realize_one(ctrl.x, ctrl.fs_hz, integrator_hz, "x")
        ry = _realize_one(ctrl.y, ctrl.fs_hz, integrator_hz, "y")
        nx, ny = rx[0].shape[0], ry[0].shape[0]
        n = nx + ny
        Ad = sla.block_diag(rx[0], ry[0]) if n else np.zeros((0, 0))
        B = np.zeros((n, 2))
        B[:nx, 0:1] = rx[1]
        B[nx:, 1:2] = ry[1]
        C = np.zeros((2, n))
        C[0:1, :nx] = rx[2]
        C[1:2, nx:] = ry[2]
        D = np.diag([float(rx[3][0, 0]), float(ry[3][0, 0])])
        T = sla.block_diag(rx[4], ry[4]) if n else np.zeros((0, 0))
        blocks = list(rx[5]) + [Block(b.start + nx, b.size, b.poles, b.integrator, b.axis) for b in ry[5]]
        basis = f"{rx[6]},{ry[6]}"
        cond = max(rx[7], ry[7])
    return Realization(fs_hz=float(ctrl.fs_hz), Ad=Ad, B=np.asarray(B, float), C=np.asarray(C, float),
                       D=np.asarray(D, float), blocks=tuple(blocks), T=T, cond_T=cond,
                       mimo=ctrl.is_mimo, integrator_hz=float(integrator_hz), basis=basis,
                       meta=dict(ctrl.meta))


def stacked_ss(ctrl):
    """Return (A, B, C, D) of the controller as one 2x2 system in its original coordinates."""
    if ctrl.is_mimo:
        K = ctrl.xy
        return tuple(np.asarray(M, float) for M in (K.A, K.B, K.C, K.D))
    Kx, Ky = ctrl.x, ctrl.y
    nx, ny = Kx.nstates, Ky.nstates
    A = sla.block_diag(np.asarray(Kx.A, float), np.asarray(Ky.A, float)) if nx + ny else np.zeros((0, 0))
    B = np.zeros((nx + ny, 2))
    B[:nx, 0:1] = Kx.B
    B[nx:, 1:2] = Ky.B
    C = np.zeros((2, nx + ny))
    C[0:1, :nx] = Kx.C
    C[1:2, nx:] = Ky.C
    D = np.diag([float(np.asarray(Kx.D)[0, 0]), float(np.asarray(Ky.D)[0, 0])])
    return A, B, C, D
