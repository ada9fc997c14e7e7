"""Noise characterization and resolution, as in Sec. 7 of the paper, and beyond it.

1. Record the open-loop sensor output with the stage at rest (simulated: zero drive, only
   drift and creep off: sensor noise, quantization and the rest stay on).
2. Feed that record, as sensor noise, into a model of the closed loop (the stage linear
   model discretized by zero-order hold at the controller rate, the controller, the
   computation delay) whose output is the *true* position: the "projected" displacement.
3. Resolution = 6 sigma of the projected position; supported lines = range / resolution.
4. Beyond the paper: the closed-loop simulation at rest knows the true position; its sigma
   checks the projection. A white-noise H2 figure of the same model is a third check.

``docs/noise.md`` explains the conventions.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import control as ct
import numpy as np
from scipy.linalg import matrix_balance

from nanoscan.formats.controller_json import Controller
from nanoscan.formats import AXES
from nanoscan.sim import EFFECTS, simulate
from nanoscan.errors import ArgumentError

#: Effects switched off for the records at rest: drift wanders without bound (not
#: stationary) and creep needs a drive; everything else (noise, quantization, hysteresis,
#: saturation, the computation delay) stays on.
NONSTATIONARY_EFFECTS = ("drift", "creep")
#: Resolution convention: resolution = RESOLUTION_SIGMAS x sigma (+-3 sigma band).
RESOLUTION_SIGMAS = 6.0


@dataclass(frozen=True, eq=False)
class NoiseResult:
    """The noise analysis of one closed loop; lengths in metres.

    Scalar sigmas refer to ``axis`` (default Y, the axis that steps between scan lines);
    ``per_axis`` holds the same figures for both axes.

    Attributes
    ----------
    measured_sigma_m : float
        Sigma of the open-loop sensor reading at rest (what the sensor shows).
    projected_sigma_m : float
        Sigma of the true position obtained by feeding that record through the closed-loop
        model (the paper's "projected closed-loop displacement").
    projected_sigma_white_m : float
        The same from the closed-loop model's H2 norm, taking the noise as white with the
        record's sigma (a check that needs no record).
    projected_sigma_with_dac_m : float
        The white-noise figure with the DAC's quantization added as white noise of
        LSB^2/12 at the DAC output (beyond the paper, which projects sensor noise only).
    true_sigma_m : float
        Sigma of the true position in a closed-loop simulation at rest (simulation only).
    closed_loop_measured_sigma_m : float
        Sigma of the sensor reading in that closed-loop simulation.
    resolution_m : float
        6 x projected_sigma_m (the paper's resolution).
    measured_resolution_m : float
        6 x measured_sigma_m (what the sensor alone would claim).
    line_sigma_m : float
        The sigma the line count rests on: the larger of the projected and the simulated true
        sigma (a projection that is more optimistic than the simulation does not count).
    line_sigma_basis : str
        ``"projected"`` or ``"true"``: which one ``line_sigma_m`` is.
    supported_lines : int
        range_m / (6 line_sigma_m) rounded down to a power of two (image sizes).
    supported_lines_exact : int
        floor(range_m / (6 line_sigma_m)).
    fs_hz : float
        Sample rate of the records [Hz].
    """

    axis: str
    measured_sigma_m: float
    projected_sigma_m: float
    projected_sigma_white_m: float
    projected_sigma_with_dac_m: float
    true_sigma_m: float
    closed_loop_measured_sigma_m: float
    resolution_m: float
    measured_resolution_m: float
    supported_lines: int
    supported_lines_exact: int
    range_m: float
    seconds: float
    seed: int
    fs_hz: float
    line_sigma_m: float = float("nan")
    line_sigma_basis: str = "projected"
    per_axis: dict = field(default_factory=dict)
    effects: dict = field(default_factory=dict)
    t: np.ndarray = field(default=None, repr=False)
    measured_m: np.ndarray = field(default=None, repr=False)      # (N, 2) open-loop sensor record
    projected_m: np.ndarray = field(default=None, repr=False)     # (N, 2) projected true position
    true_m: np.ndarray = field(default=None, repr=False)          # (N, 2) simulated true position
    settle_samples: int = 0

    def to_dict_nm(self) -> dict:
        """Return the scalar results as a JSON-ready dict, lengths in nm (keys end in ``_nm``)."""
        out = {"axis": self.axis}
        for key in ("measured_sigma", "projected_sigma", "projected_sigma_white", "projected_sigma_with_dac", "true_sigma",
                    "closed_loop_measured_sigma", "resolution", "measured_resolution"):
            out[f"{key}_nm"] = getattr(self, f"{key}_m") * 1e9
        out["line_sigma_nm"] = self.line_sigma_m * 1e9
        out["line_sigma_basis"] = self.line_sigma_basis
        out["supported_lines"] = int(self.supported_lines)
        out["supported_lines_exact"] = int(self.supported_lines_exact)
        out["range_nm"] = self.range_m * 1e9
        out["seconds"] = self.seconds
        out["seed"] = self.seed
        out["per_axis"] = {ax: {f"{k[:-2]}_nm": v * 1e9 for k, v in d.items()} for ax, d in self.per_axis.items()}
        out["effects"] = dict(self.effects)
        return out


def _plant_with_true_output(stage, pade_order: int = 6):
    """Return the continuous 4x2 model u [V] -> [m_x, m_y, v_x, v_y] [V].

    m is the stage's motion in sensor volts before the sensor chain (position = sensor
    gain x m), v the sensor output (low-pass and transport delay, the latter as a Pade
    approximant): ``Stage.linear(with_motion=True)``.
    """
    return stage.linear(pade_order=pade_order, with_motion=True)


def _controller_ss(controller, dt_s: float, delay_samples: int):
    """Return the discrete 2x2 controller e -> u including ``delay_samples`` of computation delay."""
    if controller.is_mimo:
        K = ct.ss(controller.xy)
    else:
        K = ct.append(ct.ss(controller.x), ct.ss(controller.y))
    K = ct.ss(K.A, K.B, K.C, K.D, dt_s)
    if delay_samples > 0:
        d = delay_samples
        # z^-d on each channel: a shift register of d samples
        Ad = np.zeros((d, d))
        Ad[1:, :-1] = np.eye(d - 1)
        Bd = np.zeros((d, 1))
        Bd[0, 0] = 1.0
        Cd = np.zeros((1, d))
        Cd[0, -1] = 1.0
        z = ct.ss(Ad, Bd, Cd, np.zeros((1, 1)), dt_s)
        K = ct.series(K, ct.append(z, z))
    return K


def noise_model(stage, controller, *, pade_order: int = 6):
    """Return the discrete closed-loop model from sensor noise to position, for the projection.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.formats.Controller
        Sampled at ``stage.fs_hz``; acts as u = K e on e = r/sensor_gain - v.
    pade_order : int
        Order of the Pade approximants of the sensor delays.

    Returns
    -------
    control.StateSpace
        Discrete (dt = stage.dt), inputs n_x, n_y (sensor noise [V], added to the sampled
        sensor outputs) and d_x, d_y (an error added to the DAC output [V], e.g. its
        quantization), outputs p_x, p_y (true position [m]) and y_x, y_y (the sensor
        reading, noise included [m]); reference zero. The stage part is the ZOH
        discretization of the linear model (exact for the DAC's held input), the
        controller output is delayed by ``stage.converters.computation_delay_samples``.

    Raises
    ------
    ValueError
        ``controller`` is not a Controller sampled at the stage's rate.
    """
    _check_controller(stage, controller)
    dt_s = stage.dt_s
    Pd = ct.c2d(_plant_with_true_output(stage, pade_order), dt_s, method="zoh")
    K = _controller_ss(controller, dt_s, int(stage.converters.computation_delay_samples))
    A, B = Pd.A, Pd.B
    Cm, Cv = Pd.C[:2], Pd.C[2:]
    Dm, Dv = Pd.D[:2], Pd.D[2:]
    Ak, Bk, Ck, Dk = K.A, K.B, K.C, K.D
    nx, nk = A.shape[0], Ak.shape[0]
    I2, Z2 = np.eye(2), np.zeros((2, 2))
    # applied u = Ck xk + Dk e + d, e = -(v + n), v = Cv x + Dv u
    #   =>  (I + Dk Dv) u = Ck xk - Dk Cv x - Dk n + d
    M = np.linalg.inv(I2 + Dk @ Dv)
    Ux = M @ np.hstack([-Dk @ Cv, Ck])
    Uw = np.hstack([-M @ Dk, M])                 # w = [n; d]
    Cv0 = np.hstack([Cv, np.zeros((2, nk))])
    Ex = -(Cv0 + Dv @ Ux)
    Ew = -(Dv @ Uw + np.hstack([I2, Z2]))
    Acl = np.block([[A, np.zeros((nx, nk))], [np.zeros((nk, nx)), Ak]])
    Acl = Acl + np.vstack([B @ Ux, Bk @ Ex])
    Bcl = np.vstack([B @ Uw, Bk @ Ew])
    Cm0 = np.hstack([Cm, np.zeros((2, nk))])
    g = np.array([stage.sensor_gain(a) for a in AXES])
    Cp = g[:, None] * (Cm0 + Dm @ Ux)
    Dp = g[:, None] * (Dm @ Uw)
    Cy = g[:, None] * (Cv0 + Dv @ Ux)
    Dy = g[:, None] * (Dv @ Uw + np.hstack([I2, Z2]))
    return ct.ss(Acl, Bcl, np.vstack([Cp, Cy]), np.vstack([Dp, Dy]), dt_s,
                 inputs=["n_x", "n_y", "d_x", "d_y"], outputs=["p_x", "p_y", "y_x", "y_y"],
                 name="noise_to_position")


def _check_controller(stage, controller) -> None:
    if not isinstance(controller, Controller):
        raise ArgumentError(f"controller must be a nanoscan.formats.Controller; got {type(controller).__name__}")
    if not math.isclose(controller.fs_hz, stage.fs_hz, rel_tol=1e-9):
        raise ArgumentError(f"controller fs_hz must equal the stage's sample rate {stage.fs_hz:g} Hz; got {controller.fs_hz:g}")


def project(model, noise_v: np.ndarray) -> np.ndarray:
    """Return the (N, 4) response of ``noise_model(...)`` to a noise record ``noise_v`` [V].

    Parameters
    ----------
    model : control.StateSpace
        The discrete closed-loop model of ``noise_model``.
    noise_v : array_like, shape (N, 2) or (N, 4)
        Sensor noise [V] (the DAC inputs are then zero), or sensor noise and DAC errors [V].

    Returns
    -------
    ndarray, shape (N, 4)
        True position x, y [m] and sensor reading x, y [m], from a zero initial state.

    Raises
    ------
    ValueError
        ``noise_v`` of another shape.
    """
    A, B, C, D = (np.asarray(m, dtype=float) for m in (model.A, model.B, model.C, model.D))
    u = np.asarray(noise_v, dtype=float)
    if u.ndim != 2 or u.shape[1] not in (2, B.shape[1]):
        raise ArgumentError(f"noise_v must have shape (N, 2) or (N, {B.shape[1]}); got {u.shape}")
    if u.shape[1] < B.shape[1]:
        u = np.hstack([u, np.zeros((u.shape[0], B.shape[1] - u.shape[1]))])
    u = np.ascontiguousarray(u)
    n = u.shape[0]
    # state recursion x[k+1] = A x[k] + B u[k]; done in blocks with a precomputed input term
    Bu = u @ B.T
    X = np.empty((n, A.shape[0]))
    x = np.zeros(A.shape[0])
    AT = A.T
    for k in range(n):
        X[k] = x
        x = x @ AT + Bu[k]
    return X @ C.T + u @ D.T


def h2_sigma(model, noise_sigma_v, *, max_doublings: int = 60) -> np.ndarray:
    """Return the output sigmas of discrete ``model`` driven by independent white noises.

    The state covariance P = sum_k A^k Q A'^k is summed by doubling (Smith's method:
    P <- P + A P A', A <- A^2), which only adds positive semidefinite terms and so stays
    accurate where a Kronecker or bilinear Lyapunov solve loses digits on the stage's badly
    scaled matrices.

    Parameters
    ----------
    model : control.StateSpace
        A stable discrete model.
    noise_sigma_v : array_like
        One sigma per input, in the input's unit (missing trailing inputs: zero).
    max_doublings : int
        Cap on the doubling steps (2^60 samples).

    Returns
    -------
    ndarray
        One sigma per output, in the output's unit.

    Raises
    ------
    ValueError
        ``model`` is not stable.
    """
    A, B, C, D = (np.asarray(m, dtype=float) for m in (model.A, model.B, model.C, model.D))
    if np.max(np.abs(np.linalg.eigvals(A)), initial=0.0) >= 1.0:
        raise ArgumentError("model must be stable (all poles inside the unit circle) for a noise sigma")
    _, (scale, _) = matrix_balance(A, permute=False, separate=True)
    A = A * (1.0 / scale)[:, None] * scale[None, :]
    B = B / scale[:, None]
    C = C * scale[None, :]
    sig = np.zeros(B.shape[1])
    given = np.asarray(noise_sigma_v, dtype=float).ravel()
    sig[:given.size] = given
    W = np.diag(sig**2)
    P = B @ W @ B.T
    Ak = A
    for _ in range(max_doublings):
        step = Ak @ P @ Ak.T
        P = P + step
        Ak = Ak @ Ak
        if np.max(np.abs(step)) <= 1e-16 * np.max(np.abs(P)) and np.max(np.abs(Ak)) < 1e-8:
            break
    cov = C @ P @ C.T + D @ W @ D.T
    return np.sqrt(np.clip(np.diag(cov), 0, None))


def _floor_pow2(n: int) -> int:
    return 0 if n < 1 else 1 << (int(n).bit_length() - 1)


#: Largest scan range of the line count [m]: far beyond any flexure stage, and small enough
#: that every figure in nm stays finite (``range_m`` of 1e308 m once printed ``Infinity``).
MAX_RANGE_M = 1.0


def noise_analysis(stage, controller, *, seconds: float = 2.0, seed: int = 0, range_m: float = 10e-6,
                   axis: str = "y", settle_fraction: float = 0.1, effects: dict | None = None) -> "NoiseResult":
    """Return the :class:`NoiseResult` of ``controller`` on ``stage``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage (simulated at rest, open and closed loop).
    controller : nanoscan.formats.Controller
        Discrete controller sampled at the stage's rate.
    seconds : float
        Length of each record [s], in (0, 60].
    seed : int
        Seed of the simulator's noise; the closed-loop run at rest uses ``seed + 1`` so its
        noise is independent of the recorded one.
    range_m : float
        Scan range over which lines are counted [m], in (0, 1].
    axis : {"x", "y"}
        Axis of the scalar figures (Y steps between lines, so it sets the line pitch).
    settle_fraction : float
        Leading fraction of every record left out of the sigmas (the projection and the
        closed-loop run start from rest), in [0, 0.5).
    effects : dict, optional
        Overrides ``{name: bool}`` of the simulator effects for both records; by default
        drift and creep are off (``NONSTATIONARY_EFFECTS``) and everything else is on.

    Returns
    -------
    NoiseResult
        Sigmas, resolution and supported lines (the line count uses the larger of the
        projected and the simulated true sigma).

    Raises
    ------
    ValueError
        An argument out of its range, or a controller sampled at another rate.
    """
    n, eff = _check_args(stage, controller, seconds, axis, range_m, settle_fraction, effects)
    rest = np.zeros((n, 2))
    ol = simulate(stage, rest, None, seed=seed, effects=eff)
    cl = simulate(stage, rest, controller, seed=seed + 1, effects=eff)
    g = np.array([stage.sensor_gain(a) for a in AXES])
    noise_v = np.asarray(ol.measured_v, dtype=float)
    noise_v = noise_v - noise_v.mean(axis=0)     # the record's offset is not noise
    model = noise_model(stage, controller)
    k0 = int(settle_fraction * n)
    records = {"measured": noise_v * g, "projected": project(model, noise_v)[:, :2],
               "true": np.asarray(cl.position, dtype=float), "closed_loop_measured": np.asarray(cl.measured, dtype=float)}
    # DAC quantization as white noise of LSB^2/12 at the DAC output (when that effect is on)
    q = stage.converters.lsb_v / math.sqrt(12.0) if eff.get("quantization", True) else 0.0
    sig_v = noise_v[k0:].std(axis=0)
    white = {"white": h2_sigma(model, sig_v), "with_dac": h2_sigma(model, np.concatenate([sig_v, [q, q]]))}
    per_axis = _per_axis(records, white, k0)
    return _result(per_axis[axis], axis, per_axis, records, range_m, seconds, seed, stage.fs_hz, eff, k0, n)


def _check_args(stage, controller, seconds, axis, range_m, settle_fraction, effects) -> tuple:
    """Return (samples per record, effects dict) of valid arguments; raise ValueError otherwise."""
    _check_controller(stage, controller)
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not (0 < seconds <= 60):
        raise ArgumentError(f"seconds must be in (0, 60]; got {seconds!r}")
    if axis not in AXES:
        raise ArgumentError(f"axis must be 'x' or 'y'; got {axis!r}")
    if not (isinstance(range_m, (int, float)) and math.isfinite(range_m) and 0 < range_m <= MAX_RANGE_M):
        raise ArgumentError(f"range_m must be in (0, {MAX_RANGE_M:g}] m; got {range_m!r}")
    if not (0 <= settle_fraction < 0.5):
        raise ArgumentError(f"settle_fraction must be in [0, 0.5); got {settle_fraction!r}")
    n = int(round(seconds * stage.fs_hz))
    if n < 100:
        raise ArgumentError(f"seconds must give at least 100 samples at {stage.fs_hz:g} Hz; got {seconds!r}")
    eff = {name: (name not in NONSTATIONARY_EFFECTS) for name in EFFECTS}
    if effects is not None:
        if not isinstance(effects, dict):
            raise ArgumentError(f"effects must be None or a dict {{name: bool}}; got {type(effects).__name__}")
        eff.update(effects)          # the simulator checks the names
    return n, eff


def _per_axis(records: dict, white: dict, k0: int) -> dict:
    """Return ``{axis: {name_m: sigma}}`` over the records after the first ``k0`` samples."""
    per_axis = {}
    for i, ax in enumerate(AXES):
        per_axis[ax] = {
            "measured_sigma_m": float(records["measured"][k0:, i].std()),
            "projected_sigma_m": float(records["projected"][k0:, i].std()),
            "projected_sigma_white_m": float(white["white"][i]),
            "projected_sigma_with_dac_m": float(white["with_dac"][i]),
            "true_sigma_m": float(records["true"][k0:, i].std()),
            "closed_loop_measured_sigma_m": float(records["closed_loop_measured"][k0:, i].std()),
        }
    return per_axis


def supported_lines(range_m: float, sigma_m: float) -> tuple:
    """Return (power-of-two lines, exact lines) that a position sigma supports over ``range_m``.

    A line pitch must be at least the resolution ``RESOLUTION_SIGMAS x sigma_m``.

    Parameters
    ----------
    range_m : float
        Scan range [m].
    sigma_m : float
        Position sigma [m].

    Returns
    -------
    tuple of int
        ``floor(range / resolution)`` rounded down to a power of two, and unrounded
        (both 0 for a zero or non-finite sigma).
    """
    resolution = RESOLUTION_SIGMAS * sigma_m
    exact = int(math.floor(range_m / resolution)) if resolution > 0 and math.isfinite(resolution) else 0
    return _floor_pow2(exact), exact


def _result(a, axis, per_axis, records, range_m, seconds, seed, fs_hz, eff, k0, n) -> NoiseResult:
    """Return the NoiseResult of the figures ``a`` of ``axis``."""
    basis = "true" if a["true_sigma_m"] > a["projected_sigma_m"] else "projected"
    line_sigma = a[f"{basis}_sigma_m"]
    lines, exact = supported_lines(range_m, line_sigma)
    return NoiseResult(
        axis=axis, measured_sigma_m=a["measured_sigma_m"], projected_sigma_m=a["projected_sigma_m"],
        projected_sigma_white_m=a["projected_sigma_white_m"],
        projected_sigma_with_dac_m=a["projected_sigma_with_dac_m"], true_sigma_m=a["true_sigma_m"],
        closed_loop_measured_sigma_m=a["closed_loop_measured_sigma_m"],
        resolution_m=RESOLUTION_SIGMAS * a["projected_sigma_m"],
        measured_resolution_m=RESOLUTION_SIGMAS * a["measured_sigma_m"],
        supported_lines=lines, supported_lines_exact=exact, range_m=float(range_m),
        seconds=float(seconds), seed=int(seed), fs_hz=float(fs_hz), line_sigma_m=line_sigma, line_sigma_basis=basis,
        per_axis=per_axis, effects=dict(eff), t=np.arange(n) / fs_hz, measured_m=records["measured"],
        projected_m=records["projected"], true_m=records["true"], settle_samples=k0,
    )
