"""The XY stage: its description (dataclasses), linear model, exact FRF and modal form.

Signal chain of one output a (docs/stage-format.md):

    u_b --A_b(s)--> [ sum_i g_ai M_i(s) over modes excited by b  +  D_ab ] --> p_a / sensor gain
        --S_a(s)--> e^{-s tau_a} --> v_a

A_b: first-order amplifier low-pass; M_i(s) = w_i^2 / (s^2 + 2 z_i w_i s + w_i^2);
S_a: Butterworth sensor low-pass; tau_a: sensor transport delay. Nonlinear effects
(hysteresis, creep, drift, noise, quantization, saturation) act in the simulator.
"""
from __future__ import annotations

import types
from dataclasses import dataclass, field, fields

import numpy as np
from scipy.linalg import matrix_balance

from nanoscan.formats import AXES
from nanoscan.errors import ArgumentError


@dataclass(frozen=True)
class Amplifier:
    """Drive amplifier of one axis: actuator voltage = bias_v + gain * u, clipped to [v_min, v_max]."""

    drive: str            # "charge" or "voltage"
    gain: float           # equivalent voltage gain [V/V], sign included
    bias_v: float         # actuator bias [V]
    v_min: float          # actuator voltage limits [V]
    v_max: float
    lowpass_hz: float     # first-order small-signal bandwidth [Hz]

    def u_limits(self) -> tuple[float, float]:
        """Return the amplifier-input range that keeps the actuator within its voltage limits.

        Returns
        -------
        tuple of float
            (u_lo, u_hi) [V]: ``bias_v + gain * u`` lies in [v_min, v_max] exactly for u in it.
        """
        a = (self.v_min - self.bias_v) / self.gain
        b = (self.v_max - self.bias_v) / self.gain
        return (min(a, b), max(a, b))


@dataclass(frozen=True)
class Sensor:
    """Capacitive sensor of one axis: v = S(s) e^{-s delay} p / gain_m_per_v + noise."""

    gain_m_per_v: float
    lowpass_hz: float
    lowpass_order: int
    delay_s: float
    noise_m_per_rthz: float


@dataclass(frozen=True)
class Hysteresis:
    """Rate-independent hysteresis of one actuator (Prandtl-Ishlinskii play operators).

    ``loop_width`` is the loop's largest width as a fraction of the output span for a
    cycle over the full actuator range [v_min, v_max].
    """

    model: str
    loop_width: float
    operators: int


@dataclass(frozen=True)
class Creep:
    """Logarithmic creep: after a step, the response grows by ``per_decade`` of the step
    per decade of time, from ``tau_min_s`` to ``tau_max_s`` after the step."""

    per_decade: float
    tau_min_s: float
    tau_max_s: float


@dataclass(frozen=True)
class Drift:
    """Thermal drift: a linear rate plus an Ornstein-Uhlenbeck wander (sigma ``random_m``,
    correlation time ``tau_s``), both seeded."""

    rate_m_per_s: float
    random_m: float
    tau_s: float


@dataclass(frozen=True)
class Axis:
    """One positioning axis: amplifier, sensor, travel and its nonlinear effects."""

    travel_m: float
    amplifier: Amplifier
    sensor: Sensor
    hysteresis: Hysteresis
    creep: Creep
    drift: Drift


@dataclass(frozen=True)
class Mode:
    """A structural mode and its modal gains for every input -> output pair.

    ``gain[a][b]`` [V/V] is the mode's contribution to G_ab = v_a / u_b at DC, i.e.
    G_ab contains gain[a][b] * w^2 / (s^2 + 2 zeta w s + w^2). For a single mode shape
    phi and actuator participation b, gain = phi b^T has rank one.
    """

    name: str
    freq_hz: float
    damping: float
    gain: tuple           # ((xx, xy), (yx, yy))

    def __post_init__(self):
        object.__setattr__(self, "gain", _pair_of_pairs(self.gain))

    def gain_ab(self, a: int, b: int) -> float:
        """Return the modal gain from input b to output a (0 = x, 1 = y)."""
        return self.gain[a][b]

    @property
    def axis(self) -> str:
        """The axis whose direct path this mode dominates ('x' or 'y')."""
        return "x" if abs(self.gain[0][0]) >= abs(self.gain[1][1]) else "y"


@dataclass(frozen=True)
class Converters:
    """DAC/ADC and the digital loop: bits, +-range_v, sample rate, computation delay."""

    bits: int
    range_v: float
    sample_rate_hz: float
    computation_delay_samples: int

    @property
    def dt_s(self) -> float:
        """Sample period [s]."""
        return 1.0 / self.sample_rate_hz

    @property
    def lsb_v(self) -> float:
        """One converter step [V]."""
        return 2.0 * self.range_v / 2**self.bits


@dataclass(frozen=True)
class ModalForm:
    """The stage's linear part in block-diagonal modal form, for the simulator.

    Oscillator i (one per mode and driving input; 2 states, q = [position-like, velocity-like]) obeys
    q'' + 2 zeta_i omega_i q' + omega_i^2 q = omega_i^2 w_b, with w_b the output of the
    amplifier low-pass of input b = input_index[i]; the pre-sensor signal of output a is
    m_a = sum_i gain[i, a] q_i + sum_b D[a, b] w_b. Output a is then filtered by the
    sensor low-pass (continuous state space ``sensor_ss[a]`` = (A, B, C, D)) and delayed
    by ``delay_s[a]``.
    """

    omega: np.ndarray          # (n,) rad/s
    zeta: np.ndarray           # (n,)
    input_index: np.ndarray    # (n,) int, 0 = x, 1 = y
    gain: np.ndarray           # (n, 2) modal gains into outputs x, y [V/V]
    D: np.ndarray              # (2, 2) feed-through [V/V]
    amp_omega: np.ndarray      # (2,) rad/s, first-order amplifier poles (inf = ideal)
    sensor_ss: tuple           # per output: (A, B, C, D) of the sensor low-pass
    delay_s: np.ndarray        # (2,) sensor transport delays [s]

    def oscillator_blocks(self):
        """Return the oscillators' state-space pieces, block by block (the one definition of them).

        Oscillator i has the state q_i = [position-like, velocity-like] and obeys
        q_i' = A_i q_i + [0; omega_i] w_b (b = ``input_index[i]``); the pre-sensor signal is
        m = C q + D w. ``Stage.linear`` builds its dense mechanics from these pieces and the
        simulator (``nanoscan.sim.linear``) keeps them as blocks, since a dense 2n x 2n
        matrix does not fit at 10,000 modes.

        Returns
        -------
        A : numpy.ndarray, shape (n, 2, 2)
            ``A[i] = [[0, omega_i], [-omega_i, -2 zeta_i omega_i]]`` [rad/s].
        b : numpy.ndarray, shape (n, 2)
            Row 2 of oscillator i's input matrix: ``b[i, input_index[i]] = omega_i`` [rad/s],
            0 at the other input (row 1 is zero).
        C : numpy.ndarray, shape (2, 2 n)
            Output map from the stacked states [q_1; ...; q_n] to m [V/V]: column 2 i holds
            ``gain[i]``, the velocity-like columns are zero.
        """
        w, z = np.asarray(self.omega, dtype=float), np.asarray(self.zeta, dtype=float)
        n = w.size
        A = np.zeros((n, 2, 2))
        A[:, 0, 1], A[:, 1, 0], A[:, 1, 1] = w, -w, -2 * z * w
        b = np.zeros((n, 2))
        b[np.arange(n), np.asarray(self.input_index, dtype=int)] = w
        C = np.zeros((2, 2 * n))
        C[:, 0::2] = np.asarray(self.gain, dtype=float).reshape(n, 2).T
        return A, b, C


def _pair_of_pairs(m) -> tuple:
    """Return the 2x2 nested sequence ``m`` as a tuple of two tuples of floats (immutable)."""
    return tuple(tuple(float(v) for v in row) for row in m)


def _frozen(obj):
    """Return ``obj`` with its dicts turned into read-only mappings (recursively)."""
    if isinstance(obj, (dict, types.MappingProxyType)):
        return types.MappingProxyType({k: _frozen(v) for k, v in obj.items()})
    return obj


def _plain(obj):
    """Return ``obj`` with read-only mappings turned back into dicts (recursively), for pickling."""
    if isinstance(obj, (dict, types.MappingProxyType)):
        return {k: _plain(v) for k, v in obj.items()}
    return obj


def _rebuild_stage(items) -> "Stage":
    """Return the ``Stage`` of ``(field, value)`` pairs (the pickle path of ``Stage.__reduce__``)."""
    return Stage(**dict(items))


def butterworth_ss(f_hz: float, order: int):
    """Return (A, B, C, D) of a unity-DC-gain Butterworth low-pass (order 0 = wire)."""
    if order == 0:
        return (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1)))
    w = 2 * np.pi * f_hz
    k = np.arange(1, order + 1)
    poles = w * np.exp(1j * np.pi * (2 * k + order - 1) / (2 * order))
    den = np.real(np.poly(poles))
    # Controllable canonical form of w^n / den(s).
    n = order
    A = np.zeros((n, n))
    A[:-1, 1:] = np.eye(n - 1)
    A[-1, :] = -den[:0:-1]
    B = np.zeros((n, 1))
    B[-1, 0] = 1.0
    C = np.zeros((1, n))
    C[0, 0] = den[-1]
    return (A, B, C, np.zeros((1, 1)))


def butterworth_frf(f_hz: float, order: int, s: np.ndarray) -> np.ndarray:
    """Return the Butterworth low-pass response at Laplace points ``s``."""
    if order == 0:
        return np.ones_like(s)
    w = 2 * np.pi * f_hz
    k = np.arange(1, order + 1)
    poles = w * np.exp(1j * np.pi * (2 * k + order - 1) / (2 * order))
    out = np.ones_like(s)
    for p in poles:
        out = out * (-p) / (s - p)
    return out


def pade_ss(delay_s: float, order: int):
    """Return a well-scaled ``StateSpace`` of the order-``order`` Pade approximant of e^{-s delay}.

    Realized for a unit delay, then time-scaled (A, B divided by the delay), which avoids
    the 1e25-sized polynomial coefficients of a direct transfer-function realization.
    """
    import control as ct  # lazily: python-control takes ~1 s to import; loading a stage needs none of it
    from scipy import signal  # lazily, as control: scipy.signal takes ~0.5 s; loading a stage needs none of it

    num, den = ct.pade(1.0, order)
    # scipy's controller canonical form, as python-control gives without slycot: with slycot
    # importable ct.tf2ss switches to TD04AD (another realization), and results must not depend on it
    A, B, C, D = signal.tf2ss(num, den)
    return ct.ss(A / delay_s, B / delay_s, C, D)


def _linear_blocks(mf: ModalForm, pade_order: int):
    """Return (u -> m, m -> v) python-control blocks of the modal form: amplifiers and modes, then sensors."""
    import control as ct  # lazily, as in Stage.linear

    # Amplifier low-passes: w = amp(u).
    amps = []
    for b in range(2):
        wa = mf.amp_omega[b]
        amps.append(ct.ss([[-wa]], [[wa]], [[1.0]], [[0.0]]) if np.isfinite(wa) else ct.ss([], [], [], [[1.0]]))
    # Modal mechanics: m = M(w), the oscillator blocks placed on the diagonal.
    Aq, bq, C = mf.oscillator_blocks()
    n = Aq.shape[0]
    idx = 2 * np.arange(n)[:, None] + np.arange(2)[None, :]          # (n, 2): the states of oscillator i
    A = np.zeros((2 * n, 2 * n))
    A[idx[:, :, None], idx[:, None, :]] = Aq
    B = np.zeros((2 * n, 2))
    B[1::2] = bq
    mech = ct.series(ct.append(*amps), ct.ss(A, B, C, mf.D))
    # Sensors: v = delay(S(m)).
    sens = []
    for a in range(2):
        Sa = ct.ss(*mf.sensor_ss[a])
        if pade_order > 0 and mf.delay_s[a] > 0:
            Sa = ct.series(Sa, pade_ss(mf.delay_s[a], pade_order))
        sens.append(Sa)
    return mech, ct.append(*sens)


@dataclass(frozen=True)
class Stage:
    """A 2-input 2-output piezo flexure stage (see the module docstring for the signal chain).

    Immutable: ``axes`` is a read-only mapping, ``modes`` a tuple and ``feedthrough`` a tuple
    of tuples, so a stage cannot change under the simulator's cached coefficients; build a
    changed stage with ``dataclasses.replace``.

    Parameters
    ----------
    name, description : str
        Short name and one-line description.
    converters : Converters
        DAC/ADC resolution and range, sample rate, computation delay.
    axes : mapping {"x": Axis, "y": Axis}
        Amplifier, sensor, travel and nonlinear effects of each axis (stored read-only).
    modes : sequence of Mode
        Structural modes with their modal gains (stored as a tuple).
    feedthrough : 2x2 nested sequence
        ``feedthrough[a][b]`` = D_ab [V/V], the static residual from input b to output a.
    source : str, optional
        Where the description came from (``preset:NAME`` or a path); not compared.
    provenance : mapping, optional
        Where each value came from, for a stage built by :meth:`from_model` (``{key: {"value",
        "source"}}`` plus ``fit``); empty for a stage read from a file. Not compared.

    Examples
    --------
    >>> import nanoscan.stage as st
    >>> stage = st.load("yong2009")
    >>> stage.fs_hz, stage.modes_of("x")[0].freq_hz
    (40000.0, 2682.13)
    >>> stage.axes["x"] = None
    Traceback (most recent call last):
    TypeError: 'mappingproxy' object does not support item assignment
    """

    name: str
    description: str
    converters: Converters
    axes: types.MappingProxyType  # {"x": Axis, "y": Axis}, read-only
    modes: tuple                  # tuple[Mode, ...]
    feedthrough: tuple            # ((xx, xy), (yx, yy)): feedthrough[a][b] = D_ab [V/V]
    source: str = field(default="", compare=False)
    provenance: types.MappingProxyType = field(default_factory=lambda: types.MappingProxyType({}), compare=False,
                                               repr=False)

    def __post_init__(self):
        object.__setattr__(self, "axes", types.MappingProxyType(dict(self.axes)))
        object.__setattr__(self, "provenance", _frozen(self.provenance))
        object.__setattr__(self, "modes", tuple(self.modes))
        object.__setattr__(self, "feedthrough", _pair_of_pairs(self.feedthrough))

    def __reduce__(self):
        # A mappingproxy does not pickle: rebuild from plain fields (dask sweeps ship stages).
        return (_rebuild_stage, (tuple((f.name, _plain(getattr(self, f.name))) for f in fields(self)),))

    # -- convenience -------------------------------------------------------------
    @property
    def dt_s(self) -> float:
        """Controller sample period [s]."""
        return self.converters.dt_s

    @property
    def fs_hz(self) -> float:
        """Controller sample rate [Hz]."""
        return self.converters.sample_rate_hz

    def sensor_gain(self, axis: str) -> float:
        """Return the sensor gain of ``axis``.

        Parameters
        ----------
        axis : {"x", "y"}

        Returns
        -------
        float
            Static sensor gain [m/V] (position per sensor volt).
        """
        return self.axes[axis].sensor.gain_m_per_v

    def modes_of(self, axis: str) -> tuple:
        """Return the modes of ``axis``: those dominating its direct path, by increasing frequency.

        Parameters
        ----------
        axis : {"x", "y"}

        Returns
        -------
        tuple of Mode
            The modes with ``mode.axis == axis`` (larger ``|gain_aa|``), sorted by ``freq_hz``.
        """
        return tuple(sorted((m for m in self.modes if m.axis == axis), key=lambda m: m.freq_hz))

    # -- linear model ------------------------------------------------------------
    def frf(self, freq_hz) -> np.ndarray:
        """Return the exact 2x2 frequency response, evaluated in closed form.

        Parameters
        ----------
        freq_hz : float or array_like
            Frequencies [Hz], finite and >= 0 (0 gives the static gain).

        Returns
        -------
        numpy.ndarray, shape (n, 2, 2), complex
            ``G[k, a, b] = v_a / u_b`` [V/V] at ``freq_hz[k]``, with the exact transport delay
            e^{-j w tau} of each sensor (no Pade approximation).

        Raises
        ------
        ValueError
            ``freq_hz`` is not a 1-D array of finite frequencies >= 0.
        """
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        if f.ndim != 1 or not np.all(np.isfinite(f)) or np.any(f < 0):
            raise ArgumentError("freq_hz must be a 1-D array of finite frequencies >= 0")
        s = 2j * np.pi * f
        G = np.zeros((f.size, 2, 2), dtype=complex)
        for b, ax_b in enumerate(AXES):
            amp = self.axes[ax_b].amplifier
            A = 1.0 if not np.isfinite(amp.lowpass_hz) else (2 * np.pi * amp.lowpass_hz) / (s + 2 * np.pi * amp.lowpass_hz)
            for a, ax_a in enumerate(AXES):
                mech = np.full(f.size, self.feedthrough[a][b], dtype=complex)
                for m in self.modes:
                    w = 2 * np.pi * m.freq_hz
                    mech += m.gain[a][b] * w**2 / (s**2 + 2 * m.damping * w * s + w**2)
                sen = self.axes[ax_a].sensor
                S = butterworth_frf(sen.lowpass_hz, sen.lowpass_order, s) * np.exp(-s * sen.delay_s)
                G[:, a, b] = S * mech * A
        return G

    def dc_gain(self) -> np.ndarray:
        """Return the 2x2 static gain of the linear model.

        Returns
        -------
        numpy.ndarray, shape (2, 2)
            ``dc[a, b]`` = G_ab(0) [V/V]: the sum of the modal gains and the feed-through.
        """
        return self.frf([0.0])[0].real

    def modal(self) -> ModalForm:
        """Return the block-diagonal modal form the simulator runs on.

        Returns
        -------
        ModalForm
            One 2-state oscillator per mode and driving input (inputs x first, modes by
            frequency), the feed-through, amplifier poles, sensor low-passes and delays.
        """
        # One oscillator per (mode, input) with a nonzero column of modal gains, inputs x first.
        osc = [(m, b) for b in range(2) for m in sorted(self.modes, key=lambda m: m.freq_hz)
               if m.gain[0][b] != 0.0 or m.gain[1][b] != 0.0]
        omega = np.array([2 * np.pi * m.freq_hz for m, _ in osc])
        zeta = np.array([m.damping for m, _ in osc])
        idx = np.array([b for _, b in osc], dtype=np.int64)
        gain = np.array([[m.gain[0][b], m.gain[1][b]] for m, b in osc]).reshape(-1, 2)
        amp_omega = np.array([2 * np.pi * self.axes[a].amplifier.lowpass_hz for a in AXES])
        sensor_ss = tuple(butterworth_ss(self.axes[a].sensor.lowpass_hz, self.axes[a].sensor.lowpass_order) for a in AXES)
        delay = np.array([self.axes[a].sensor.delay_s for a in AXES])
        return ModalForm(omega=omega, zeta=zeta, input_index=idx, gain=gain, D=np.array(self.feedthrough, dtype=float),
                         amp_omega=amp_omega, sensor_ss=sensor_ss, delay_s=delay)

    def linear(self, *, pade_order: int = 6, with_motion: bool = False):
        """Return the 2x2 continuous LTI u [V] -> v [V] as a python-control ``StateSpace``.

        Parameters
        ----------
        pade_order : int, optional
            Order 0..12 of the Pade approximants of the sensor delays (0 drops them; ``frf`` is
            exact). Default 6.
        with_motion : bool, optional
            Prepend the outputs ``m_x, m_y``: the stage's motion before the sensor chain, in
            sensor volts (true position = sensor gain x m).

        Returns
        -------
        control.StateSpace
            Inputs ``u_x, u_y``, outputs ``v_x, v_y`` (after ``m_x, m_y`` with ``with_motion``).
            States: amplifier poles, the modal oscillators, then per output the sensor
            low-pass and the Pade delay; diagonally balanced.

        Raises
        ------
        ValueError
            ``pade_order`` is not an integer in [0, 12].
        """
        import control as ct  # lazily: python-control takes ~1 s to import; loading a stage needs none of it

        if not isinstance(pade_order, int) or pade_order < 0 or pade_order > 12:
            raise ArgumentError(f"pade_order must be an integer in [0, 12]; got {pade_order!r}")
        mech, sen = _linear_blocks(self.modal(), pade_order)         # u -> m, m -> v
        names = ["v_x", "v_y"]
        if with_motion:                                              # [m; v] = [I; S] m
            sen = ct.ss(sen.A, sen.B, np.vstack([np.zeros((2, sen.nstates)), sen.C]),
                        np.vstack([np.eye(2), sen.D]))
            names = ["m_x", "m_y"] + names
        sys = ct.series(mech, sen)
        # Diagonal similarity balancing (LAPACK gebal): the sensor filters and Pade blocks put
        # entries of 1e4..1e14 side by side; balancing brings A's rows and columns to like norms
        # so that frequency responses and Riccati solves on this model stay accurate.
        A, (sc, _) = matrix_balance(sys.A, permute=False, separate=True)
        B = sys.B / sc[:, None]
        C = sys.C * sc[None, :]
        return ct.ss(A, B, C, sys.D, inputs=["u_x", "u_y"], outputs=names, name=f"stage_{self.name}")
