"""The quantized controller in the closed loop: the simulator's stage, stepped sample by sample,
with the exact integer controller (``nanoscan.export.fixed``) computing every DAC code.

``nanoscan.sim.simulate`` runs the loop in one C call with a float64 controller. Here the same
C stage (``ns_stage_sample`` / ``ns_stage_step`` of csrc/include/nanoscan/ns_stage.h, the
functions ``ns_sim_run`` calls, exported by the ``nanoscan._core`` extension) is driven from
Python one sample at a time, so the integer step sits in the loop exactly as on a target:

    ADC code   V_k = v_adc / lsb (the simulator's ADC, quantization on, gives whole codes)
    reference  R_k = rint(r_m / sensor_gain / lsb), within the 16-bit codes
    controller U_k, mask = FixedStep.step(R_k, V_k)
    DAC        u = U_k lsb + u_ff[k] [V], applied at k (or k + 1 with the "delay" effect),
               as ``simulate`` applies its controller's output.

Same stage, effects and seed as ``simulate`` (the noise and drift streams are the same).
``integer_loop(fx)`` makes every scan (``nanoscan.scan.raster_scan``: Table 1's, the ILC's iterations)
run with this loop for as long as the ``with`` block lasts.
"""
from __future__ import annotations

import contextlib
import ctypes

import numpy as np

from nanoscan import _core
from nanoscan.errors import ConfigError, SimulationError
from nanoscan.export.fixed import FixedRealization, FixedStep
from nanoscan.formats import AXES
from nanoscan.scan.raster_scan import closed_loop_simulator
from nanoscan.sim import SimResult
from nanoscan.sim import core as simcore

_D = ctypes.c_double
_PD = ctypes.POINTER(ctypes.c_double)


class _Axis(ctypes.Structure):
    _fields_ = [("dac_range_v", _D), ("dac_lsb_v", _D), ("amp_gain", _D), ("amp_bias_v", _D), ("v_min", _D),
                ("v_max", _D), ("n_play", ctypes.c_int), ("play_r", _PD), ("play_w", _PD), ("n_creep", ctypes.c_int),
                ("creep_a", _PD), ("creep_alpha", _PD), ("sensor_gain_m_per_v", _D), ("noise_sigma_v", _D),
                ("adc_range_v", _D), ("adc_lsb_v", _D), ("drift_rate_m_per_s", _D), ("drift_phi", _D),
                ("drift_sigma_m", _D), ("drift_innov_m", _D)]


class _Cfg(ctypes.Structure):
    _fields_ = [("dt_s", _D), ("oversample", ctypes.c_int), ("n_states", ctypes.c_int), ("n_blocks", ctypes.c_int),
                ("block_size", ctypes.POINTER(ctypes.c_int)), ("phi", _PD), ("gamma", _PD), ("c_v", _PD),
                ("c_p", _PD), ("d_v", _D * 4), ("d_p", _D * 4), ("delay_sub", ctypes.c_int * 2),
                ("drift_decim", ctypes.c_int), ("axis", _Axis * 2)]


_STAGE_BYTES = 1 << 16      # room for ns_stage (its private part is a few hundred bytes)


def _lib():
    lib = ctypes.CDLL(_core.__file__)
    for name in ("ns_stage_init", "ns_stage_sample", "ns_stage_step", "ns_stage_work_len"):
        if not hasattr(lib, name):
            raise SimulationError(f"the C core does not export {name}: the stepped loop needs it")
    lib.ns_stage_work_len.restype = ctypes.c_size_t
    lib.ns_stage_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, _PD, ctypes.c_size_t, ctypes.c_uint64,
                                  ctypes.c_uint]
    lib.ns_stage_sample.argtypes = [ctypes.c_void_p, _PD, _PD]
    lib.ns_stage_step.argtypes = [ctypes.c_void_p, _PD, _PD, ctypes.POINTER(ctypes.c_int)]
    return lib


def _arr(a, ctype=_D):
    a = np.ascontiguousarray(a, dtype=np.float64 if ctype is _D else np.int32)
    return a, a.ctypes.data_as(ctypes.POINTER(ctype))


def _cfg(co) -> tuple:
    """Return (ns_stage_cfg, the arrays it points into: keep them alive)."""
    keep = []

    def ptr(a, ctype=_D):
        arr, p = _arr(a, ctype)
        keep.append(arr)
        return p
    axes = []
    for ax in co.axis:
        axes.append(_Axis(ax["dac_range_v"], ax["dac_lsb_v"], ax["amp_gain"], ax["amp_bias_v"], ax["v_min"], ax["v_max"],
                          ax["n_play"], ptr(ax["play_r"]), ptr(ax["play_w"]), ax["n_creep"], ptr(ax["creep_a"]),
                          ptr(ax["creep_alpha"]), ax["sensor_gain_m_per_v"], ax["noise_sigma_v"], ax["adc_range_v"],
                          ax["adc_lsb_v"], ax["drift_rate_m_per_s"], ax["drift_phi"], ax["drift_sigma_m"],
                          ax["drift_innov_m"]))
    cfg = _Cfg(co.dt_s, co.oversample, co.n_states, int(co.block_size.size), ptr(co.block_size, ctypes.c_int),
               ptr(co.phi), ptr(co.gamma), ptr(co.c_v), ptr(co.c_p), (_D * 4)(*co.d_v.ravel()),
               (_D * 4)(*co.d_p.ravel()), (ctypes.c_int * 2)(*co.delay_sub), co.drift_decim, (_Axis * 2)(*axes))
    return cfg, keep


class SteppedStage:
    """The simulator's C stage, one sample per call: ``sample()`` then ``step(u)``, as ns_stage.h says."""

    def __init__(self, stage, *, seed=0, effects=None, oversample=None):
        self.eff = simcore._effects(effects)
        self.seed = simcore._seed(seed)
        self.co = simcore._coefficients(stage, simcore._oversample(oversample))
        self.lib = _lib()
        self.cfg, self._keep = _cfg(self.co)
        n = self.lib.ns_stage_work_len(ctypes.byref(self.cfg))
        if n == 0:
            raise SimulationError(f"ns_stage_work_len refused the coefficients of stage {stage.name!r}")
        self.work = np.zeros(n)
        self.st = ctypes.create_string_buffer(_STAGE_BYTES)
        st = self.lib.ns_stage_init(self.st, ctypes.byref(self.cfg), self.work.ctypes.data_as(_PD), n, self.seed,
                                    simcore._flags(self.eff))
        if st != _core.NS_OK:
            raise SimulationError(f"ns_stage_init failed with status {st}")
        self.v, self.p, self.u, self.ud = (np.zeros(2) for _ in range(4))
        self.sat = (ctypes.c_int * 2)()

    def sample(self) -> tuple:
        """Return (ADC reading [V], true position [m]) at the current sample."""
        s = self.lib.ns_stage_sample(self.st, self.v.ctypes.data_as(_PD), self.p.ctypes.data_as(_PD))
        if s != _core.NS_OK:
            raise SimulationError(f"the stage output stopped being finite (status {s})")
        return self.v, self.p

    def step(self, u) -> tuple:
        """Apply DAC values ``u`` [V] for one period; return (converted u [V], saturated flags)."""
        self.u[:] = u
        s = self.lib.ns_stage_step(self.st, self.u.ctypes.data_as(_PD), self.ud.ctypes.data_as(_PD), self.sat)
        if s != _core.NS_OK:
            raise SimulationError(f"the DAC value stopped being finite (status {s})")
        return self.ud, (self.sat[0], self.sat[1])


def _codes(x: np.ndarray, lsb: float) -> np.ndarray:
    return np.clip(np.rint(x / lsb), -32768, 32767).astype(np.int64)


def simulate_fixed(stage, reference, fx: FixedRealization, *, seed=0, effects=None, oversample=None,
                   u_ff=None, ff_in_step: bool = True) -> SimResult:
    """Return the ``SimResult`` of tracking ``reference`` on ``stage`` with the integer controller ``fx``.

    As ``nanoscan.sim.simulate`` (same stage, effects, seed streams and computation delay), with
    ``u = U lsb`` from the exact integer step in place of the float controller (``u_ff`` added
    inside the step, see ``ff_in_step``).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage; its converters must be the ones ``fx`` was scaled for.
    reference : (N, 2) array_like
        Target positions [m].
    fx : FixedRealization
        The integer controller (``nanoscan.export.fixed.fixed_realization``).
    seed, effects, oversample, u_ff
        As ``simulate``.
    ff_in_step : bool
        True: ``u_ff`` enters the integer step's output rows before their rounding (one rounding,
        as the float loop's DAC does once); False: it is added to the step's DAC code in volts,
        so the DAC rounds the sum again (two roundings: +0.2 codes rms of drive noise measured).

    Returns
    -------
    SimResult

    Raises
    ------
    ConfigError
        A bad argument, or converters other than those ``fx`` was scaled for.
    SimulationError
        The loop diverged.
    """
    ref = simcore._array_n2(reference, "reference", "positions in metres")
    n = ref.shape[0]
    ff = simcore._feedforward(u_ff, n)
    lsb = float(stage.converters.lsb_v)
    if abs(lsb - fx.lsb_in_v) > 1e-15 * lsb:
        raise ConfigError(f"stage converters: {lsb:g} V per code, but the controller was scaled for {fx.lsb_in_v:g}")
    sg = np.array([stage.sensor_gain(a) for a in AXES])
    R = _codes(ref / sg, lsb)
    ss = SteppedStage(stage, seed=seed, effects=effects, oversample=oversample)
    delay = ss.eff["delay"]
    ctl = FixedStep(fx)
    pos, meas, udac = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    sat = np.zeros(2, dtype=np.int64)
    pending = np.zeros(2)
    for k in range(n):
        v, p = ss.sample()
        meas[k], pos[k] = v, p
        if ff is None or ff_in_step:
            U, _ = ctl.step(R[k], _codes(v, lsb), None if ff is None else ff[k] / lsb)
            c = U * lsb
        else:
            U, _ = ctl.step(R[k], _codes(v, lsb))
            c = U * lsb + ff[k]
        applied, pending = (pending, c) if delay else (c, pending)
        ud, s = ss.step(applied)
        udac[k] = ud
        sat += s
    return SimResult(t=np.arange(n) * stage.dt_s, ref=ref, position=pos, measured=meas * sg, measured_v=meas,
                     control=udac, saturated_samples=sat, adc_clipped_samples=np.zeros(2, dtype=np.int64),
                     effects=ss.eff, seed=ss.seed, oversample=ss.co.oversample, closed_loop=True)


@contextlib.contextmanager
def integer_loop(fx: FixedRealization):
    """Within the block, every closed-loop scan of ``nanoscan.scan.raster_scan`` (``run_scan``,
    ``simulate_raster``, hence Table 1 and the ILC's iterations) runs ``simulate_fixed`` with ``fx``
    in place of its float controller; open-loop scans are unchanged."""
    def fixed(stage, reference, controller=None, **kw):
        return simulate_fixed(stage, reference, fx, **kw)
    with closed_loop_simulator(fixed):
        yield fx
