"""Weighting functions of the H-infinity design (Fig. 9/12 of the paper).

``paper_weights(axis)`` returns Eq. (4)/(5) (band-pass on the cross-coupling disturbance) and
Eq. (6) (performance), verbatim from ``nanoscan.paper``. The control-effort weight W_u is a
constant not printed in the paper; ``choose_wu`` (in ``nanoscan.design.axis``) picks it by the
documented rule. ``auto_bandpass`` places a band-pass weight on the cross-coupling resonances of
a measured FRF the way Fig. 12 shows.
"""
from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.signal import find_peaks

from nanoscan import paper
from nanoscan.design.slycot_free import as_ss, zeros
from nanoscan.errors import ArgumentError

#: W_u used when none is given and no rule is run (the value checked in issue #5).
DEFAULT_WU = 1e-3

#: The first mode [Hz] the paper's weights are placed for (Sec. 4: 2.7 kHz), and the relative
#: distance from it within which a stage is "the paper's range" (the band-pass misplacement rule's 10 %).
PAPER_FIRST_MODE_HZ = paper.MODES_HZ[0]
PAPER_RANGE_FRACTION = 0.10


def paper_range_hz() -> tuple:
    """Return the (low, high) first-mode frequencies [Hz] the paper's weights are placed for."""
    return (PAPER_FIRST_MODE_HZ * (1 - PAPER_RANGE_FRACTION), PAPER_FIRST_MODE_HZ * (1 + PAPER_RANGE_FRACTION))


def paper_weights_hint(f1_hz: float) -> str | None:
    """Return the hint to use ``--weights auto`` when ``f1_hz`` (the stage's first mode [Hz]) is outside
    the paper's range (:func:`paper_range_hz`), else None."""
    lo, hi = paper_range_hz()
    if lo <= f1_hz <= hi:
        return None
    return (f"the paper's weights are placed for its stage's first mode near {PAPER_FIRST_MODE_HZ:.0f} Hz "
            f"({lo:.0f}-{hi:.0f} Hz), this stage's first mode is at {f1_hz:.0f} Hz: use --weights auto, which "
            f"places the weights on the stage")


def _as_ss(w, name):
    if isinstance(w, (int, float)):
        w = ct.ss([], [], [], [[float(w)]])
    if not isinstance(w, (ct.StateSpace, ct.TransferFunction)):
        raise ArgumentError(f"weight {name} must be a python-control LTI model or a number; got {type(w).__name__}")
    if isinstance(w, ct.TransferFunction):
        num = np.trim_zeros(np.atleast_1d(np.squeeze(w.num[0][0])), "f")
        den = np.trim_zeros(np.atleast_1d(np.squeeze(w.den[0][0])), "f")
        if num.size > den.size:
            raise ArgumentError(f"weight {name} is improper (numerator degree {num.size - 1} > denominator degree "
                             f"{den.size - 1}); add poles above the frequency range of interest")
        w = as_ss(w)
    if (w.ninputs, w.noutputs) != (1, 1):
        raise ArgumentError(f"weight {name} must be SISO; got {w.noutputs}x{w.ninputs}")
    if w.dt:
        raise ArgumentError(f"weight {name} must be continuous time (dt = 0); got dt = {w.dt}")
    if w.nstates and np.any(np.linalg.eigvals(w.A).real >= 0):
        raise ArgumentError(f"weight {name} must be stable (poles in the open left half plane)")
    return w


@dataclass(frozen=True)
class Weights:
    """The weights of one axis: W_p (performance), W_bp (cross-coupling band-pass), W_u (effort).

    ``w_t`` (optional, not in the paper) weights the complementary sensitivity T (the sensor
    output v): ``--weights auto`` uses it to keep the resonances out of the loop (``design.auto``).
    """

    w_p: object          # control.StateSpace, SISO, continuous, stable, proper
    w_bp: object         # control.StateSpace, SISO, continuous, stable, proper
    w_u: float           # constant, > 0
    name: str = "custom"
    w_t: object = None   # control.StateSpace (SISO, continuous, stable, proper) or None: no T weight

    def __post_init__(self):
        object.__setattr__(self, "w_p", _as_ss(self.w_p, "w_p"))
        object.__setattr__(self, "w_bp", _as_ss(self.w_bp, "w_bp"))
        if self.w_t is not None:
            object.__setattr__(self, "w_t", _as_ss(self.w_t, "w_t"))
        wu = self.w_u
        if isinstance(wu, bool) or not isinstance(wu, (int, float)) or not np.isfinite(wu) or wu <= 0:
            raise ArgumentError(f"w_u must be a finite constant > 0 (it penalizes the control effort; zero makes D12 "
                             f"rank deficient); got {wu!r}")
        object.__setattr__(self, "w_u", float(wu))

    def with_wu(self, w_u: float) -> "Weights":
        """Return a copy with W_u replaced."""
        return Weights(self.w_p, self.w_bp, w_u, self.name, self.w_t)

    def to_dict(self) -> dict:
        """Return a JSON-able description (zeros/poles/gain of each weight, W_u)."""
        def zpk(w):
            # Zeros, poles and high-frequency-free gain (numerically clean, unlike ss -> tf
            # polynomial coefficients spanning 18 decades).
            z = np.asarray(zeros(w))
            p = np.asarray(as_ss(w).poles())
            if p.size:
                s0 = 1j * float(np.exp(np.mean(np.log(np.abs(p)))))     # where the weight is well above rounding
                k = float(np.real(ct.evalfr(w, s0) * np.prod(s0 - p) / np.prod(s0 - z)))
            else:
                k = float(w.D[0, 0])

            def pts(v):
                return [[float(f"{c.real:.10g}"), float(f"{c.imag:.10g}")] for c in sorted(v, key=lambda c: (abs(c), c.imag))]

            return {"zeros": pts(z), "poles": pts(p), "gain": float(f"{k:.10g}")}

        out = {"name": self.name, "w_p": zpk(self.w_p), "w_bp": zpk(self.w_bp), "w_u": self.w_u}
        if self.w_t is not None:
            out["w_t"] = zpk(self.w_t)
        return out


def paper_weights(axis: str = "x", w_u: float = DEFAULT_WU) -> Weights:
    """Return the paper's weights for ``axis``: W_bpx (Eq. 4) or W_bpy (Eq. 5), W_p (Eq. 6), and ``w_u``.

    Parameters
    ----------
    axis : {"x", "y"}
    w_u : float
        Constant control-effort weight (dimensionless, > 0).

    Returns
    -------
    Weights
        Named "paper".

    Raises
    ------
    ValueError
        An unknown axis or a W_u that is not a finite number > 0.
    """
    if axis not in ("x", "y"):
        raise ArgumentError(f"axis must be 'x' or 'y'; got {axis!r}")
    w_bp = paper.w_bpx() if axis == "x" else paper.w_bpy()
    return Weights(w_p=paper.w_p(), w_bp=w_bp, w_u=w_u, name="paper")


def auto_bandpass(freq_hz, coupling, *, n_peaks: int = 3, zeta: float | None = None, fmax_hz: float | None = None):
    # Over 60 lines only by its numpydoc docstring; the body is one pass of short steps.
    """Return a band-pass weight (``StateSpace``) placed on the coupling resonances of an FRF (Fig. 12).

    The construction of Eq. (4)/(5), read off the FRF instead of by hand:

    * k s / (s^2 + 2 z1 w1 s + w1^2) on the largest coupling peak w1, with z1 = 2.5x the peak's
      half-power damping (Eq. 4: 0.025 on a mode of damping 0.010);
    * when further peaks w2 < w3 exist, (s^2 + 2 0.045 wa s + wa^2)/(s^2 + 2 0.1 wb s + wb^2) with
      wa = sqrt(w1 w2) (the valley between the first two modes) and wb = sqrt(w2 w3) (or 1.15 w2
      with only two peaks): it lifts the weight over the higher modes (Eq. 4: 3.75 and 7.0 kHz for
      modes at 2.7, 6.0 and 7.6 kHz; this rule gives 4.0 and 6.8 kHz);
    * k such that the weight touches the coupling magnitude at w1.

    Parameters
    ----------
    freq_hz : array_like
        Frequencies [Hz], 1-D, at least 8 points.
    coupling : array_like
        The complex off-diagonal FRF at ``freq_hz`` (any normalization).
    n_peaks : int
        Coupling peaks used (the largest and up to ``n_peaks - 1`` above it).
    zeta : float, optional
        Damping of the main section (default 2.5x the peak's half-power damping, at most 0.5).
    fmax_hz : float, optional
        Ignore the FRF above this frequency [Hz].

    Returns
    -------
    control.StateSpace
        The band-pass weight (SISO, continuous, stable).

    Raises
    ------
    ValueError
        Arrays of different shapes, fewer than 8 points, or no peak with 3 dB prominence.
    """
    f = np.asarray(freq_hz, dtype=float)
    mag = np.abs(np.asarray(coupling))
    if f.ndim != 1 or mag.shape != f.shape or f.size < 8:
        raise ArgumentError("freq_hz and coupling must be 1-D arrays of the same length (at least 8 points)")
    if fmax_hz is not None:
        keep = f <= fmax_hz
        f, mag = f[keep], mag[keep]
    pk, _ = find_peaks(20 * np.log10(np.maximum(mag, 1e-300)), prominence=3.0)
    if pk.size == 0:
        raise ArgumentError("no coupling resonance found in the FRF (no peak with 3 dB prominence)")
    main = pk[np.argmax(mag[pk])]
    higher = np.sort(pk[f[pk] > f[main] * 1.2])
    higher = higher[np.argsort(-mag[higher])][: max(0, n_peaks - 1)] if higher.size else higher
    higher = np.sort(higher)
    # Half-power width of the main peak gives its damping.
    half = mag[main] / np.sqrt(2)
    lo = main
    while lo > 0 and mag[lo] > half:
        lo -= 1
    hi = main
    while hi < f.size - 1 and mag[hi] > half:
        hi += 1
    z_meas = max((f[hi] - f[lo]) / (2 * f[main]), 1e-3)
    z1 = zeta if zeta is not None else min(0.5, 2.5 * z_meas)
    w1 = 2 * np.pi * f[main]
    W = ct.tf([1.0, 0.0], [1.0, 2 * z1 * w1, w1 * w1])
    if higher.size:
        w2 = 2 * np.pi * f[higher[0]]
        wa = np.sqrt(w1 * w2)
        wb = np.sqrt(w2 * 2 * np.pi * f[higher[1]]) if higher.size > 1 else 1.15 * w2
        W = W * ct.tf([1.0, 2 * 0.045 * wa, wa * wa], [1.0, 2 * 0.1 * wb, wb * wb])
    k = mag[main] / float(np.abs(ct.evalfr(W, 1j * w1)))
    return as_ss(W * k)
