"""The numbers the C simulator runs on: the stage's linear part in decoupled block-diagonal
form, exactly ZOH-discretized (``nanoscan.sim.linear``), plus the per-axis actuator, sensor
and drift coefficients (``ns_stage_cfg``, csrc/include/nanoscan/ns_stage.h).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nanoscan import _core
from nanoscan.errors import ConfigError, SimulationError
from nanoscan.formats import AXES
from nanoscan.sim.hysteresis import pi_operators
from nanoscan.sim.linear import LinearBlocks, linear_blocks, zoh_block, zoh_blocks  # noqa: F401  (old home)

MAX_OVERSAMPLE = 16          # auto-selection searches 1..16
DELAY_TOL = 1e-6             # relative: a delay is "an integer number of substeps" within this


@dataclass(frozen=True)
class StageCoefficients:
    """Everything ``ns_stage_cfg`` (csrc/include/nanoscan/ns_stage.h) holds, as arrays.

    Attributes
    ----------
    dt_s : float
        Controller period T [s].
    oversample : int
        Substeps M per period.
    block_size : numpy.ndarray
        int32 (n_blocks,): sizes of the diagonal blocks, non-decreasing.
    phi, gamma : numpy.ndarray
        The ZOH-discretized blocks over T / M (row-major, concatenated) and the (n_states, 2)
        input matrix.
    c_v, c_p, d_v, d_p : numpy.ndarray
        Output maps to the pre-delay sensor signal [V] and to the true position [m].
    delay_sub : tuple of int
        Sensor delays [substeps]; ``delay_error_s`` their rounding [s].
    drift_decim : int
        OU knots every drift_decim samples (linear in between).
    axis : tuple of dict
        The ``ns_axis_cfg`` fields of x and y.
    meta : dict
        ``decoupled``, ``frf_check`` (of ``linear_blocks``) and the stage's name.
    """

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


def default_oversample(stage) -> int:
    """Return the smallest M in 1..16 that makes both sensor delays whole substeps (else 16).

    The DAC holds u over each controller period and every nonlinearity acts on that held
    value, so the exact ZOH discretization is exact at any M; M only sets how finely the
    sensor's transport delay is resolved (yong2009: 50 us = 2 samples at 40 kHz, so M = 1).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage (sample rate ``stage.fs_hz`` [Hz], sensor delays [s]).

    Returns
    -------
    int
        M in 1..16.
    """
    fs_hz = stage.fs_hz
    delays = [stage.axes[a].sensor.delay_s for a in AXES]
    for M in range(1, MAX_OVERSAMPLE + 1):
        d = [tau * fs_hz * M for tau in delays]
        if all(abs(x - round(x)) <= DELAY_TOL * max(1.0, abs(x)) for x in d):
            return M
    return MAX_OVERSAMPLE


def creep_terms(per_decade: float, tau_min_s: float, tau_max_s: float, fs_hz: float | None = None,
                per_decade_terms: int = 2, *, dt_s: float | None = None):
    """Return (a, alpha, tau): weights, per-sample factors 1 - exp(-T/tau), time constants.

    Relaxations log-spaced at least ``per_decade_terms`` per decade from tau_min to tau_max
    (n terms, spacing s = log10(tau_max/tau_min)/(n-1) decades) with equal weights
    a = per_decade s: for tau_min << t << tau_max the step response
    sum_i a (1 - exp(-t/tau_i)) grows by ``per_decade`` per decade of t.

    Parameters
    ----------
    per_decade : float
        Growth per decade of time, as a fraction of the step.
    tau_min_s, tau_max_s : float
        Shortest and longest time constant [s].
    fs_hz : float
        Sample rate [Hz] (T = 1 / fs_hz).
    per_decade_terms : int, optional
        Relaxations per decade at least (default 2).
    dt_s : float, optional
        The sample period T [s] instead of ``fs_hz`` (the older keyword).

    Returns
    -------
    tuple of numpy.ndarray
        a, alpha, tau (all empty when per_decade is 0).

    Raises
    ------
    ConfigError
        Neither or both of fs_hz and dt_s given, or a non-positive one.
    """
    if (fs_hz is None) == (dt_s is None):
        raise ConfigError(f"creep_terms needs exactly one of fs_hz and dt_s; got fs_hz={fs_hz!r}, dt_s={dt_s!r}")
    T = dt_s if dt_s is not None else 1.0 / fs_hz if fs_hz > 0 else -1.0
    if not T > 0:
        raise ConfigError(f"creep_terms: the sample rate must be > 0; got fs_hz={fs_hz!r}, dt_s={dt_s!r}")
    if per_decade == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    decades = math.log10(tau_max_s / tau_min_s)
    n = max(1, int(math.ceil(decades * per_decade_terms - 1e-9))) + 1
    tau = tau_min_s * np.logspace(0.0, decades, n)
    a = np.full(n, per_decade * decades / (n - 1))          # weight = rate x spacing in decades
    alpha = -np.expm1(-T / tau)
    return a, alpha, tau


def _oversample_of(stage, oversample) -> int:
    if oversample is None:
        return default_oversample(stage)
    if isinstance(oversample, bool) or not isinstance(oversample, (int, np.integer)) or not 1 <= oversample <= 256:
        raise ConfigError(f"oversample must be an integer in [1, 256]; got {oversample!r}")
    return int(oversample)


def _axis_cfg(stage, a: str, decim: int) -> dict:
    """Return the ns_axis_cfg fields of axis ``a`` (converters, amplifier, hysteresis, creep,
    sensor, drift; the OU wander for knots every ``decim`` samples)."""
    dt_s, conv, ax = stage.dt_s, stage.converters, stage.axes[a]
    amp = ax.amplifier
    ops = pi_operators(ax.hysteresis.loop_width, ax.hysteresis.operators, amp.v_max - amp.v_min)
    ca, calpha, _ = creep_terms(ax.creep.per_decade, ax.creep.tau_min_s, ax.creep.tau_max_s, dt_s=dt_s)
    phi = math.exp(-decim * dt_s / ax.drift.tau_s)
    return {
        "dac_range_v": conv.range_v, "dac_lsb_v": conv.lsb_v,
        "amp_gain": amp.gain, "amp_bias_v": amp.bias_v, "v_min": amp.v_min, "v_max": amp.v_max,
        "n_play": int(ops.r.size), "play_r": np.ascontiguousarray(ops.r), "play_w": np.ascontiguousarray(ops.w),
        "n_creep": int(ca.size), "creep_a": np.ascontiguousarray(ca), "creep_alpha": np.ascontiguousarray(calpha),
        "sensor_gain_m_per_v": ax.sensor.gain_m_per_v,
        "noise_sigma_v": ax.sensor.noise_m_per_rthz * math.sqrt(stage.fs_hz / 2.0) / ax.sensor.gain_m_per_v,
        "adc_range_v": conv.range_v, "adc_lsb_v": conv.lsb_v,
        "drift_rate_m_per_s": ax.drift.rate_m_per_s, "drift_phi": phi,
        "drift_sigma_m": ax.drift.random_m, "drift_innov_m": ax.drift.random_m * math.sqrt(max(0.0, 1.0 - phi * phi)),
    }


def _sorted_by_size(blocks: LinearBlocks) -> LinearBlocks:
    """``blocks`` with its blocks in non-decreasing size (ns_stage_check demands it), states and
    output columns permuted with them (stable: an already sorted realization is unchanged)."""
    sizes = [Ab.shape[0] for Ab in blocks.A]
    order = sorted(range(len(sizes)), key=lambda i: sizes[i])
    if order == list(range(len(sizes))):
        return blocks
    offs = np.cumsum([0] + sizes)
    cols = np.concatenate([np.arange(offs[i], offs[i + 1]) for i in order])
    return LinearBlocks(A=[blocks.A[i] for i in order], B=[blocks.B[i] for i in order], Cv=blocks.Cv[:, cols],
                        Dv=blocks.Dv, Cm=blocks.Cm[:, cols], Dm=blocks.Dm, decoupled=blocks.decoupled,
                        frf_check=blocks.frf_check)


def stage_coefficients(stage, *, oversample: int | None = None) -> StageCoefficients:
    """Return the coefficients of ``ns_stage_cfg`` for ``stage`` (all effects' parameters).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage (sample period ``stage.dt_s`` [s]).
    oversample : int, optional
        Substeps per controller period (1..256); default ``default_oversample(stage)``.

    Returns
    -------
    StageCoefficients
        Arrays for ``nanoscan._core.sim_run`` (``cfg_dict``) and the C export.

    Raises
    ------
    ConfigError
        ``oversample`` out of range, or an effect parameter out of range (hysteresis).
    SimulationError
        The linear part cannot be realized (``nanoscan.sim.linear.linear_blocks``).
    """
    M = _oversample_of(stage, oversample)
    dt_s = stage.dt_s
    h = dt_s / M
    for a in AXES:
        d = stage.axes[a].sensor.delay_s / h
        if not 0 <= d <= _core.NS_STAGE_MAX_DELAY:
            raise ConfigError(f"axes.{a}.sensor.delay_s must be in [0, {_core.NS_STAGE_MAX_DELAY} substeps of "
                              f"{h:g} s] for the simulator; got {stage.axes[a].sensor.delay_s!r} s")
    with np.errstate(all="ignore"):          # overflow shows as non-finite output, refused below
        blocks = _sorted_by_size(linear_blocks(stage))
        phis, gams = zoh_blocks(blocks.A, blocks.B, h)
        co = _assemble(stage, M, blocks, phis, gams)
    bad = [k for k in ("phi", "gamma", "c_v", "c_p", "d_v", "d_p") if not np.all(np.isfinite(getattr(co, k)))]
    bad += [f"axis {a}" for a, ax in zip(AXES, co.axis) if not all(np.all(np.isfinite(v)) for v in ax.values())]
    if bad:
        raise SimulationError(f"stage {stage.name!r}: its simulator coefficients are not finite ({', '.join(bad)}); "
                              "a stage parameter is too large or too small for float64")
    return co


def _assemble(stage, M: int, blocks: LinearBlocks, phis: list, gams: list) -> StageCoefficients:
    dt_s = stage.dt_s
    h = dt_s / M
    sg = np.array([stage.sensor_gain(a) for a in AXES])
    delays = np.array([stage.axes[a].sensor.delay_s for a in AXES])
    dsub = np.rint(delays / h).astype(int)
    # OU knots at most tau/1e4 apart (an OU increment over that is 1.4 % of sigma; the
    # straight line between knots is then far below the sensor noise), at most 64 samples.
    tau_min_drift = min(stage.axes[a].drift.tau_s for a in AXES)
    decim = int(max(1, min(64, math.floor(tau_min_drift / 1e4 / dt_s))))
    return StageCoefficients(
        dt_s=dt_s, oversample=M,
        block_size=np.array([Ab.shape[0] for Ab in blocks.A], dtype=np.int32),
        phi=np.ascontiguousarray(np.concatenate([P.ravel() for P in phis])) if phis else np.zeros(0),
        gamma=np.ascontiguousarray(np.vstack(gams)) if gams else np.zeros((0, 2)),
        c_v=np.ascontiguousarray(blocks.Cv), c_p=np.ascontiguousarray(blocks.Cm * sg[:, None]),
        d_v=np.ascontiguousarray(blocks.Dv), d_p=np.ascontiguousarray(blocks.Dm * sg[:, None]),
        delay_sub=(int(dsub[0]), int(dsub[1])), delay_error_s=dsub * h - delays, drift_decim=decim,
        axis=tuple(_axis_cfg(stage, a, decim) for a in AXES),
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

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage.
    freq_hz : array_like of float
        Frequencies [Hz] in [0, stage.fs_hz / 2].

    Returns
    -------
    numpy.ndarray
        Complex (n, 2, 2), H[:, a, b] = v_a / u_b.

    Raises
    ------
    ConfigError
        Frequencies out of range, or sensor delays that are not whole samples.
    """
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    if f.ndim != 1 or not np.all(np.isfinite(f)) or np.any(f < 0) or np.any(f > stage.fs_hz / 2):
        raise ConfigError(f"freq_hz must be a 1-D array of frequencies in [0, fs/2 = {stage.fs_hz / 2:g}] Hz")
    if default_oversample(stage) != 1:
        raise ConfigError("discrete_frf needs sensor delays that are whole controller samples; "
                         f"got {[stage.axes[a].sensor.delay_s for a in AXES]} s at fs = {stage.fs_hz:g} Hz")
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
