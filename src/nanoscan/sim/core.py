"""simulate / simulate_drive: validate at the boundary, then one call into C (GIL released)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nanoscan import _core
from nanoscan.errors import ConfigError, DivergenceError, SimulationError
from nanoscan.formats import AXES
from nanoscan.sim.coeffs import stage_coefficients
from nanoscan.sim.controller_forms import MODAL_CHECK_RTOL, MODAL_CHECK_SAMPLES, MODAL_COND_MAX, as_discrete_ss as _as_discrete_ss, controller_tuples as _controller, modal_form, ss_tuple as _ss_tuple
from nanoscan.stage.model import Stage

EFFECTS = ("hysteresis", "creep", "drift", "noise", "quantization", "saturation", "delay")
# The C core's effect flags (ns_stage.h), exported by _core under their C names.
_FLAG = {name: getattr(_core, "NS_FX_" + name.upper()) for name in EFFECTS}


@dataclass(frozen=True)
class SimResult:
    """One simulated run, arrays indexed by controller sample k (t = k dt).

    Attributes
    ----------
    t : numpy.ndarray
        (N,) sample times [s].
    ref : numpy.ndarray
        (N, 2) reference positions [m] (zeros for ``simulate_drive``).
    position : numpy.ndarray
        (N, 2) true position [m], drift included.
    measured : numpy.ndarray
        (N, 2) the ADC reading times the sensor gain [m].
    measured_v : numpy.ndarray
        (N, 2) the ADC reading [V].
    control : numpy.ndarray
        (N, 2) the DAC output actually applied over [kT, (k+1)T) [V].
    saturated_samples : numpy.ndarray
        (2,) int: samples where the DAC range or the actuator limits clipped, per axis.
    adc_clipped_samples : numpy.ndarray
        (2,) int: samples where the ADC range clipped, per axis.
    effects : dict
        The effects in force, ``{name: bool}``.
    seed : int
        Seed of the noise and drift streams.
    oversample : int
        Substeps of the continuous stage per controller period.
    closed_loop : bool
        True when a controller closed the loop.
    """

    t: np.ndarray
    ref: np.ndarray
    position: np.ndarray
    measured: np.ndarray
    measured_v: np.ndarray
    control: np.ndarray
    saturated_samples: np.ndarray
    adc_clipped_samples: np.ndarray
    effects: dict = field(default_factory=dict)
    seed: int = 0
    oversample: int = 1
    closed_loop: bool = False

    @property
    def error(self) -> np.ndarray:
        """Return ref - position [m] (tracking error of the true position)."""
        return self.ref - self.position


def _effects(effects) -> dict:
    out = {name: True for name in EFFECTS}
    if effects is None:
        return out
    if not isinstance(effects, dict):
        raise ConfigError(f"effects must be None or a dict {{name: bool}} with names in {', '.join(EFFECTS)}; "
                          f"got {type(effects).__name__}")
    unknown = [k for k in effects if k not in out]
    if unknown:
        raise ConfigError(f"effects: unknown name(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(EFFECTS)}")
    for k, v in effects.items():
        if not isinstance(v, (bool, np.bool_)):
            raise ConfigError(f"effects[{k!r}] must be True or False; got {v!r}")
        out[k] = bool(v)
    return out


def _flags(eff: dict) -> int:
    return sum(_FLAG[k] for k, on in eff.items() if on)


def _seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**64:
        raise ConfigError(f"seed must be an integer in [0, 2**64); got {seed!r}")
    return int(seed)


def _array_n2(x, name: str, unit: str) -> np.ndarray:
    """Return ``x`` as a C-contiguous (N, 2) float64 array, refusing what a cast would change."""
    try:
        a = np.asarray(x)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be an (N, 2) array of {unit}; got {type(x).__name__}") from None
    if a.dtype.kind not in "biuf":     # complex (imaginary part), str, object: refused, not cast
        raise ConfigError(f"{name} must be an (N, 2) array of real numbers ({unit}); got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 1:
        raise ConfigError(f"{name} must be an (N, 2) array of {unit} (N >= 1, columns x, y); got shape {a.shape}")
    a = a.astype(float, copy=False)
    bad = ~np.isfinite(a)
    if bad.any():
        k, c = np.argwhere(bad)[0]
        raise ConfigError(f"{name} must be finite; got {float(a[k, c])!r} at sample {k}, axis {AXES[c]}")
    return np.ascontiguousarray(a)


def _check_stage(stage):
    if not isinstance(stage, Stage):
        raise ConfigError(f"stage must be a nanoscan.stage.Stage (nanoscan.stage.load); got {type(stage).__name__}")


def _oversample(oversample):
    if oversample is None:
        return None
    if isinstance(oversample, bool) or not isinstance(oversample, (int, np.integer)) or not 1 <= int(oversample) <= 256:
        raise ConfigError(f"oversample must be None or an integer in [1, 256]; got {oversample!r}")
    return int(oversample)


_COEF_CACHE: dict = {}


def _coefficients(stage, oversample):
    """Return ``stage_coefficients(stage, oversample=...)``, cached on the stage's contents.

    The key is the stage's repr (every field, floats to the last digit), not its identity:
    a Stage holds dicts that can be changed in place, and a changed stage must not run on
    the coefficients of its old self."""
    key = (repr(stage), oversample)
    co = _COEF_CACHE.get(key)
    if co is None:
        co = stage_coefficients(stage, oversample=oversample)
        if len(_COEF_CACHE) > 32:
            _COEF_CACHE.clear()
        _COEF_CACHE[key] = co
    return co


def _buffers(n: int) -> np.ndarray:
    """One (5, n, 2) block for input, position, ADC volts, DAC volts, ADC metres.

    A single large allocation is mapped with few (huge) pages; five separate ones cost
    several times more in page faults than the whole C run on a VM."""
    return np.empty((5, n, 2))


#: Supervision of closed-loop runs (``docs/simulator.md``): a run is stopped as diverged when, in
#: a block of this length, an axis spent at least half the samples saturated (DAC range or
#: actuator limit) or with its error outside the envelope below. 5 ms is half a line of a
#: 100 Hz raster; a healthy loop clips for a few samples at most (a turnaround).
DIVERGE_HOLD_S = 5e-3
#: The error envelope of an axis: the reference's whole excursion on that axis plus this
#: fraction of the axis's travel. A loop that tracks at all keeps its error inside the span it
#: is asked to move over; one whose error exceeds it for half of 5 ms is oscillating or running away.
DIVERGE_TRAVEL_FRACTION = 0.1


def _watch(stage, ref, closed: bool, supervise: bool) -> tuple:
    """Return (block samples, error bound x [V], error bound y [V]) of the run's supervision."""
    if not (closed and supervise):
        return (0, 0.0, 0.0)
    hold = max(1, int(np.ceil(DIVERGE_HOLD_S * stage.fs_hz)))
    span = np.ptp(ref, axis=0)
    err = [(span[i] + DIVERGE_TRAVEL_FRACTION * stage.axes[a].travel_m) / stage.sensor_gain(a)
           for i, a in enumerate(AXES)]
    return (hold, float(err[0]), float(err[1]))


def _run(stage, r_v, uff, ctrl, seed, eff, oversample, n, buf, watch=(0, 0.0, 0.0)):
    """Run the C core; return (coefficients, pos, meas, udac, sat, adc, divergence or None)."""
    co = _coefficients(stage, oversample)
    pos, meas, udac = buf[1], buf[2], buf[3]
    try:
        status, fail, sx, sy, ax, ay, d_axis, d_cause = _core.sim_run(
            co.cfg_dict(), ctrl, r_v, uff, pos, meas, udac, n, seed, _flags(eff), *watch)
    except (ValueError, TypeError) as e:     # validated above: the C core's own checks are the last line
        raise SimulationError(f"the C core refused the run on stage {stage.name!r}: {e}") from None
    if status == _core.NS_ERR_NONFINITE:
        raise SimulationError(f"simulation diverged at sample {fail} (t = {fail * stage.dt_s:.6g} s): "
                              "a stage or controller value became non-finite")
    div = None
    if status == _core.NS_DIVERGED:
        div = (int(fail), AXES[d_axis], "saturated" if d_cause == _core.NS_DIVERGED_SATURATED else "envelope")
    elif status != _core.NS_OK:
        raise SimulationError(f"C core returned status {status} at sample {fail}")
    return co, pos, meas, udac, np.array([sx, sy]), np.array([ax, ay]), div


def _divergence(stage, div, watch, result) -> DivergenceError:
    """Return the DivergenceError of a stopped run (``result`` holds the samples up to the stop)."""
    k, axis, cause = div
    block = f"half of {watch[0]} samples ({watch[0] / stage.fs_hz * 1e3:.3g} ms)"
    bound_um = watch[1 + AXES.index(axis)] * stage.sensor_gain(axis) * 1e6
    why = (f"its drive saturated for {block}" if cause == "saturated" else
           f"its error beyond {bound_um:.3g} um (the reference's span + {DIVERGE_TRAVEL_FRACTION:g} x travel) "
           f"for {block}")
    return DivergenceError(f"the loop diverged on {axis.upper()} at t = {k / stage.fs_hz:.6g} s (sample {k}): {why}; "
                           f"the run was stopped there", axis=axis, time_s=k / stage.fs_hz, cause=cause,
                           result=result)


def _feedforward(u_ff, n: int):
    if u_ff is None:
        return None
    ff = _array_n2(u_ff, "u_ff", "DAC volts")
    if ff.shape[0] != n:
        raise ConfigError(f"u_ff must have as many samples as reference ({n}); got {ff.shape[0]}")
    return ff


def _open_loop_drive(stage, ref, sg, out):
    """u = r / (sensor_gain G_aa(0)) per axis into ``out`` (the diagonal DC inversion)."""
    with np.errstate(all="ignore"):
        g0 = np.diag(stage.dc_gain())
    if not np.all(np.isfinite(g0)) or np.any(g0 == 0):
        raise SimulationError(f"open loop needs a finite nonzero DC gain on both axes; got G_xx(0) = {g0[0]:g}, "
                              f"G_yy(0) = {g0[1]:g}")
    with np.errstate(over="ignore"):
        np.divide(ref, sg * g0, out=out)
    if not np.all(np.isfinite(out)):
        raise SimulationError("open loop: reference / (sensor gain x DC gain) overflows the DAC volts")
    return out


def _loop_inputs(stage, ref, ff, closed: bool, sg, out):
    """Return (r_v, uff) for ns_sim_run: targets in sensor volts and the feedforward [V] (closed
    loop), or no targets and the DC-inversion drive plus ``ff`` (open loop); written into ``out``."""
    if not closed:
        uff = _open_loop_drive(stage, ref, sg, out)
        if ff is not None:
            uff += ff
        return None, uff
    with np.errstate(over="ignore"):
        r_v = np.divide(ref, sg, out=out)
    if not np.all(np.isfinite(r_v)):
        raise ConfigError(f"reference / sensor gain must be finite in volts; got |reference| up to "
                          f"{np.max(np.abs(ref)):g} m")
    return r_v, ff


def simulate(stage, reference, controller=None, *, seed=0, effects=None, oversample=None, u_ff=None,
             supervise: bool = True) -> SimResult:
    """Return the ``SimResult`` of tracking ``reference`` with ``controller`` on ``stage``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage; its sample rate ``stage.fs_hz`` [Hz] is the controller rate.
    reference : (N, 2) array_like of float
        X/Y target positions [m], one row per controller sample (N >= 1), real and finite.
    controller : None, dict, control.StateSpace or nanoscan.formats.Controller, optional
        None: open loop, u = r / (sensor_gain * G_aa(0)) per axis (diagonal DC inversion).
        ``{"x": Kx, "y": Ky}``: discrete SISO controllers; a 2x2 discrete StateSpace; or a
        ``Controller``. Their period must equal ``stage.dt_s`` [s] (``Controller.fs_hz`` the
        stage's rate). u = K e with e = r/sensor_gain - v [V].
    seed : int, optional
        Seed in [0, 2**64) of the noise and drift streams (splitmix64 -> xoshiro256**,
        ziggurat normals).
    effects : dict, optional
        ``{name: bool}`` overriding the defaults (all on); names in ``EFFECTS``.
    oversample : int, optional
        Substeps of the continuous stage per controller period, 1..256 (default: the
        smallest making the sensor delays whole substeps; see ``default_oversample``).
    u_ff : (N, 2) array_like of float, optional
        Feedforward DAC input [V], same N as ``reference``: added to the controller output
        before the DAC, u[k] = u_ff[k] + (K e)[k] (with the "delay" effect on, that sum is
        applied one sample later, as the controller output is). In open loop it is added to
        the DC-inversion drive.
    supervise : bool, optional
        Closed loop only: stop a run that diverges (an axis saturated, or its error beyond the
        reference's span plus ``DIVERGE_TRAVEL_FRACTION`` of its travel, for half of a block of
        ``DIVERGE_HOLD_S``) and raise ``DivergenceError`` (default True). False runs to the end
        whatever the loop does, for studies.

    Returns
    -------
    SimResult
        Positions, readings and applied DAC values per sample, and the clip counts.

    Raises
    ------
    ConfigError
        A bad argument (type, shape, dtype, range, non-finite value), named with the value.
    SimulationError
        The loop diverged (names the sample) or the stage cannot be simulated.
    DivergenceError
        A supervised loop ran away (a SimulationError naming the axis, the time and the cause;
        its ``result`` holds the run up to the stop).
    """
    _check_stage(stage)
    eff = _effects(effects)
    seed = _seed(seed)
    M = _oversample(oversample)
    ref = _array_n2(reference, "reference", "positions in metres")
    n = ref.shape[0]
    ff = _feedforward(u_ff, n)
    ctrl = _controller(controller, stage.dt_s)
    sg = np.array([stage.sensor_gain(a) for a in AXES])
    buf = _buffers(n)
    r_v, uff = _loop_inputs(stage, ref, ff, bool(ctrl), sg, buf[0])
    watch = _watch(stage, ref, bool(ctrl), supervise)
    co, pos, meas, udac, sat, adc, div = _run(stage, r_v, uff, ctrl, seed, eff, M, n, buf, watch)
    measured = np.multiply(meas, sg, out=buf[4])
    m = n if div is None else div[0] + 1
    res = SimResult(t=np.arange(m) * stage.dt_s, ref=ref[:m], position=pos[:m], measured=measured[:m],
                    measured_v=meas[:m], control=udac[:m], saturated_samples=sat, adc_clipped_samples=adc,
                    effects=eff, seed=seed, oversample=co.oversample, closed_loop=bool(ctrl))
    if div is not None:
        raise _divergence(stage, div, watch, res)
    return res


def simulate_drive(stage, u, *, seed=0, effects=None, oversample=None) -> SimResult:
    """Return the open-loop ``SimResult`` of driving ``stage`` with DAC voltages ``u``.

    u[k] is converted by the DAC (quantized and clipped when those effects are on) and held
    over [kT, (k+1)T); the "delay" effect does not apply (no loop computes u).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage (sample period ``stage.dt_s`` [s]).
    u : (N, 2) array_like of float
        DAC input [V] per sample and axis, real and finite.
    seed, effects, oversample
        As in ``simulate``.

    Returns
    -------
    SimResult
        With ``ref`` all zeros and ``closed_loop`` False.

    Raises
    ------
    ConfigError
        A bad argument, named with the value.
    SimulationError
        The stage's response stopped being finite (names the sample).
    """
    _check_stage(stage)
    eff = _effects(effects)
    seed = _seed(seed)
    M = _oversample(oversample)
    uu = _array_n2(u, "u", "DAC volts")
    n = uu.shape[0]
    sg = np.array([stage.sensor_gain(a) for a in AXES])
    run_eff = dict(eff, delay=False)
    buf = _buffers(n)
    co, pos, meas, udac, sat, adc, _ = _run(stage, None, uu, (), seed, run_eff, M, n, buf)
    buf[0].fill(0.0)
    measured = np.multiply(meas, sg, out=buf[4])
    return SimResult(t=np.arange(n) * stage.dt_s, ref=buf[0], position=pos, measured=measured,
                     measured_v=meas, control=udac, saturated_samples=sat, adc_clipped_samples=adc, effects=eff,
                     seed=seed, oversample=co.oversample, closed_loop=False)
