"""Frequency responses of the digital loop that feedforward and learning invert.

The loop of the simulator (``nanoscan.sim``): the controller output c[k] is applied by the
DAC after ``delay_samples`` samples and held (zero-order hold) for one period; the ADC reads
the sensor at t = kT. On the model's continuous FRF G(jw) (u [V] -> v [V], the identified
``nanoscan.lti/1`` model) that is

    G_d(f) = G(j 2 pi f) * ZOH(f) * exp(-j 2 pi f d T),   ZOH(f) = exp(-j pi f T) sinc(f T)

(aliasing neglected: the stage rolls off far below fs/2). With the discrete controller K(z)
(e = r - v, u = K e) at z = exp(j 2 pi f T):

    S = (I + G_d K)^-1,   T = S G_d K   (reference -> sensor),   P = S G_d   (u_ff -> sensor).

``sensor_response`` is the sensor chain of the stage file (Butterworth low-pass and transport
delay): the reading a perfect motion p = r produces, the aim of every learner here.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

from nanoscan.formats import controller_json as ctrl_io
from nanoscan.errors import ConfigError
from nanoscan.stage.model import AXES, butterworth_frf

MIN_FREQ_HZ = 1e-3   # the controller is evaluated no closer to DC than this (integrators)


def continuous_frf(sys, freq_hz) -> np.ndarray:
    """Return the (n, p, m) response of a continuous state-space model at ``freq_hz``.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous-time model (dt = 0), p outputs and m inputs.
    freq_hz : (n,) array_like
        Frequencies [Hz].

    Returns
    -------
    (n, p, m) complex ndarray
        C (j w I - A)^-1 B + D (one linear solve per frequency: exact for repeated poles too).
    """
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    return _resolvent(sys, 2j * np.pi * f)


def _resolvent(sys, points) -> np.ndarray:
    """Return C (p I - A)^-1 B + D at the complex ``points`` (n,), shape (n, p, m)."""
    A, B, C, D = (np.asarray(getattr(sys, m), dtype=float) for m in "ABCD")
    if A.size == 0:
        return np.broadcast_to(D.astype(complex), (points.size,) + D.shape).copy()
    n = A.shape[0]
    M = points[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (points.size,) + B.shape))
    return np.einsum("pi,nim->npm", C, X) + D[None, :, :]


def discrete_frf(sys, freq_hz, dt_s: float) -> np.ndarray:
    """Return the (n, p, m) response of a discrete state-space model at z = exp(j 2 pi f dt).

    Parameters
    ----------
    sys : control.StateSpace
        Discrete-time model with sample period ``dt_s``.
    freq_hz : (n,) array_like
        Frequencies [Hz].
    dt_s : float
        Sample period [s].

    Returns
    -------
    (n, p, m) complex ndarray
    """
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    return _resolvent(sys, np.exp(2j * np.pi * f * dt_s))


def controller_frf(controller, freq_hz) -> np.ndarray:
    """Return the (n, 2, 2) response of a ``nanoscan.formats.Controller`` (diagonal if per axis).

    Parameters
    ----------
    controller : nanoscan.formats.Controller
        Per-axis SISO or 2x2 discrete controller.
    freq_hz : (n,) array_like
        Frequencies [Hz].

    Returns
    -------
    (n, 2, 2) complex ndarray
    """
    dt_s = 1.0 / controller.fs_hz
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    if controller.is_mimo:
        return discrete_frf(controller.xy, f, dt_s)
    K = np.zeros((f.size, 2, 2), dtype=complex)
    K[:, 0, 0] = discrete_frf(controller.x, f, dt_s)[:, 0, 0]
    K[:, 1, 1] = discrete_frf(controller.y, f, dt_s)[:, 0, 0]
    return K


def sensor_response(stage, freq_hz) -> np.ndarray:
    """Return the (n, 2) response of each axis' sensor chain (low-pass x delay) at ``freq_hz``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage whose sensor low-pass and transport delay are used.
    freq_hz : (n,) array_like
        Frequencies [Hz].

    Returns
    -------
    (n, 2) complex ndarray
        S_a(j w) exp(-j w tau_a): the sensor reading per unit of true motion.
    """
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    s = 2j * np.pi * f
    out = np.empty((f.size, 2), dtype=complex)
    for a, ax in enumerate(AXES):
        sen = stage.axes[ax].sensor
        out[:, a] = butterworth_frf(sen.lowpass_hz, sen.lowpass_order, s) * np.exp(-s * sen.delay_s)
    return out


def controller_sha256(controller) -> str:
    """Return the SHA-256 (hex) of a controller's canonical ``nanoscan.controller/1`` JSON.

    Parameters
    ----------
    controller : nanoscan.formats.Controller or None
        None (open loop) hashes as the string ``"open-loop"``.

    Returns
    -------
    str
        64 hex digits; equal for controllers with identical coefficients and metadata.
    """
    if controller is None:
        text = "open-loop"
    else:
        text = json.dumps(ctrl_io.to_dict(controller), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class Loop:
    """The model of the digital loop: identified plant, controller, hold and delay.

    Attributes
    ----------
    model : control.StateSpace
        Continuous 2x2 model u [V] -> v [V] (``nanoscan.lti/1``, as identified).
    controller : nanoscan.formats.Controller or None
        The feedback controller (None: open loop, only ``plant`` is defined).
    fs_hz : float
        Sample rate [Hz].
    delay_samples : int
        Computation delay of the loop [samples].
    freq_scale : float
        The model is evaluated at f / freq_scale (1.0: as identified; 1.1 moves every
        resonance 10 % up). Used for the robustness checks.
    gain_scale : float
        Multiplies the plant's gain (1.0: as identified).
    """

    model: object
    controller: object
    fs_hz: float
    delay_samples: int = 1
    freq_scale: float = 1.0
    gain_scale: float = 1.0

    def plant(self, freq_hz) -> np.ndarray:
        """Return G_d (n, 2, 2): model x hold x computation delay, at ``freq_hz``."""
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        x = f / self.fs_hz
        hold = np.exp(-1j * np.pi * x) * np.sinc(x) * np.exp(-2j * np.pi * x * self.delay_samples)
        G = continuous_frf(self.model, f / self.freq_scale) * self.gain_scale
        return G * hold[:, None, None]

    def responses(self, freq_hz) -> dict:
        """Return {"G", "K", "S", "T", "P"} (each (n, 2, 2)) at ``freq_hz``; see the module docstring."""
        G = self.plant(freq_hz)
        if self.controller is None:
            eye = np.broadcast_to(np.eye(2, dtype=complex), G.shape).copy()
            return {"G": G, "K": np.zeros_like(G), "S": eye, "T": np.zeros_like(G), "P": G}
        # a controller with an integrator (pole at z = 1) is evaluated just off DC: S -> 0, T -> I
        K = controller_frf(self.controller, np.maximum(np.abs(np.atleast_1d(freq_hz)), MIN_FREQ_HZ))
        S = np.linalg.inv(np.eye(2)[None] + G @ K)
        return {"G": G, "K": K, "S": S, "T": S @ G @ K, "P": S @ G}

    def perturbed(self, freq_scale: float, gain_scale: float) -> "Loop":
        """Return this loop with the plant's frequencies and gain scaled (robustness checks)."""
        return Loop(self.model, self.controller, self.fs_hz, self.delay_samples,
                    self.freq_scale * freq_scale, self.gain_scale * gain_scale)


def make_loop(model, controller, stage, *, effects=None) -> Loop:
    """Return the :class:`Loop` for scanning ``stage`` with ``controller`` on ``model``.

    Parameters
    ----------
    model : control.StateSpace
        Continuous 2x2 identified model (u -> v, volts), e.g. ``nanoscan.formats.lti_json.load("model.json")``.
    controller : nanoscan.formats.Controller or None
        The feedback controller.
    stage : nanoscan.stage.Stage
        The stage (its sample rate and computation delay; the plant itself comes from ``model``).
    effects : dict or None
        Simulator effects; with ``"delay"`` off the loop has no computation delay.

    Returns
    -------
    Loop

    Raises
    ------
    ConfigError
        If the model is not a continuous 2x2 system or the controller's rate is not the stage's.
    """
    if getattr(model, "dt", 0) not in (0, None) or (model.noutputs, model.ninputs) != (2, 2):
        raise ConfigError(f"model must be a continuous 2x2 StateSpace (u_x, u_y -> v_x, v_y); "
                          f"got {model.noutputs}x{model.ninputs}, dt = {model.dt!r}")
    if controller is not None and not math.isclose(controller.fs_hz, stage.fs_hz, rel_tol=1e-9):
        raise ConfigError(f"controller fs_hz must equal the stage's sample rate {stage.fs_hz:g} Hz; got {controller.fs_hz:g}")
    delay_on = True if effects is None else bool(effects.get("delay", True))
    delay = int(stage.converters.computation_delay_samples) if delay_on else 0
    return Loop(model=model, controller=controller, fs_hz=float(stage.fs_hz), delay_samples=delay)
