"""The stage's linear part as the C simulator runs it: decoupled blocks, exactly ZOH-discretized.

Linear part (continuous, see ``nanoscan.stage.model``): amplifier low-passes a_b (1 state
each, none if ideal), modal oscillators q_i (2 states each, driven by the amplifier of
their input), sensor low-passes s_a (per output, driven by m_a = sum_i g_ia q_i + D w).
The cascade is block triangular. Two Sylvester similarity transforms make it block
diagonal without touching the blocks themselves:

    z = q + X a,   Aq X - X Aa = Aqa          (modes decoupled from the amplifiers)
    w_a = s_a + Y_a U,  As Y_a - Y_a A_U = Bs_a C_m,a   (sensor a decoupled from U = [a; z])

after which every block is driven by the held drive only, ``x_b' = A_b x_b + B_b w``, and
exact ZOH discretization over a substep h is ``expm([[A_b, B_b], [0, 0]] h)`` per block:
one step of the stage costs O(states). The transform is verified against ``stage.frf``
(sensor delay removed) at up to ``FRF_CHECK_MODES`` modal frequencies; if it is
ill-conditioned (a sensor pole on top of a mode or an amplifier pole) the code falls back
to one dense block, still exact, for stages of at most ``DENSE_STATES_MAX`` states.

Set-up cost. Aq and A_U are block diagonal, so both Sylvester equations split into one
small equation per block. Up to ``SMALL_OSCILLATORS`` oscillators they are solved as one
dense equation (Bartels-Stewart, O(n^3); the numbers the simulator has always run on),
above it block by block in batched numpy (O(n)); the FRF check and the discretization are
batched over blocks of one size in both cases. Measured set-up (``stage_coefficients``):
see docs/simulator.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from nanoscan.errors import SimulationError

SMALL_OSCILLATORS = 64     # up to this many oscillators: one dense Sylvester solve (the original path)
FRF_CHECK_MODES = 64       # at most this many modal frequencies in the realization's FRF check
FRF_CHECK_TOL = 1e-9       # relative FRF error accepted of the decoupled realization
DENSE_STATES_MAX = 400     # the dense fallback costs O(N^2) per substep in C and O(N^2) memory


@dataclass(frozen=True)
class LinearBlocks:
    """Continuous block-diagonal realization: x_b' = A_b x_b + B_b w, v_pre = Cv x + Dv w,
    m = Cm x + Dm w (m: pre-sensor signal in sensor volts; position = sensor gain x m)."""

    A: list                  # list of (n_b, n_b)
    B: list                  # list of (n_b, 2)
    Cv: np.ndarray           # (2, n)
    Dv: np.ndarray           # (2, 2)
    Cm: np.ndarray           # (2, n)
    Dm: np.ndarray           # (2, 2)
    decoupled: bool          # False: one dense block (fallback)
    frf_check: float         # max relative error vs stage.frf without delay


@dataclass(frozen=True)
class _Chain:
    """The continuous pieces of the linear chain, oscillators as (n, 2, 2) blocks."""

    mf: object               # the stage's ModalForm
    Aa: np.ndarray           # (na, na) diagonal: amplifier poles
    Ba: np.ndarray           # (na, 2)
    Ca: np.ndarray           # (2, na): amplifier outputs o = Ca a + Da u
    Da: np.ndarray           # (2, 2)
    Aq: np.ndarray           # (n, 2, 2) oscillator blocks
    bq: np.ndarray           # (n, 2): row 2 of oscillator i's input matrix (omega_i at its input)
    Cq: np.ndarray           # (2, 2 n)
    sensors: list            # per output: (As, Bs, Cs, Ds), diagonally balanced


def _chain(stage) -> _Chain:
    """Return the continuous pieces of the linear chain of ``stage``."""
    mf = stage.modal()
    amp_idx = [b for b in range(2) if np.isfinite(mf.amp_omega[b])]
    na = len(amp_idx)
    Aa = np.diag([-mf.amp_omega[b] for b in amp_idx]).reshape(na, na)
    Ba = np.zeros((na, 2))
    Ca = np.zeros((2, na))
    Da = np.zeros((2, 2))
    for b in range(2):
        if b in amp_idx:
            Ba[amp_idx.index(b), b] = mf.amp_omega[b]
            Ca[b, amp_idx.index(b)] = 1.0
        else:
            Da[b, b] = 1.0
    Aq, bq, Cq = mf.oscillator_blocks()          # one definition, shared with Stage.linear
    sensors = []
    for a in range(2):
        As, Bs, Cs, Ds = (np.asarray(M, dtype=float) for M in mf.sensor_ss[a])
        if As.shape[0] > 0:
            # diagonal similarity for scale (companion forms span w^n)
            As_b, T = sla.matrix_balance(As, permute=False, separate=False)
            Tinv = np.diag(1.0 / np.diag(T))
            As, Bs, Cs = As_b, Tinv @ Bs, Cs @ T
        sensors.append((As, Bs, Cs, Ds))
    return _Chain(mf=mf, Aa=Aa, Ba=Ba, Ca=Ca, Da=Da, Aq=Aq, bq=bq, Cq=Cq, sensors=sensors)


def _bq_dense(ch: _Chain) -> np.ndarray:
    """Return the (2 n, 2) input matrix of the oscillators (from the amplifier outputs)."""
    n = ch.Aq.shape[0]
    Bq = np.zeros((2 * n, 2))
    Bq[1::2] = ch.bq
    return Bq


def _dense(stage, ch: _Chain):
    """Return the full continuous (A, B, Cv, Dv, Cm, Dm) of the chain (no transforms)."""
    Aa, Ba, Ca, Da, D = ch.Aa, ch.Ba, ch.Ca, ch.Da, ch.mf.D
    Aq, Bq, Cq = sla.block_diag(*ch.Aq) if ch.Aq.shape[0] else np.zeros((0, 0)), _bq_dense(ch), ch.Cq
    na, nq = Aa.shape[0], Aq.shape[0]
    # upstream U = [a; q]: a' = Aa a + Ba u ; q' = Aq q + Bq (Ca a + Da u)
    AU = np.block([[Aa, np.zeros((na, nq))], [Bq @ Ca, Aq]])
    BU = np.vstack([Ba, Bq @ Da])
    CmU = np.hstack([D @ Ca, Cq])
    DmU = D @ Da
    ns = [s[0].shape[0] for s in ch.sensors]
    N = na + nq + sum(ns)
    A = np.zeros((N, N))
    B = np.zeros((N, 2))
    A[:na + nq, :na + nq] = AU
    B[:na + nq] = BU
    Cv = np.zeros((2, N))
    Dv = np.zeros((2, 2))
    off = na + nq
    for a, (As, Bs, Cs, Ds) in enumerate(ch.sensors):
        k = ns[a]
        A[off:off + k, off:off + k] = As
        A[off:off + k, :na + nq] = Bs @ CmU[a:a + 1]
        B[off:off + k] = Bs @ DmU[a:a + 1]
        Cv[a, off:off + k] = Cs[0]
        Cv[a, :na + nq] += Ds[0, 0] * CmU[a]
        Dv[a] = Ds[0, 0] * DmU[a]
        off += k
    Cm = np.zeros((2, N))
    Cm[:, :na + nq] = CmU
    return A, B, Cv, Dv, Cm, DmU


def _resolvent_blocks(blocks: LinearBlocks, s: np.ndarray) -> np.ndarray:
    """Return Cv (sI - A)^-1 B + Dv at the Laplace points s, shape (len(s), 2, 2), batched
    over the blocks of each size."""
    H = np.zeros((s.size, 2, 2), dtype=complex)
    offs = np.cumsum([0] + [Ab.shape[0] for Ab in blocks.A])
    by_size: dict = {}
    for i, Ab in enumerate(blocks.A):
        by_size.setdefault(Ab.shape[0], []).append(i)
    for k, idx in by_size.items():
        A = np.stack([blocks.A[i] for i in idx])                       # (m, k, k)
        B = np.stack([blocks.B[i] for i in idx])                       # (m, k, 2)
        cols = (offs[idx][:, None] + np.arange(k)[None, :]).ravel()
        Cv = blocks.Cv[:, cols].reshape(2, len(idx), k)                # (2, m, k)
        eye = np.eye(k)
        for fi, sk in enumerate(s):
            X = np.linalg.solve(sk * eye - A, B)                       # (m, k, 2)
            H[fi] += np.einsum("amk,mkb->ab", Cv, X)
    return H + blocks.Dv


def _check_freqs(mf) -> np.ndarray:
    """Return the FRF check frequencies [Hz]: decades, up to FRF_CHECK_MODES modal ones, high ones."""
    f_modes = np.asarray(mf.omega, dtype=float) / (2 * np.pi)
    if f_modes.size > FRF_CHECK_MODES:
        f_modes = f_modes[np.unique(np.linspace(0, f_modes.size - 1, FRF_CHECK_MODES).round().astype(int))]
    return np.concatenate([[0.0, 10.0, 100.0, 1000.0], f_modes, [15e3, 30e3]])


def _frf_error(stage, blocks: LinearBlocks) -> float:
    """Max relative error of the block realization vs stage.frf with the delay removed."""
    mf = stage.modal()
    f = _check_freqs(mf)
    with np.errstate(all="ignore"):
        G = stage.frf(f)
        G = G * np.exp(2j * np.pi * f[:, None, None] * mf.delay_s[None, :, None])
        H = _resolvent_blocks(blocks, 2j * np.pi * f)
        scale = np.maximum(np.abs(G), np.max(np.abs(G), axis=0, keepdims=True) * 1e-3)
        err = float(np.max(np.abs(H - G) / scale))
    return err if np.isfinite(err) else np.inf


def _x_amp_dense(ch: _Chain, Bq):
    """X of Aq X - X Aa = Bq Ca (one dense Sylvester solve)."""
    na, nq = ch.Aa.shape[0], 2 * ch.Aq.shape[0]
    if not (na and nq):
        return np.zeros((nq, na))
    return sla.solve_sylvester(sla.block_diag(*ch.Aq), -ch.Aa, Bq @ ch.Ca)


def _x_amp_blocks(ch: _Chain):
    """X of Aq X - X Aa = Bq Ca block by block: (Aq_i + omega_j I) X_ij = (Bq Ca)_ij."""
    n, na = ch.Aq.shape[0], ch.Aa.shape[0]
    X = np.zeros((2 * n, na))
    for j in range(na):
        rhs = np.zeros((n, 2))
        rhs[:, 1] = ch.bq @ ch.Ca[:, j]
        X[:, j] = np.linalg.solve(ch.Aq - ch.Aa[j, j] * np.eye(2), rhs[:, :, None])[:, :, 0].ravel()
    return X


def _y_sensor_blocks(As, AU_amp, Aq, R):
    """Y of As Y - Y AU = R, AU = blockdiag(diag(AU_amp), Aq blocks), block by block."""
    k, na, n = As.shape[0], AU_amp.size, Aq.shape[0]
    Y = np.zeros((k, na + 2 * n))
    for j in range(na):
        Y[:, j] = np.linalg.solve(As - AU_amp[j] * np.eye(k), R[:, j])
    if n:
        # vec(As Y_i - Y_i A_i) = (I_2 kron As - A_i^T kron I_k) vec(Y_i)  (column-major vec)
        M = np.kron(np.eye(2), As)[None] - np.einsum("nji,pq->nipjq", Aq, np.eye(k)).reshape(n, 2 * k, 2 * k)
        Ri = R[:, na:].reshape(k, n, 2).transpose(1, 2, 0).reshape(n, 2 * k)   # vec of (k, 2) per block
        Yi = np.linalg.solve(M, Ri[:, :, None])[:, :, 0].reshape(n, 2, k)
        Y[:, na:] = Yi.transpose(2, 0, 1).reshape(k, 2 * n)
    return Y


def _decoupled(ch: _Chain):
    """Return the decoupled (A_list, B_list, Cv, Dv, Cm, Dm), or None where it is not finite."""
    Aa, Ba, Ca, Da, D = ch.Aa, ch.Ba, ch.Ca, ch.Da, ch.mf.D
    n, na = ch.Aq.shape[0], Aa.shape[0]
    small = n <= SMALL_OSCILLATORS
    Bq = _bq_dense(ch)
    # modes <- amplifiers: Aq X - X Aa = Bq Ca
    X = _x_amp_dense(ch, Bq) if small else _x_amp_blocks(ch)
    BU = np.vstack([Ba, X @ Ba + Bq @ Da])
    # m = Cq q + D (Ca a + Da u), q = z - X a
    CmU = np.hstack([D @ Ca - ch.Cq @ X, ch.Cq])
    DmU = D @ Da
    A_list = [Aa[i:i + 1, i:i + 1] for i in range(na)] + list(ch.Aq)
    B_list = [BU[i:i + 1] for i in range(na)] + list(BU[na:].reshape(n, 2, 2))
    nU = na + 2 * n
    N = nU + sum(s[0].shape[0] for s in ch.sensors)
    Cv, Dv = np.zeros((2, N)), np.zeros((2, 2))
    off = nU
    for a, (As, Bs, Cs, Ds) in enumerate(ch.sensors):
        k = As.shape[0]
        if k:
            R = Bs @ CmU[a:a + 1]
            if not nU:
                Y = np.zeros((k, 0))
            elif small:
                Y = sla.solve_sylvester(As, -(sla.block_diag(Aa, *ch.Aq)), R)
            else:
                Y = _y_sensor_blocks(As, np.diag(Aa), ch.Aq, R)
            A_list.append(As)
            B_list.append(Bs @ DmU[a:a + 1] + Y @ BU)
            Cv[a, off:off + k] = Cs[0]
            Cv[a, :nU] = -Cs[0] @ Y + Ds[0, 0] * CmU[a]
        else:
            Cv[a, :nU] = Ds[0, 0] * CmU[a]
        Dv[a] = Ds[0, 0] * DmU[a]
        off += k
    Cm = np.zeros((2, N))
    Cm[:, :nU] = CmU
    if not all(np.all(np.isfinite(M)) for M in [Cv, Cm, *B_list]):
        return None
    return A_list, B_list, Cv, Dv, Cm, DmU


def linear_blocks(stage) -> LinearBlocks:
    """Return the decoupled continuous block-diagonal realization of the stage's linear part.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage.

    Returns
    -------
    LinearBlocks
        Blocks (A_b, B_b) and the output maps; ``decoupled`` False for the dense fallback,
        ``frf_check`` the relative FRF error against ``stage.frf`` (delay removed).

    Raises
    ------
    SimulationError
        The decoupled realization failed its FRF check and the stage has more than
        ``DENSE_STATES_MAX`` states for the dense fallback.
    """
    ch = _chain(stage)
    with np.errstate(all="ignore"):
        try:
            parts = _decoupled(ch)
        except (np.linalg.LinAlgError, ValueError):
            parts = None
    err = np.inf
    if parts is not None:
        A_list, B_list, Cv, Dv, Cm, Dm = parts
        blocks = LinearBlocks(A=A_list, B=B_list, Cv=Cv, Dv=Dv, Cm=Cm, Dm=Dm, decoupled=True, frf_check=0.0)
        err = _frf_error(stage, blocks)
        if err < FRF_CHECK_TOL:
            return LinearBlocks(A=A_list, B=B_list, Cv=Cv, Dv=Dv, Cm=Cm, Dm=Dm, decoupled=True, frf_check=err)
    N = ch.Aa.shape[0] + 2 * ch.Aq.shape[0] + sum(s[0].shape[0] for s in ch.sensors)
    if N > DENSE_STATES_MAX:
        raise SimulationError(f"stage {stage.name!r}: its block-diagonal realization is off by {err:.3g} (relative "
                              f"FRF error, allowed {FRF_CHECK_TOL:g}; a sensor pole on a mode?) and the dense "
                              f"fallback is limited to {DENSE_STATES_MAX} states; got {N}")
    A, B, Cv, Dv, Cm, Dm = _dense(stage, ch)
    blocks = LinearBlocks(A=[A], B=[B], Cv=Cv, Dv=Dv, Cm=Cm, Dm=Dm, decoupled=False, frf_check=0.0)
    return LinearBlocks(A=[A], B=[B], Cv=Cv, Dv=Dv, Cm=Cm, Dm=Dm, decoupled=False,
                        frf_check=_frf_error(stage, blocks))


def zoh_block(A: np.ndarray, B: np.ndarray, h: float):
    """Return (Phi, Gamma) = exact zero-order-hold discretization of (A, B) over h seconds."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * h
    M[:n, n:] = B * h
    E = sla.expm(M)
    return E[:n, :n], E[:n, n:]


def zoh_blocks(A_list: list, B_list: list, h: float):
    """Return ([Phi_b], [Gamma_b]): ``zoh_block`` of every block, batched over blocks of one
    size (scipy's expm of a stack is the expm of each matrix, bit for bit)."""
    phis, gams = [None] * len(A_list), [None] * len(A_list)
    by_size: dict = {}
    for i, Ab in enumerate(A_list):
        by_size.setdefault(Ab.shape[0], []).append(i)
    for n, idx in by_size.items():
        M = np.zeros((len(idx), n + 2, n + 2))
        M[:, :n, :n] = np.stack([A_list[i] for i in idx]) * h
        M[:, :n, n:] = np.stack([B_list[i] for i in idx]) * h
        E = sla.expm(M)
        for j, i in enumerate(idx):
            phis[i], gams[i] = E[j, :n, :n], E[j, :n, n:]
    return phis, gams
