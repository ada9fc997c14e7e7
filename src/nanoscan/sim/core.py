"""simulate / simulate_drive: validate at the boundary, then one call into C (GIL released)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from nanoscan.errors import SimulationError
from nanoscan.stage.model import AXES

EFFECTS = ("hysteresis", "creep", "drift", "noise", "quantization", "saturation", "delay")
_FLAG = {name: 1 << i for i, name in enumerate(EFFECTS)}   # = NS_FX_* in ns_stage.h

_NS_OK, _NS_ERR_NONFINITE = 0, -2


@dataclass(frozen=True)
class SimResult:
    """One simulated run, arrays indexed by controller sample k (t = k dt)."""

    t: np.ndarray                   # (N,) s
    ref: np.ndarray                 # (N, 2) m (zeros for simulate_drive)
    position: np.ndarray            # (N, 2) true position m (includes drift)
    measured: np.ndarray            # (N, 2) m: ADC reading x sensor gain
    measured_v: np.ndarray          # (N, 2) V: ADC reading
    control: np.ndarray             # (N, 2) V: the DAC output actually applied over [k, k+1)
    saturated_samples: np.ndarray   # (2,) int: samples where the DAC range or actuator limits clipped
    adc_clipped_samples: np.ndarray  # (2,) int: samples where the ADC range clipped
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
        raise ValueError(f"effects must be None or a dict {{name: bool}} with names in {', '.join(EFFECTS)}; "
                         f"got {type(effects).__name__}")
    unknown = [k for k in effects if k not in out]
    if unknown:
        raise ValueError(f"effects: unknown name(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(EFFECTS)}")
    for k, v in effects.items():
        if not isinstance(v, (bool, np.bool_)):
            raise ValueError(f"effects[{k!r}] must be True or False; got {v!r}")
        out[k] = bool(v)
    return out


def _flags(eff: dict) -> int:
    return sum(_FLAG[k] for k, on in eff.items() if on)


def _seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**64:
        raise ValueError(f"seed must be an integer in [0, 2**64); got {seed!r}")
    return int(seed)


def _array_n2(x, name: str, unit: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an (N, 2) array of {unit}; got {type(x).__name__}") from None
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 1:
        raise ValueError(f"{name} must be an (N, 2) array of {unit} (N >= 1, columns x, y); got shape {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        k, c = np.argwhere(bad)[0]
        raise ValueError(f"{name} must be finite; got {float(a[k, c])!r} at sample {k}, axis {AXES[c]}")
    return np.ascontiguousarray(a)


def _check_stage(stage):
    from nanoscan.stage.model import Stage
    if not isinstance(stage, Stage):
        raise ValueError(f"stage must be a nanoscan.stage.Stage (nanoscan.stage.load); got {type(stage).__name__}")


def _as_discrete_ss(K, name: str, dt: float, shape: tuple):
    import control as ct
    if isinstance(K, ct.TransferFunction):
        K = ct.ss(K)
    if not isinstance(K, ct.StateSpace):
        raise ValueError(f"{name} must be a discrete python-control StateSpace or TransferFunction; got {type(K).__name__}")
    if (K.noutputs, K.ninputs) != shape:
        raise ValueError(f"{name} must have {shape[1]} input(s) and {shape[0]} output(s) ({shape[0]}x{shape[1]}); "
                         f"got {K.noutputs}x{K.ninputs}")
    if K.dt is None or K.dt is True or K.dt == 0:
        raise ValueError(f"{name} must be discrete time with dt = stage.dt = {dt:g} s; got dt = {K.dt!r}")
    if not math.isclose(float(K.dt), dt, rel_tol=1e-9):
        raise ValueError(f"{name} must have dt = stage.dt = {dt:g} s; got dt = {float(K.dt):g} s")
    mats = [np.ascontiguousarray(np.asarray(getattr(K, m), dtype=float)) for m in "ABCD"]
    for m, M in zip("ABCD", mats):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name}.{m} has a non-finite coefficient")
    nx = mats[0].shape[0]
    return (mats[0].reshape(nx, nx), mats[1].reshape(nx, shape[1]), mats[2].reshape(shape[0], nx),
            mats[3].reshape(shape))


MODAL_COND_MAX = 1e8     # eigenvector condition number accepted for the modal form
MODAL_CHECK_RTOL = 1e-9   # impulse-response agreement (relative to its peak) demanded of it
MODAL_CHECK_SAMPLES = 2000


def _ss_tuple(A, B, C, D):
    """Return ("ss", ...) for _core.sim_run, in upper Hessenberg form when nx > 2."""
    nx, nu, ny = A.shape[0], B.shape[1], C.shape[0]
    hess = False
    if nx > 2:
        # Orthogonal similarity: same input-output map to rounding, about half the
        # multiply-adds per step in C (ns_ss_init_hessenberg).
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


def modal_form(A, B, C, D):
    """Return ("modal", n1, n2, coef, d) of a SISO (A, B, C, D), or None if ill-conditioned.

    Real modal form by eigen-decomposition: real poles give 1x1 blocks, complex pairs
    sigma +- j omega give [[sigma, omega], [-omega, sigma]] blocks (basis Re v, Im v). Kept only
    if the eigenvector matrix (of the diagonally balanced A) has a condition number below
    MODAL_COND_MAX and the first 2000 impulse-response samples agree with the original's to
    MODAL_CHECK_RTOL of their peak; otherwise the caller keeps a Hessenberg realization.
    """
    nx = A.shape[0]
    if nx == 0:
        return ("modal", 0, 0, np.zeros(0), float(D[0, 0]))
    # Diagonal balancing first (companion forms from transfer functions are badly scaled).
    Ab0, (sc, _) = sla.matrix_balance(A, permute=False, separate=True)
    Bb0, Cb0 = B / sc[:, None], C * sc[None, :]
    lam, V = np.linalg.eig(Ab0)
    if not np.all(np.isfinite(lam)) or np.linalg.cond(V) > MODAL_COND_MAX:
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
    Bm = np.linalg.solve(T, Bb0)
    Cm = Cb0 @ T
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
    if np.max(np.abs(h1 - h0)) > MODAL_CHECK_RTOL * max(np.max(np.abs(h0)), 1e-300):
        return None
    return ("modal", n1, n2, np.ascontiguousarray(np.array(coef, dtype=float)), float(D[0, 0]))


_MODAL_CACHE: dict = {}


def _modal_cached(A, B, C, D):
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
    return (_ss_tuple(*kx), _ss_tuple(*ky))


def _controller(controller, dt: float) -> tuple:
    """Return () / (kxy,) / (kx, ky) as tuples for _core.sim_run."""
    import control as ct
    from nanoscan.controller import Controller

    if controller is None:
        return ()
    if isinstance(controller, Controller):
        if not math.isclose(controller.fs_hz * dt, 1.0, rel_tol=1e-9):
            raise ValueError(f"controller.fs_hz must equal the stage's sample rate {1 / dt:g} Hz; got {controller.fs_hz:g} Hz")
        if controller.is_mimo:
            return (_ss_tuple(*_as_discrete_ss(controller.xy, "controller.xy", dt, (2, 2))),)
        return _per_axis(_as_discrete_ss(controller.x, "controller.x", dt, (1, 1)),
                         _as_discrete_ss(controller.y, "controller.y", dt, (1, 1)))
    if isinstance(controller, dict):
        if set(controller) != {"x", "y"}:
            raise ValueError(f"controller dict must have exactly the keys 'x' and 'y'; got {sorted(map(str, controller))}")
        return _per_axis(_as_discrete_ss(controller["x"], "controller['x']", dt, (1, 1)),
                         _as_discrete_ss(controller["y"], "controller['y']", dt, (1, 1)))
    if isinstance(controller, (ct.StateSpace, ct.TransferFunction)):
        return (_ss_tuple(*_as_discrete_ss(controller, "controller", dt, (2, 2))),)
    raise ValueError("controller must be None, {'x': Kx, 'y': Ky} (SISO), a 2x2 discrete StateSpace, "
                     f"or a nanoscan.controller.Controller; got {type(controller).__name__}")


def _oversample(oversample):
    if oversample is None:
        return None
    if isinstance(oversample, bool) or not isinstance(oversample, (int, np.integer)) or not 1 <= int(oversample) <= 256:
        raise ValueError(f"oversample must be None or an integer in [1, 256]; got {oversample!r}")
    return int(oversample)


_COEF_CACHE: dict = {}


def _coefficients(stage, oversample):
    """Cached: the coefficients depend only on the (frozen, hashable-by-id) stage and M."""
    from nanoscan.sim.coeffs import stage_coefficients
    key = (id(stage), oversample)
    hit = _COEF_CACHE.get(key)
    if hit is not None and hit[0] is stage:
        return hit[1]
    co = stage_coefficients(stage, oversample=oversample)
    if len(_COEF_CACHE) > 32:
        _COEF_CACHE.clear()
    _COEF_CACHE[key] = (stage, co)
    return co


def _buffers(n: int) -> np.ndarray:
    """One (5, n, 2) block for input, position, ADC volts, DAC volts, ADC metres.

    A single large allocation is mapped with few (huge) pages; five separate ones cost
    several times more in page faults than the whole C run on a VM."""
    return np.empty((5, n, 2))


def _run(stage, r_v, uff, ctrl, seed, eff, oversample, n, buf):
    from nanoscan import _core
    co = _coefficients(stage, oversample)
    pos, meas, udac = buf[1], buf[2], buf[3]
    status, fail, sx, sy, ax, ay = _core.sim_run(co.cfg_dict(), ctrl, r_v, uff, pos, meas, udac, n, seed, _flags(eff))
    if status == _NS_ERR_NONFINITE:
        raise SimulationError(f"simulation diverged at sample {fail} (t = {fail * stage.dt:.6g} s): "
                              "a stage or controller value became non-finite")
    if status != _NS_OK:
        raise SimulationError(f"C core returned status {status} at sample {fail}")
    return co, pos, meas, udac, np.array([sx, sy]), np.array([ax, ay])


def simulate(stage, reference, controller=None, *, seed=0, effects=None, oversample=None, u_ff=None) -> SimResult:
    """Return the ``SimResult`` of tracking ``reference`` with ``controller`` on ``stage``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    reference : (N, 2) array
        X/Y target positions [m] at the controller rate ``stage.fs``.
    controller : None, dict, StateSpace or nanoscan.controller.Controller
        None: open loop, u = r / (sensor_gain * G_aa(0)) per axis (diagonal DC inversion).
        ``{"x": Kx, "y": Ky}``: discrete SISO controllers; a 2x2 discrete StateSpace; or a
        ``Controller``. dt must equal ``stage.dt``. u = K e with e = r/sensor_gain - v [V].
    seed : int
        Seed of the noise and drift streams (splitmix64 -> xoshiro256**, ziggurat normals).
    effects : dict, optional
        ``{name: bool}`` overriding the defaults (all on); names in ``EFFECTS``.
    oversample : int, optional
        Substeps of the continuous stage per controller period (default: smallest making
        the sensor delays whole substeps; see ``default_oversample``).
    u_ff : (N, 2) array, optional
        Feedforward DAC input [V], same N as ``reference``: added to the controller output
        before the DAC, u[k] = u_ff[k] + (K e)[k] (with the "delay" effect on, that sum is
        applied one sample later, as the controller output is). In open loop it is added to
        the DC-inversion drive.
    """
    _check_stage(stage)
    eff = _effects(effects)
    seed = _seed(seed)
    M = _oversample(oversample)
    ref = _array_n2(reference, "reference", "positions in metres")
    ff = None if u_ff is None else _array_n2(u_ff, "u_ff", "DAC volts")
    if ff is not None and ff.shape[0] != ref.shape[0]:
        raise ValueError(f"u_ff must have as many samples as reference ({ref.shape[0]}); got {ff.shape[0]}")
    ctrl = _controller(controller, stage.dt)
    n = ref.shape[0]
    sg = np.array([stage.sensor_gain(a) for a in AXES])
    buf = _buffers(n)
    r_v = buf[0]
    if ctrl:
        np.divide(ref, sg, out=r_v)
        uff = ff
    else:
        g0 = np.diag(stage.dc_gain())
        if np.any(g0 == 0):
            raise SimulationError(f"open loop needs a nonzero DC gain on both axes; got G_xx(0) = {g0[0]:g}, G_yy(0) = {g0[1]:g}")
        np.divide(ref, sg * g0, out=r_v)
        if ff is not None:
            r_v += ff
        uff, r_v = r_v, None
    co, pos, meas, udac, sat, adc = _run(stage, r_v, uff, ctrl, seed, eff, M, n, buf)
    measured = np.multiply(meas, sg, out=buf[4])
    return SimResult(t=np.arange(n) * stage.dt, ref=ref, position=pos, measured=measured, measured_v=meas,
                     control=udac, saturated_samples=sat, adc_clipped_samples=adc, effects=eff, seed=seed,
                     oversample=co.oversample, closed_loop=bool(ctrl))


def simulate_drive(stage, u, *, seed=0, effects=None, oversample=None) -> SimResult:
    """Return the open-loop ``SimResult`` of driving ``stage`` with DAC voltages ``u`` (N, 2) [V].

    u[k] is converted by the DAC (quantized and clipped when those effects are on) and held
    over [kT, (k+1)T); the "delay" effect does not apply (no loop computes u).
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
    co, pos, meas, udac, sat, adc = _run(stage, None, uu, (), seed, run_eff, M, n, buf)
    buf[0].fill(0.0)
    measured = np.multiply(meas, sg, out=buf[4])
    return SimResult(t=np.arange(n) * stage.dt, ref=buf[0], position=pos, measured=measured,
                     measured_v=meas, control=udac, saturated_samples=sat, adc_clipped_samples=adc, effects=eff,
                     seed=seed, oversample=co.oversample, closed_loop=False)
