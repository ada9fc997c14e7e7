"""Prandtl-Ishlinskii hysteresis: the weights the simulator uses and a Python reference.

The actuator deviation from its bias, ``d = V - bias`` [V], drives ``n`` play operators

    y_j[k] = max(d[k] - r_j, min(d[k] + r_j, y_j[k-1])),    y_j[-1] = 0 (at rest at the bias),

and the hysteretic output is ``h = sum_j w_j y_j`` [V]. Thresholds are ``r_j = j * R / (n - 1)``
with ``R = span / 4`` (``span = v_max - v_min``), so that every operator's loop is at its widest
in the middle of a full-range cycle, and the weights are ``w_0 = c`` (the elastic part),
``w_j = c * beta`` for j >= 1. For a cycle over the full range [v_min, v_max]:

    loop width at mid-range = sum_j w_j 2 r_j,        output span = sum_j w_j (span - 2 r_j),

so ``beta`` sets the width ratio to ``loop_width``, and ``c = 1``: the elastic weight, which is
all that small signals see, is exactly 1, so the small-signal gain is the stage's linear model.
That model (Eq. 2/3 of the paper, and any FRF a lab measures) is a small-signal measurement:
the paper's FRF used 30 mV of noise, far below the smallest threshold. Large signals then
see a larger average slope, ``1 + beta * s_s / span`` (1.04 for a 1.5 % loop, 1.45 for 12 %,
with 10 operators), as real stacks do: their large-signal d33 exceeds the small-signal one.
With one operator (n = 1) the single threshold is chosen for the width (no elastic part).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nanoscan.errors import ConfigError


@dataclass(frozen=True)
class PlayOperators:
    """Thresholds ``r`` [V] and weights ``w`` of a Prandtl-Ishlinskii model.

    Attributes
    ----------
    r : numpy.ndarray
        (n,) thresholds [V of the actuator input d], non-decreasing.
    w : numpy.ndarray
        (n,) weights (dimensionless).
    """

    r: np.ndarray
    w: np.ndarray

    @property
    def small_signal_gain(self) -> float:
        """Gain for reversals smaller than the second threshold (the elastic weight)."""
        return float(self.w[0]) if self.r[0] == 0 else 0.0


def pi_operators(loop_width: float, operators: int, span_v: float) -> PlayOperators:
    """Return the play operators whose full-range loop is ``loop_width`` x span wide.

    Parameters
    ----------
    loop_width : float
        Loop width as a fraction of the output span for a full-range cycle, in [0, 0.5].
    operators : int
        Number of play operators (>= 1).
    span_v : float
        Actuator range v_max - v_min [V] (> 0).

    Returns
    -------
    PlayOperators
        Thresholds r [V] (r_0 = 0: the elastic part) and weights w (w_0 = 1).

    Raises
    ------
    ConfigError
        An argument out of range, or a width the n operators cannot reach.
    """
    if not (np.isfinite(span_v) and span_v > 0):
        raise ConfigError(f"span_v must be > 0 V; got {span_v!r}")
    if isinstance(operators, bool) or not (isinstance(operators, (int, np.integer)) and operators >= 1):
        raise ConfigError(f"operators must be an integer >= 1; got {operators!r}")
    L = float(loop_width)
    if not (0.0 <= L <= 0.5):
        raise ConfigError(f"loop_width must be in [0, 0.5]; got {loop_width!r}")
    n = int(operators)
    if n == 1 or L == 0.0:
        if L == 0.0:
            return PlayOperators(r=np.zeros(1), w=np.ones(1))
        # width 2r, span (span - 2r):  2r / (span - 2r) = L  ->  r = L span / (2 (1 + L))
        # A single play operator has no elastic part: it is the small-signal gain's only
        # exception (zero gain for reversals below 2r); its weight keeps the full-range span.
        r = L * span_v / (2.0 * (1.0 + L))
        return PlayOperators(r=np.array([r]), w=np.array([span_v / (span_v - 2.0 * r)]))
    R = span_v / 4.0
    r = np.arange(n) * R / (n - 1)
    s_w = np.sum(2.0 * r[1:])                 # width per unit beta
    s_s = np.sum(span_v - 2.0 * r[1:])        # span per unit beta
    # L = beta s_w / (span + beta s_s)
    denom = s_w - L * s_s
    if denom <= 0:
        lmax = s_w / s_s
        raise ConfigError(f"hysteresis.loop_width must be < {lmax:.3f} with {n} play operators; got {L!r}")
    beta = L * span_v / denom
    w = np.full(n, beta)
    w[0] = 1.0                                # small-signal gain = the linear model's
    return PlayOperators(r=r, w=w)


def pi_apply(d, ops: PlayOperators, y0=None) -> np.ndarray:
    """Return the Prandtl-Ishlinskii output h[k] for the input sequence ``d`` [V] (reference).

    A plain-Python loop, for tests and for plotting loops; the simulator runs the same
    recursion in C.

    Parameters
    ----------
    d : array_like of float
        Actuator input sequence d[k] = V - bias [V].
    ops : PlayOperators
        The operators (``pi_operators``).
    y0 : array_like of float, optional
        Initial operator states [V] (default: zeros, at rest at the bias).

    Returns
    -------
    numpy.ndarray
        h[k] [V], same length as d.
    """
    d = np.asarray(d, dtype=float)
    y = np.zeros(ops.r.size) if y0 is None else np.array(y0, dtype=float)
    out = np.empty(d.size)
    for k, dk in enumerate(d):
        y = np.maximum(dk - ops.r, np.minimum(dk + ops.r, y))
        out[k] = ops.w @ y
    return out
