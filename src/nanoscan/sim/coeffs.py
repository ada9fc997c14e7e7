"""The numbers the C simulator runs on: the stage's linear part in decoupled block-diagonal
form, exactly ZOH-discretized, plus the per-axis actuator, sensor and drift coefficients.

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
(sensor delay removed) at the modal frequencies; if it is ill-conditioned (a sensor pole
on top of a mode or an amplifier pole) the code falls back to one dense block, still exact.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from nanoscan.sim.hysteresis import pi_operators
from nanoscan.stage.model import AXES

MAX_OVERSAMPLE = 16          # auto-selection searches 1..16
DELAY_TOL = 1e-6             # relative: a delay is "an integer number of substeps" within this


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
class StageCoefficients:
    """Everything ``ns_stage_cfg`` (csrc/include/nanoscan/ns_stage.h) holds, as arrays."""

    dt_s: float
    oversample: int
    block_size: np.ndarray   # int32 (n_blocks,)
    phi: np.ndarray          # concatenated row-major blocks
    gamma: np.ndarray        # (n_states, 2)
    c_v: np.ndarray          # (2, n_states)
    c_p: np.ndarray          # (2, n_states) [m per state unit]
    d_v: np.ndarray          # (2, 2)
    d_p: np.ndarray          # (2, 2)
    delay_sub: tuple         # (2,) substeps
    delay_error_s: np.ndarray  # (2,) rounding of the sensor delays [s]
    drift_decim: int         # OU knots every drift_decim samples (linear in between)
    axis: tuple              # two dicts of ns_axis_cfg fields
    meta: dict = field(default_factory=dict)

    @property
    def n_states(self) -> int:
        return int(self.gamma.shape[0])

    def cfg_dict(self) -> dict:
        """Return the dict ``nanoscan._core.sim_run`` reads (C-contiguous arrays, no copies)."""
        return {
            "dt_s": float(self.dt_s), "oversample": int(self.oversample),
            "n_states": self.n_states, "n_blocks": int(self.block_size.size),
            "block_size": self.block_size, "phi": self.phi, "gamma": self.gamma,
            "c_v": self.c_v, "c_p": self.c_p,
            "d_v": tuple(self.d_v.ravel()), "d_p": tuple(self.d_p.ravel()),
            "delay_sub": tuple(int(d) for d in self.delay_sub), "drift_decim": int(self.drift_decim),
            "axis": self.axis,
        }


def _chain(stage):
    """Return the continuous pieces of the linear chain of ``stage``."""
    mf = stage.modal()
    amp_idx = [b for b in range(2) if np.isfinite(mf.amp_omega[b])]
    na = len(amp_idx)
    Aa = np.diag([-mf.amp_omega[b] for b in amp_idx]).reshape(na, na)
    Ba = np.zeros((na, 2))
    for i, b in enumerate(amp_idx):
        Ba[i, b] = mf.amp_omega[b]
    # amplifier output o_b = Ca a + Da u
    Ca = np.zeros((2, na))
    Da = np.zeros((2, 2))
    for b in range(2):
        if b in amp_idx:
            Ca[b, amp_idx.index(b)] = 1.0
        else:
            Da[b, b] = 1.0
    n = mf.omega.size
    Aq = np.zeros((2 * n, 2 * n))
    Bq = np.zeros((2 * n, 2))    # from the amplifier outputs o
    Cq = np.zeros((2, 2 * n))
    for i in range(n):
        w, z = mf.omega[i], mf.zeta[i]
        Aq[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0.0, w], [-w, -2 * z * w]]
        Bq[2 * i + 1, mf.input_index[i]] = w
        Cq[:, 2 * i] = mf.gain[i]
    sensors = []
    for a in range(2):
        As, Bs, Cs, Ds = (np.asarray(M, dtype=float) for M in mf.sensor_ss[a])
        if As.shape[0] > 0:
            # diagonal similarity for scale (companion forms span w^n)
            As_b, T = sla.matrix_balance(As, permute=False, separate=False)
            Tinv = np.diag(1.0 / np.diag(T))
            As, Bs, Cs = As_b, Tinv @ Bs, Cs @ T
        sensors.append((As, Bs, Cs, Ds))
    return mf, (Aa, Ba, Ca, Da), (Aq, Bq, Cq), sensors


def _dense(stage):
    """Return the full continuous (A, B, Cv, Dv, Cm, Dm) of the chain (no transforms)."""
    mf, (Aa, Ba, Ca, Da), (Aq, Bq, Cq), sensors = _chain(stage)
    na, nq = Aa.shape[0], Aq.shape[0]
    D = mf.D
    # upstream U = [a; q]: a' = Aa a + Ba u ; q' = Aq q + Bq (Ca a + Da u)
    AU = np.block([[Aa, np.zeros((na, nq))], [Bq @ Ca, Aq]])
    BU = np.vstack([Ba, Bq @ Da])
    CmU = np.hstack([D @ Ca, Cq])
    DmU = D @ Da
    ns = [s[0].shape[0] for s in sensors]
    N = na + nq + sum(ns)
    A = np.zeros((N, N))
    B = np.zeros((N, 2))
    A[:na + nq, :na + nq] = AU
    B[:na + nq] = BU
    Cv = np.zeros((2, N))
    Dv = np.zeros((2, 2))
    off = na + nq
    for a, (As, Bs, Cs, Ds) in enumerate(sensors):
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


def _frf_error(stage, blocks: LinearBlocks) -> float:
    """Max relative error of the block realization vs stage.frf with the delay removed."""
    mf = stage.modal()
    f = np.concatenate([[0.0, 10.0, 100.0, 1000.0], mf.omega / (2 * np.pi), [15e3, 30e3]])
    G = stage.frf(f)
    G = G * np.exp(2j * np.pi * f[:, None, None] * mf.delay_s[None, :, None])
    H = np.zeros_like(G)
    n_off = 0
    resp = []
    for Ab, Bb in zip(blocks.A, blocks.B):
        k = Ab.shape[0]
        resp.append((n_off, k, Ab, Bb))
        n_off += k
    for fi, fk in enumerate(f):
        s = 2j * np.pi * fk
        X = np.zeros((n_off, 2), dtype=complex)
        for off, k, Ab, Bb in resp:
            X[off:off + k] = np.linalg.solve(s * np.eye(k) - Ab, Bb)
        H[fi] = blocks.Cv @ X + blocks.Dv
    scale = np.maximum(np.abs(G), np.max(np.abs(G), axis=0, keepdims=True) * 1e-3)
    return float(np.max(np.abs(H - G) / scale))


def linear_blocks(stage) -> LinearBlocks:
    """Return the decoupled continuous block-diagonal realization of the stage's linear part."""
    mf, (Aa, Ba, Ca, Da), (Aq, Bq, Cq), sensors = _chain(stage)
    na, nq = Aa.shape[0], Aq.shape[0]
    D = mf.D
    ok = True
    try:
        # modes <- amplifiers: Aq X - X Aa = Bq Ca
        X = sla.solve_sylvester(Aq, -Aa, Bq @ Ca) if na and nq else np.zeros((nq, na))
        AU = sla.block_diag(Aa, Aq) if na + nq else np.zeros((0, 0))
        BU = np.vstack([Ba, X @ Ba + Bq @ Da])
        # m = Cq q + D (Ca a + Da u), q = z - X a
        CmU = np.hstack([D @ Ca - Cq @ X, Cq])
        DmU = D @ Da
        A_list, B_list = [], []
        for i in range(na):
            A_list.append(Aa[i:i + 1, i:i + 1])
            B_list.append(BU[i:i + 1])
        for i in range(nq // 2):
            A_list.append(Aq[2 * i:2 * i + 2, 2 * i:2 * i + 2])
            B_list.append(BU[na + 2 * i:na + 2 * i + 2])
        nU = na + nq
        ns = [s[0].shape[0] for s in sensors]
        N = nU + sum(ns)
        Cv = np.zeros((2, N))
        Dv = np.zeros((2, 2))
        off = nU
        for a, (As, Bs, Cs, Ds) in enumerate(sensors):
            k = ns[a]
            if k:
                Y = sla.solve_sylvester(As, -AU, Bs @ CmU[a:a + 1]) if nU else np.zeros((k, 0))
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
        ok = all(np.all(np.isfinite(M)) for M in [Cv, Cm, *B_list])
    except (np.linalg.LinAlgError, ValueError):
        ok = False
    if ok:
        blocks = LinearBlocks(A=A_list, B=B_list, Cv=Cv, Dv=Dv, Cm=Cm, Dm=DmU, decoupled=True, frf_check=0.0)
        err = _frf_error(stage, blocks)
        if err < 1e-9:
            return LinearBlocks(A=A_list, B=B_list, Cv=Cv, Dv=Dv, Cm=Cm, Dm=DmU, decoupled=True, frf_check=err)
    A, B, Cv, Dv, Cm, Dm = _dense(stage)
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


def default_oversample(stage) -> int:
    """Return the smallest M in 1..16 that makes both sensor delays whole substeps (else 16).

    The DAC holds u over each controller period and every nonlinearity acts on that held
    value, so the exact ZOH discretization is exact at any M; M only sets how finely the
    sensor's transport delay is resolved (yong2009: 50 us = 2 samples at 40 kHz, so M = 1).
    """
    fs = stage.fs
    delays = [stage.axes[a].sensor.delay_s for a in AXES]
    for M in range(1, MAX_OVERSAMPLE + 1):
        d = [tau * fs * M for tau in delays]
        if all(abs(x - round(x)) <= DELAY_TOL * max(1.0, abs(x)) for x in d):
            return M
    return MAX_OVERSAMPLE


def creep_terms(per_decade: float, tau_min_s: float, tau_max_s: float, dt_s: float, per_decade_terms: int = 2):
    """Return (a, alpha, tau): weights, per-sample factors 1 - exp(-dt/tau), time constants.

    Relaxations log-spaced at least ``per_decade_terms`` per decade from tau_min to tau_max
    (n terms, spacing s = log10(tau_max/tau_min)/(n-1) decades) with equal weights
    a = per_decade s: for tau_min << t << tau_max the step response
    sum_i a (1 - exp(-t/tau_i)) grows by ``per_decade`` per decade of t.
    """
    if per_decade == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    decades = math.log10(tau_max_s / tau_min_s)
    n = max(1, int(math.ceil(decades * per_decade_terms - 1e-9))) + 1
    tau = tau_min_s * np.logspace(0.0, decades, n)
    a = np.full(n, per_decade * decades / (n - 1))          # weight = rate x spacing in decades
    alpha = -np.expm1(-dt_s / tau)
    return a, alpha, tau


def stage_coefficients(stage, *, oversample: int | None = None) -> StageCoefficients:
    """Return the coefficients of ``ns_stage_cfg`` for ``stage`` (all effects' parameters).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    oversample : int, optional
        Substeps per controller period (1..256); default ``default_oversample(stage)``.
    """
    if oversample is None:
        M = default_oversample(stage)
    else:
        if isinstance(oversample, bool) or not isinstance(oversample, (int, np.integer)) or not 1 <= oversample <= 256:
            raise ValueError(f"oversample must be an integer in [1, 256]; got {oversample!r}")
        M = int(oversample)
    dt = stage.dt
    h = dt / M
    blocks = linear_blocks(stage)
    phis, gams = [], []
    for Ab, Bb in zip(blocks.A, blocks.B):
        P, G = zoh_block(Ab, Bb, h)
        phis.append(P.ravel())
        gams.append(G)
    sg = np.array([stage.sensor_gain(a) for a in AXES])
    delays = np.array([stage.axes[a].sensor.delay_s for a in AXES])
    dsub = np.rint(delays / h).astype(int)
    # OU knots at most tau/1e4 apart (an OU increment over that is 1.4 % of sigma; the
    # straight line between knots is then far below the sensor noise), at most 64 samples.
    tau_min_drift = min(stage.axes[a].drift.tau_s for a in AXES)
    decim = int(max(1, min(64, math.floor(tau_min_drift / 1e4 / dt))))
    axis = []
    conv = stage.converters
    for a in AXES:
        ax = stage.axes[a]
        amp = ax.amplifier
        span = amp.v_max - amp.v_min
        ops = pi_operators(ax.hysteresis.loop_width, ax.hysteresis.operators, span)
        ca, calpha, _ = creep_terms(ax.creep.per_decade, ax.creep.tau_min_s, ax.creep.tau_max_s, dt)
        phi = math.exp(-decim * dt / ax.drift.tau_s)
        axis.append({
            "dac_range_v": conv.range_v, "dac_lsb_v": conv.lsb_v,
            "amp_gain": amp.gain, "amp_bias_v": amp.bias_v, "v_min": amp.v_min, "v_max": amp.v_max,
            "n_play": int(ops.r.size), "play_r": np.ascontiguousarray(ops.r), "play_w": np.ascontiguousarray(ops.w),
            "n_creep": int(ca.size), "creep_a": np.ascontiguousarray(ca), "creep_alpha": np.ascontiguousarray(calpha),
            "sensor_gain_m_per_v": ax.sensor.gain_m_per_v,
            "noise_sigma_v": ax.sensor.noise_m_per_rthz * math.sqrt(stage.fs / 2.0) / ax.sensor.gain_m_per_v,
            "adc_range_v": conv.range_v, "adc_lsb_v": conv.lsb_v,
            "drift_rate_m_per_s": ax.drift.rate_m_per_s, "drift_phi": phi,
            "drift_sigma_m": ax.drift.random_m, "drift_innov_m": ax.drift.random_m * math.sqrt(max(0.0, 1.0 - phi * phi)),
        })
    return StageCoefficients(
        dt_s=dt, oversample=M,
        block_size=np.array([Ab.shape[0] for Ab in blocks.A], dtype=np.int32),
        phi=np.ascontiguousarray(np.concatenate(phis)) if phis else np.zeros(0),
        gamma=np.ascontiguousarray(np.vstack(gams)) if gams else np.zeros((0, 2)),
        c_v=np.ascontiguousarray(blocks.Cv), c_p=np.ascontiguousarray(blocks.Cm * sg[:, None]),
        d_v=np.ascontiguousarray(blocks.Dv), d_p=np.ascontiguousarray(blocks.Dm * sg[:, None]),
        delay_sub=(int(dsub[0]), int(dsub[1])), delay_error_s=dsub * h - delays, drift_decim=decim,
        axis=tuple(axis),
        meta={"decoupled": blocks.decoupled, "frf_check": blocks.frf_check, "stage": stage.name},
    )


def discrete_frf(stage, freq_hz) -> np.ndarray:
    """Return the FRF the simulator realizes from DAC u[k] to ADC v[k], shape (n, 2, 2).

    With every nonlinear effect off, ``simulate_drive`` is exactly the LTI system
    H(z) = z^-d [Cv (zI - Phi)^-1 Gamma + Dv z^-1] (d = sensor delay in samples), the
    zero-order-hold equivalent of ``stage.frf``: at low frequency H(e^{jwT}) ~
    stage.frf(f) e^{-jwT/2} (the hold's half-sample lag), with the hold's sinc and aliasing
    above. Identification against a simulated stage should compare with this, not with
    ``stage.frf``. Needs whole-sample sensor delays (oversample 1), as in yong2009.
    """
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    if f.ndim != 1 or not np.all(np.isfinite(f)) or np.any(f < 0) or np.any(f > stage.fs / 2):
        raise ValueError(f"freq_hz must be a 1-D array of frequencies in [0, fs/2 = {stage.fs / 2:g}] Hz")
    if default_oversample(stage) != 1:
        raise ValueError("discrete_frf needs sensor delays that are whole controller samples; "
                         f"got {[stage.axes[a].sensor.delay_s for a in AXES]} s at fs = {stage.fs:g} Hz")
    co = stage_coefficients(stage, oversample=1)
    z = np.exp(2j * np.pi * f * co.dt_s)
    H = np.zeros((f.size, 2, 2), dtype=complex)
    off, poff = 0, 0
    for m in co.block_size:
        P = co.phi[poff:poff + m * m].reshape(m, m)
        G = co.gamma[off:off + m]
        for i, zi in enumerate(z):
            X = np.linalg.solve(zi * np.eye(m) - P, G)
            H[i] += co.c_v[:, off:off + m] @ X
        off += m
        poff += m * m
    H += co.d_v[None] / z[:, None, None]
    d = np.array(co.delay_sub)
    return H * (z[:, None, None] ** -d[None, :, None])
