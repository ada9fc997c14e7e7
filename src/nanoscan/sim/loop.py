"""The discrete loop of a controller on a stage, built from the stage's linear model.

Plant (what the C simulator realizes with its nonlinear effects off, ``docs/robustness.md``):
the continuous chain amplifier -> modes -> sensor low-pass of ``stage``, driven through a
zero-order hold at ``stage.fs_hz``; the ADC samples the sensor output at the left limit of each
hold interval (v[k] = C x[k] + D u[k-1]); each sensor's transport delay tau_a = (m_a + f_a) T
(m_a whole samples, 0 <= f_a < 1) is exact:

    v_a[k] = C_a Phi((1 - f_a) T) x[k - m_a - 1] + (C_a Gamma((1 - f_a) T) + D_a) u[k - m_a - 1]

and the computation delay of ``stage.converters`` (c samples) delays u. The controller closes
the loop with u = K e, e = r - v (sensor volts), as in ``nanoscan.sim``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from nanoscan.formats import AXES
from nanoscan.formats.memory import check_memory
from nanoscan.stage.model import butterworth_ss
from nanoscan.errors import ArgumentError


@dataclass(frozen=True)
class Chain:
    """Continuous linear chain u [V] -> v [V] (sensor delays excluded), with mode bookkeeping.

    ``mode_states[name]`` lists the (position-like, velocity-like) state pairs of that mode's
    oscillators (one oscillator per driving input).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    mode_states: dict
    delay_s: np.ndarray


def _oscillators(stage, na: int):
    """Return the modal blocks (A, B from the amplifier outputs, C) and the state pairs per mode."""
    osc = [(m, b) for b in range(2) for m in stage.modes if m.gain[0][b] != 0.0 or m.gain[1][b] != 0.0]
    n = 2 * len(osc)
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    C = np.zeros((2, n))
    pairs: dict = {}
    for i, (m, b) in enumerate(osc):
        w, z = 2 * math.pi * m.freq_hz, m.damping
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0.0, w], [-w, -2 * z * w]]
        B[2 * i + 1, b] = w
        C[:, 2 * i] = [m.gain[0][b], m.gain[1][b]]
        pairs.setdefault(m.name, []).append((na + 2 * i, na + 2 * i + 1))
    return A, B, C, pairs


def chain(stage) -> Chain:
    """Return the continuous :class:`Chain` of ``stage`` (states: amplifiers, modes, sensor low-passes).

    Parameters
    ----------
    stage : nanoscan.stage.Stage

    Returns
    -------
    Chain
        Its frequency response equals ``stage.frf`` with the sensor delays removed.
    """
    amp_w = [2 * math.pi * stage.axes[a].amplifier.lowpass_hz for a in AXES]
    amp = [b for b in range(2) if math.isfinite(amp_w[b])]
    na = len(amp)
    Aa = np.diag([-amp_w[b] for b in amp]).reshape(na, na)
    Ba = np.zeros((na, 2))
    Ca = np.zeros((2, na))
    Da = np.eye(2)
    for i, b in enumerate(amp):
        Ba[i, b], Ca[b, i], Da[b, b] = amp_w[b], 1.0, 0.0
    Aq, Bq, Cq, pairs = _oscillators(stage, na)
    Dq = np.array(stage.feedthrough, dtype=float)
    sens = [butterworth_ss(stage.axes[a].sensor.lowpass_hz, stage.axes[a].sensor.lowpass_order) for a in AXES]
    As = sla.block_diag(*[np.asarray(s[0], float) for s in sens])
    Bs = sla.block_diag(*[np.asarray(s[1], float) for s in sens]).reshape(As.shape[0], 2)
    Cs = sla.block_diag(*[np.asarray(s[2], float) for s in sens]).reshape(2, As.shape[0])
    Ds = np.diag([float(np.asarray(s[3]).ravel()[0]) for s in sens])
    nq, ns = Aq.shape[0], As.shape[0]
    # u -> amplifier (a) -> modes (q, driven by o = Ca a + Da u) -> m = Cq q + Dq o -> sensor (s)
    A = np.zeros((na + nq + ns, na + nq + ns))
    A[:na, :na] = Aa
    A[na:na + nq, :na] = Bq @ Ca
    A[na:na + nq, na:na + nq] = Aq
    A[na + nq:, :na] = Bs @ Dq @ Ca
    A[na + nq:, na:na + nq] = Bs @ Cq
    A[na + nq:, na + nq:] = As
    B = np.vstack([Ba, Bq @ Da, Bs @ Dq @ Da])
    C = np.hstack([Ds @ Dq @ Ca, Ds @ Cq, Cs])
    D = Ds @ Dq @ Da
    delay = np.array([stage.axes[a].sensor.delay_s for a in AXES])
    return Chain(A=A, B=B, C=C, D=D, mode_states=pairs, delay_s=delay)


def zoh(A: np.ndarray, B: np.ndarray, h_s: float):
    """Return (Phi, Gamma) = the exact zero-order-hold discretization of (A, B) over ``h_s`` seconds."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * h_s, B * h_s
    E = sla.expm(M)
    return E[:n, :n], E[:n, n:]


def _delay_line(n: int, width: int):
    """Return (A, B, C) of n samples of pure delay on ``width`` channels (n >= 1)."""
    k = n * width
    A = np.zeros((k, k))
    A[width:, :-width] = np.eye(k - width)
    B = np.zeros((k, width))
    B[:width] = np.eye(width)
    C = np.zeros((width, k))
    C[:, -width:] = np.eye(width)
    return A, B, C


def series(first, second):
    """Return (A, B, C, D) of ``second`` after ``first`` (discrete or continuous, same time base)."""
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    n1, n2 = A1.shape[0], A2.shape[0]
    A = np.zeros((n1 + n2, n1 + n2))
    A[:n1, :n1], A[n1:, :n1], A[n1:, n1:] = A1, B2 @ C1, A2
    B = np.vstack([B1, B2 @ D1])
    C = np.hstack([D2 @ C1, C2])
    return A, B, C, D2 @ D1


def _sampled_outputs(ch: Chain, fs_hz: float):
    """Return (Phi, Gamma, Cw, Dw, lags): w[k] = Cw x[k] + Dw u[k] and v_a[k] = w_a[k - lags[a]]."""
    T = 1.0 / fs_hz
    Phi, Gam = zoh(ch.A, ch.B, T)
    Cw = np.zeros_like(ch.C)
    Dw = np.zeros_like(ch.D)
    lags = []
    for a in range(2):
        d = ch.delay_s[a] * fs_hz
        m = math.floor(d + 1e-9)
        f = max(0.0, d - m) if abs(d - round(d)) > 1e-9 else 0.0
        P_f, G_f = (Phi, Gam) if f == 0.0 else zoh(ch.A, ch.B, (1.0 - f) * T)
        Cw[a] = ch.C[a] @ P_f
        Dw[a] = ch.C[a] @ G_f + ch.D[a]
        lags.append(m + 1)
    return Phi, Gam, Cw, Dw, lags


#: Memory of the loop's matrices per state squared [bytes]: the plant's A, the closed loop's A and
#: LAPACK's eigenvalue workspace (a few copies of an N x N double matrix).
LOOP_BYTES_PER_STATE2 = 64


def discrete_plant(stage, *, computation_delay_samples: int | None = None):
    """Return (A, B, C, D) of the discrete plant from the controller output c[k] [V] to v[k] [V].

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    computation_delay_samples : int, optional
        Delay of c before the DAC (default ``stage.converters.computation_delay_samples``).

    Returns
    -------
    tuple of numpy arrays
        A discrete state-space (sample time ``1 / stage.fs_hz``) whose response at
        z = e^{j 2 pi f / fs} is the simulator's (module docstring).
    """
    c = stage.converters.computation_delay_samples if computation_delay_samples is None else int(computation_delay_samples)
    ch = chain(stage)
    Phi, Gam, Cw, Dw, lags = _sampled_outputs(ch, stage.fs_hz)
    n = Phi.shape[0]
    states = n + sum(lags) + 2 * max(c, 0)
    check_memory(LOOP_BYTES_PER_STATE2 * states**2,
                 f"the discrete loop of stage {stage.name!r} ({states} states with its delays in samples)")
    # Per-output delay lines of lags[a] samples, driven by w_a.
    blocks = [_delay_line(L, 1) for L in lags]
    nd = sum(b[0].shape[0] for b in blocks)
    A = np.zeros((n + nd, n + nd))
    B = np.zeros((n + nd, 2))
    C = np.zeros((2, n + nd))
    A[:n, :n], B[:n] = Phi, Gam
    off = n
    for a, (Al, Bl, Cl) in enumerate(blocks):
        k = Al.shape[0]
        A[off:off + k, off:off + k] = Al
        A[off:off + k, :n] = Bl @ Cw[a:a + 1]
        B[off:off + k] = Bl @ Dw[a:a + 1]
        C[a, off:off + k] = Cl[0]
        off += k
    plant = (A, B, C, np.zeros((2, 2)))
    if c > 0:
        Al, Bl, Cl = _delay_line(c, 2)
        plant = series((Al, Bl, Cl, np.zeros((2, 2))), plant)
    return plant


def controller_ss(controller):
    """Return (A, B, C, D) of ``controller`` as one 2x2 discrete system e [V] -> u [V].

    Parameters
    ----------
    controller : nanoscan.formats.Controller
        Per-axis SISO (block diagonal) or one 2x2.

    Returns
    -------
    tuple of numpy arrays
    """
    if controller.is_mimo:
        K = controller.xy
        return tuple(np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D))
    parts = [tuple(np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D)) for K in (controller.x, controller.y)]
    return tuple(sla.block_diag(*[p[i] for p in parts]) for i in range(4))


def closed_loop_a(plant, ctrl) -> np.ndarray:
    """Return the state matrix of the loop u = K(-v), v = P u (negative feedback, no algebraic loop).

    The plant must be strictly proper (it is: the ADC samples before the DAC updates).
    """
    Ap, Bp, Cp, Dp = plant
    Ak, Bk, Ck, Dk = ctrl
    if np.any(Dp):
        raise ArgumentError("the plant must be strictly proper (D = 0)")
    # u = Ck xk - Dk Cp xp ; xk+ = Ak xk - Bk Cp xp
    top = np.hstack([Ap - Bp @ Dk @ Cp, Bp @ Ck])
    bot = np.hstack([-Bk @ Cp, Ak])
    return np.vstack([top, bot])


def spectral_radius(stage, ctrl) -> float:
    """Return the largest closed-loop eigenvalue modulus of ``ctrl`` (controller_ss) on ``stage``.

    The loop is stable iff the result is < 1.
    """
    A = closed_loop_a(discrete_plant(stage), ctrl)
    return float(np.max(np.abs(np.linalg.eigvals(A))))
