"""Realizations of a discrete controller that stay accurate at 40 kHz with poles near z = 1.

The exported controller is a 2-input (e_x, e_y), 2-output (u_x, u_y) state space in

* **modal coordinates**: the state matrix is block diagonal, one 1x1 block per real pole
  and one 2x2 block ``[[s, w], [-w, s]]`` per complex pole pair ``z = s +- jw``, so each
  pole is stored exactly as one or two numbers and the step costs O(n), not O(n^2);
* **delta form**: the update is written ``x <- x + (Ad x + B e)`` with ``Ad = A - I``
  stored, never ``A`` itself. A slow pole ``z = 1 - d`` is stored as ``-d`` (relative
  error 2^-24 in float32) instead of ``1 - d`` (absolute error 2^-24, i.e. a relative
  error of 2^-24/d in the pole's distance from 1: 6 % for a 1 Hz pole at 40 kHz);
* **integrators exact**: a pole within rounding (1e-13) of z = 1 is stored as ``Ad = 0``
  exactly, so it stays at z = 1 after rounding; a shifted integrator ``z = 1 - d`` keeps
  its ``-d`` (the export never moves a pole).
* **an anti-windup set**: the integrators and every real pole whose continuous-time
  equivalent ``|ln z| fs / 2 pi`` is at most ``antiwindup_hz`` (default 10 Hz: the paper's
  W_p pole at 3.2 Hz winds up like an integrator during a saturation of a few ms). Their
  states come first in their blocks, and the generated step holds them while they would
  push a saturated output further.

Per-axis controllers are transformed axis by axis, so the x and y states never mix.
Poles closer than ``CLUSTER_GAP`` to each other (an integrator at z = 1 next to a 3 Hz lag
pole at z = 0.9995, or the x and y resonances of a 2x2 design) share one real Schur block
with the integrator states first: splitting them would amplify rounding by ||A|| over
their distance (measured: 7e-12 relative error on the paper's H-infinity design when the
integrator and the W_p pole were split, 1e-14 kept together). The clusters are decoupled by
ordered Schur splits and Sylvester equations, all after an exact power-of-two balancing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from nanoscan.errors import ArgumentError, DesignError


@dataclass(frozen=True)
class Block:
    """One diagonal block of the realization: states ``start .. start + size - 1``."""

    start: int
    size: int
    poles: tuple            # eigenvalues (z-plane) of this block
    integrator: bool        # True: the block holds anti-windup states (integrators, slow real poles)
    axis: str               # "x", "y" or "xy": which controller the block belongs to
    integrator_states: tuple = ()   # global indices of its anti-windup states (integrators, poles < antiwindup_hz)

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
        exact = any(z == 1.0 for z in self.poles)
        if self.integrator:
            kind = ("integrator" if exact else "slow pole") if self.size == 1 else \
                ("integrator" if exact else "slow") + " cluster, triangular"
            kind += ", anti-windup"
        else:
            kind = "mode" if self.size == 1 or (self.size == 2 and abs(self.poles[0].imag) > 0) else "cluster, triangular"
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
    antiwindup_hz: float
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

    def state_from_design(self, x_design) -> np.ndarray:
        """Return the realization state (for ``NAME_set_state``) equal to the design's stacked state.

        ``x_design`` stacks the x then y controller states (per-axis) or is the 2x2 design's state.
        """
        x = np.asarray(x_design, dtype=float).ravel()
        if x.size != self.n:
            raise ArgumentError(f"x_design must have {self.n} entries (the design's states); got {x.size}")
        return np.linalg.solve(self.T, x)

    @property
    def integrator_states(self) -> list:
        """Indices of the integrator states (the anti-windup holds these)."""
        return [i for b in self.blocks for i in b.integrator_states]


def _is_integrator(z: complex, fs_hz: float, antiwindup_hz: float) -> bool:
    if abs(z.imag) > 0 or z.real <= 0:
        return False
    return abs(math.log(z.real)) * fs_hz / (2 * math.pi) <= antiwindup_hz


def _pow2(x: float) -> float:
    """Return the power of two nearest to x > 0 (scaling by it is exact in binary floats)."""
    return 2.0 ** round(math.log2(x)) if x > 0 and math.isfinite(x) else 1.0


def _clusters(w, gap):
    """Return clusters (lists of eigenvalues, conjugates included) of w, single linkage at ``gap``."""
    units = []
    for z in w:
        if z.imag < 0:
            continue
        units.append([complex(z)] if z.imag == 0 else [complex(z), complex(np.conj(z))])
    parent = list(range(len(units)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i
    for i in range(len(units)):
        for j in range(i + 1, len(units)):
            d = min(abs(a - b) for a in units[i] for b in units[j])
            if d < gap:
                parent[find(i)] = find(j)
    groups = {}
    for i, u in enumerate(units):
        groups.setdefault(find(i), []).extend(u)
    return list(groups.values())


def _standard_pair(M):
    """Return (t, w) with diag(1, t)^-1 M diag(1, t) = [[a, w], [-w, a]], or None if M is not standardized."""
    a, b, c, d = M[0, 0], M[0, 1], M[1, 0], M[1, 1]
    if abs(a - d) > 1e-14 * max(1.0, abs(a)) or not b * c < 0:
        return None
    t = math.sqrt(-c / b)
    return t, math.copysign(math.sqrt(-b * c), b)


def _standard_block(Mc, Tc, mem, fs_hz, antiwindup_hz):
    """Return (Mc, Tc, integrator_local_states) of one cluster in its standard form.

    A complex pair becomes ``[[s, w], [-w, s]]``; a larger cluster an upper quasi-triangular
    Schur block with the anti-windup poles first; an integrator within 1e-13 of z = 1 is
    stored exactly at 1.
    """
    m = Mc.shape[0]
    integ_local = ()
    if m == 2 and abs(mem[0].imag) > 0:
        if _standard_pair(Mc) is None:
            S2, Z2 = sla.schur(Mc, output="real")
            Mc, Tc = S2, Tc @ Z2
        std = _standard_pair(Mc)
        if std is not None:
            t, wv = std
            Tc = Tc * np.array([1.0, t])
            Mc = np.array([[Mc[0, 0], wv], [-wv, Mc[0, 0]]])
    elif m > 1:
        isel = lambda re, im: bool(im == 0 and re > 0 and  # noqa: E731
                                   abs(math.log(re)) * fs_hz / (2 * math.pi) <= antiwindup_hz)
        S2, Z2, kint = sla.schur(Mc, output="real", sort=isel)
        Mc, Tc = S2, Tc @ Z2
        Mc = np.triu(Mc, -1)
        integ_local = tuple(range(kint))
    if m == 1 and _is_integrator(complex(Mc[0, 0]), fs_hz, antiwindup_hz):
        integ_local = (0,)
    for i in integ_local:
        if abs(Mc[i, i] - 1.0) <= 1e-13:
            Mc[i, i] = 1.0              # an integrator within rounding of z = 1 is stored exactly at 1
    return Mc, Tc, integ_local


def _block_decompose(A, fs_hz, antiwindup_hz, gap):
    """Return (T, blocks): T^-1 A T = blockdiag of blocks, each (M, poles, integrator_local_states).

    Eigenvalues closer than ``gap`` (z-plane distance, single linkage) share one block: a
    near-repeated or clustered group (an integrator next to a 3 Hz lag pole) is kept in
    one real Schur block, because separating it would amplify rounding by ||A|| / distance.
    Clusters are decoupled from each other by ordered Schur splits and Sylvester equations
    (Bavely-Stewart); within a cluster a single real pole is 1x1, a single complex pair the
    2x2 ``[[s, w], [-w, s]]``, anything else an upper quasi-triangular Schur block with the
    integrator-like poles first.
    """
    n = A.shape[0]
    w = np.linalg.eigvals(A)
    w = np.where(np.abs(w.imag) <= 1e-14 * np.maximum(1.0, np.abs(w)), w.real + 0j, w)
    cl = _clusters(w, gap)

    def has_int(c):
        return any(_is_integrator(z, fs_hz, antiwindup_hz) for z in c)
    cl.sort(key=lambda c: (0 if has_int(c) else 1, min(abs(np.log(z)) if z != 0 else np.inf for z in c)))
    tol = gap / 4
    basis = np.eye(n)
    R = A.copy()
    out_T, out_blocks = [], []
    for ci, members in enumerate(cl):
        mem = np.array(members)
        if ci < len(cl) - 1:
            sel = lambda re, im, mem=mem: bool(np.min(np.abs(mem - complex(re, im))) <= tol)  # noqa: E731
            S, Z, k = sla.schur(R, output="real", sort=sel)
            if k != mem.size:
                raise DesignError(f"block-diagonal realization: a cluster of {mem.size} poles split as {k}")
            X = sla.solve_sylvester(S[:k, :k], -S[k:, k:], -S[:k, k:])
            W = np.eye(R.shape[0])
            W[:k, k:] = X
            B_all = basis @ (Z @ W)
            Tc, basis, R, Mc = B_all[:, :k], B_all[:, k:], S[k:, k:], S[:k, :k]
        else:
            Tc, Mc = basis, R
        Mc, Tc, integ_local = _standard_block(Mc, Tc, mem, fs_hz, antiwindup_hz)
        poles = tuple(sorted((complex(z) for z in np.linalg.eigvals(Mc)), key=lambda z: (-abs(z.imag) > 0, -z.imag)))
        out_T.append(Tc)
        out_blocks.append((Mc, poles, integ_local))
    T = np.column_stack(out_T) if out_T else np.zeros((0, 0))
    return T, out_blocks


LD = np.longdouble


def _ld_solve(M, R):
    """Return M^-1 R in extended precision (Gaussian elimination with partial pivoting)."""
    M = np.array(M, dtype=LD)
    R = np.array(R, dtype=LD)
    vec = R.ndim == 1
    if vec:
        R = R[:, None]
    n = M.shape[0]
    for k in range(n):
        p = k + int(np.argmax(np.abs(M[k:, k])))
        if M[p, k] == 0:
            raise DesignError("block-diagonal realization: singular transformation")
        if p != k:
            M[[k, p]] = M[[p, k]]
            R[[k, p]] = R[[p, k]]
        f = M[k + 1:, k] / M[k, k]
        M[k + 1:, k:] -= f[:, None] * M[k, k:][None, :]
        R[k + 1:] -= f[:, None] * R[k][None, :]
    X = np.zeros_like(R)
    for k in range(n - 1, -1, -1):
        X[k] = (R[k] - M[k, k + 1:] @ X[k + 1:]) / M[k, k]
    return X[:, 0] if vec else X


def _refine(A, T0, sizes, integ_local, iters: int = 2):
    """Return (T, M) in extended precision: T^-1 A T = M block diagonal (``sizes``), refined from T0.

    Each iteration removes the off-block part F of T^-1 A T by T <- T (I + X) with
    M_i X_ij - X_ij M_j = -F_ij (Newton step of the block diagonalization), so the final
    coefficients are correct to float64 rounding instead of to eps ||A|| / (pole distance).
    """
    n = A.shape[0]
    Al = np.array(A, dtype=LD)
    T = np.array(T0, dtype=LD)
    starts = np.cumsum([0] + list(sizes))
    sl = [slice(starts[i], starts[i + 1]) for i in range(len(sizes))]
    for _ in range(iters):
        E = _ld_solve(T, Al @ T)
        X = np.zeros((n, n), dtype=LD)
        for i, si in enumerate(sl):
            for j, sj in enumerate(sl):
                if i == j:
                    continue
                Mi, Mj, F = E[si, si], E[sj, sj], E[si, sj]
                mi, mj = Mi.shape[0], Mj.shape[0]
                K = np.kron(np.eye(mj, dtype=LD), Mi) - np.kron(Mj.T, np.eye(mi, dtype=LD))
                x = _ld_solve(K, -F.reshape(-1, order="F"))
                X[si, sj] = x.reshape(mi, mj, order="F")
        T = T @ (np.eye(n, dtype=LD) + X)
    E = _ld_solve(T, Al @ T)
    # standard forms in extended precision: pairs [[s, w], [-w, s]], upper-triangular clusters
    for i, si in enumerate(sl):
        Mb = E[si, si]
        if sizes[i] == 2 and not integ_local[i]:
            a, b, c, d = Mb[0, 0], Mb[0, 1], Mb[1, 0], Mb[1, 1]
            disc = -(b * c) - ((a - d) / 2) ** 2
            if disc > 0 and b != 0:
                sre = (a + d) / 2
                w = np.sqrt(disc)
                V = np.array([[b, 0], [sre - a, w]], dtype=LD)
                T[:, si] = T[:, si] @ V
    E = _ld_solve(T, Al @ T)
    M = np.zeros((n, n), dtype=LD)
    for i, si in enumerate(sl):
        M[si, si] = E[si, si]
        if sizes[i] == 2 and not integ_local[i]:
            Mb = E[si, si]
            sre, w = (Mb[0, 0] + Mb[1, 1]) / 2, (Mb[0, 1] - Mb[1, 0]) / 2
            M[si, si] = np.array([[sre, w], [-w, sre]], dtype=LD)
        elif sizes[i] > 2 or integ_local[i]:
            blk = M[si, si]
            M[si, si] = np.triu(blk, -1)
    return T, M


#: Poles closer than this (z-plane distance) share one block (see ``_block_decompose``).
CLUSTER_GAP = 0.05


def _realize_one(K, fs_hz, antiwindup_hz, axis):
    A, B, C, D = (np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D))
    n = A.shape[0]
    if n == 0:
        return (np.zeros((0, 0)), np.zeros((0, B.shape[1])), np.zeros((C.shape[0], 0)), D, np.zeros((0, 0)), [],
                "modal", 1.0)
    # exact (power-of-two) diagonal balancing first: companion forms from transfer functions
    # have coefficients spread over 30 decades, which would make any basis look singular
    _, (sc, _) = sla.matrix_balance(A, permute=False, separate=True)
    Db = sc.astype(float)
    Ab = (A * Db[None, :]) / Db[:, None]          # diag(Db)^-1 A diag(Db), exact
    Tb, raw = _block_decompose(Ab, fs_hz, antiwindup_hz, CLUSTER_GAP)
    sizes = [M.shape[0] for M, _, _ in raw]
    T_ld, M_ld = _refine(Ab, Tb, sizes, [il for _, _, il in raw])
    Tb = np.array(T_ld, dtype=float)
    cond_basis = float(np.linalg.cond(Tb))
    Bm_ld = _ld_solve(T_ld, np.array(B / Db[:, None], dtype=LD))
    Cm_ld = np.array(C * Db[None, :], dtype=LD) @ T_ld
    # scale each block by a power of two so that |B rows| ~ |C columns| (exact in binary)
    S = np.ones(n)
    start = 0
    for size in sizes:
        sl = slice(start, start + size)
        nb, nc = float(np.linalg.norm(np.array(Bm_ld[sl], float))), float(np.linalg.norm(np.array(Cm_ld[:, sl], float)))
        S[sl] = _pow2(math.sqrt(nb / nc)) if nb > 0 and nc > 0 else 1.0
        start += size
    Tb = Tb * S
    Bm = np.array(Bm_ld / np.array(S, dtype=LD)[:, None], dtype=float)
    Cm = np.array(Cm_ld * np.array(S, dtype=LD)[None, :], dtype=float)
    T = Db[:, None] * Tb
    # Ad = M - I computed in extended precision, then rounded once
    Ad = np.array(M_ld - np.eye(n, dtype=LD), dtype=float)
    blocks, start = [], 0
    for (M0, _, integ_local), size in zip(raw, sizes):
        sl = slice(start, start + size)
        if size > 2 or integ_local:
            # structural zeros of the (quasi-)triangular Schur block stay exact zeros
            blk = Ad[sl, sl]
            blk[(M0 == 0) & ~np.eye(size, dtype=bool)] = 0.0
        for i in integ_local:
            if abs(Ad[start + i, start + i]) <= 1e-13:
                Ad[start + i, start + i] = 0.0      # an integrator within rounding of z = 1 is stored exactly at 1
        Mb = Ad[sl, sl] + np.eye(size)
        poles = tuple(sorted((complex(z) for z in np.linalg.eigvals(Mb)), key=lambda z: (-abs(z.imag) > 0, -z.imag)))
        if size == 1:
            poles = (complex(1.0 + Ad[start, start]),)
        blocks.append(Block(start=start, size=size, poles=poles, integrator=bool(integ_local), axis=axis,
                            integrator_states=tuple(start + i for i in integ_local)))
        start += size
    basis = "modal" if all(b.size <= 2 for b in blocks) else "modal+schur"
    return Ad, Bm, Cm, D, T, blocks, basis, cond_basis


def realize(ctrl, *, antiwindup_hz: float = 10.0) -> Realization:
    """Return the modal delta-form ``Realization`` of a ``nanoscan.formats.Controller``.

    Parameters
    ----------
    ctrl : nanoscan.formats.Controller
        Discrete per-axis SISO or 2x2 controller.
    antiwindup_hz : float
        The anti-windup holds the integrators and every real pole whose continuous-time
        equivalent ``|ln z| fs / 2 pi`` is at most this frequency [Hz].

    Returns
    -------
    Realization
        Block-diagonal delta-form ``Ad, B, C, D``, the blocks, the transformation ``T`` and its
        condition number.

    Raises
    ------
    ValueError
        ``antiwindup_hz`` outside [0, fs/2).
    DesignError
        The block decomposition fails (a cluster of poles does not separate).
    """
    if not (math.isfinite(antiwindup_hz) and 0 <= antiwindup_hz < ctrl.fs_hz / 2):
        raise ArgumentError(f"antiwindup_hz must be in [0, fs/2 = {ctrl.fs_hz / 2:g}); got {antiwindup_hz!r}")
    if ctrl.is_mimo:
        Ad, B, C, D, T, blocks, basis, cond = _realize_one(ctrl.xy, ctrl.fs_hz, antiwindup_hz, "xy")
        n = Ad.shape[0]
    else:
        rx = _realize_one(ctrl.x, ctrl.fs_hz, antiwindup_hz, "x")
        ry = _realize_one(ctrl.y, ctrl.fs_hz, antiwindup_hz, "y")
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
        blocks = list(rx[5]) + [Block(b.start + nx, b.size, b.poles, b.integrator, b.axis,
                                      tuple(i + nx for i in b.integrator_states)) for b in ry[5]]
        basis = f"{rx[6]},{ry[6]}"
        cond = max(rx[7], ry[7])
    return Realization(fs_hz=float(ctrl.fs_hz), Ad=Ad, B=np.asarray(B, float), C=np.asarray(C, float),
                       D=np.asarray(D, float), blocks=tuple(blocks), T=T, cond_T=cond,
                       mimo=ctrl.is_mimo, antiwindup_hz=float(antiwindup_hz), basis=basis,
                       meta=dict(ctrl.meta))


def stacked_ss(ctrl):
    """Return (A, B, C, D) of the controller as one 2x2 system in its original coordinates.

    Parameters
    ----------
    ctrl : nanoscan.formats.Controller
        Per-axis (stacked x then y) or 2x2.

    Returns
    -------
    tuple of ndarray
        ``A`` (n, n), ``B`` (n, 2), ``C`` (2, n), ``D`` (2, 2); e [V] -> u [V].
    """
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
