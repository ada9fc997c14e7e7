"""Weighting functions of the H-infinity design (Fig. 9/12 of the paper).

``paper_weights(axis)`` returns Eq. (4)/(5) (band-pass on the cross-coupling disturbance) and
Eq. (6) (performance), verbatim from ``nanoscan.paper``. The control-effort weight W_u is a
constant not printed in the paper; ``choose_wu`` (in ``nanoscan.design.axis``) picks it by the
documented rule. ``auto_bandpass`` places a band-pass weight on the cross-coupling resonances of
a measured FRF the way Fig. 12 shows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: W_u used when none is given and no rule is run (the value checked in issue #5).
DEFAULT_WU = 1e-3


def _as_ss(w, name):
    import control as ct

    if isinstance(w, (int, float)):
        w = ct.ss([], [], [], [[float(w)]])
    if not isinstance(w, (ct.StateSpace, ct.TransferFunction)):
        raise ValueError(f"weight {name} must be a python-control LTI model or a number; got {type(w).__name__}")
    if isinstance(w, ct.TransferFunction):
        num = np.trim_zeros(np.atleast_1d(np.squeeze(w.num[0][0])), "f")
        den = np.trim_zeros(np.atleast_1d(np.squeeze(w.den[0][0])), "f")
        if num.size > den.size:
            raise ValueError(f"weight {name} is improper (numerator degree {num.size - 1} > denominator degree "
                             f"{den.size - 1}); add poles above the frequency range of interest")
        w = ct.ss(w)
    if (w.ninputs, w.noutputs) != (1, 1):
        raise ValueError(f"weight {name} must be SISO; got {w.noutputs}x{w.ninputs}")
    if w.dt:
        raise ValueError(f"weight {name} must be continuous time (dt = 0); got dt = {w.dt}")
    if w.nstates and np.any(np.linalg.eigvals(w.A).real >= 0):
        raise ValueError(f"weight {name} must be stable (poles in the open left half plane)")
    return w


@dataclass(frozen=True)
class Weights:
    """The weights of one axis: W_p (performance), W_bp (cross-coupling band-pass), W_u (effort)."""

    w_p: object          # control.StateSpace, SISO, continuous, stable, proper
    w_bp: object         # control.StateSpace, SISO, continuous, stable, proper
    w_u: float           # constant, > 0
    name: str = "custom"

    def __post_init__(self):
        object.__setattr__(self, "w_p", _as_ss(self.w_p, "w_p"))
        object.__setattr__(self, "w_bp", _as_ss(self.w_bp, "w_bp"))
        wu = self.w_u
        if isinstance(wu, bool) or not isinstance(wu, (int, float)) or not np.isfinite(wu) or wu <= 0:
            raise ValueError(f"w_u must be a finite constant > 0 (it penalizes the control effort; zero makes D12 "
                             f"rank deficient); got {wu!r}")
        object.__setattr__(self, "w_u", float(wu))

    def with_wu(self, w_u: float) -> "Weights":
        """Return a copy with W_u replaced."""
        return Weights(self.w_p, self.w_bp, w_u, self.name)

    def to_dict(self) -> dict:
        """Return a JSON-able description (zeros/poles/gain of each weight, W_u)."""
        import control as ct

        def zpk(w):
            tf = ct.tf(w)
            num = np.atleast_1d(np.squeeze(tf.num[0][0]))
            den = np.atleast_1d(np.squeeze(tf.den[0][0]))
            return {"num": [float(c) for c in num], "den": [float(c) for c in den]}

        return {"name": self.name, "w_p": zpk(self.w_p), "w_bp": zpk(self.w_bp), "w_u": self.w_u}


def paper_weights(axis: str = "x", w_u: float = DEFAULT_WU) -> Weights:
    """Return the paper's weights for ``axis``: W_bpx (Eq. 4) or W_bpy (Eq. 5), W_p (Eq. 6), and ``w_u``."""
    from nanoscan import paper

    if axis not in ("x", "y"):
        raise ValueError(f"axis must be 'x' or 'y'; got {axis!r}")
    w_bp = paper.w_bpx() if axis == "x" else paper.w_bpy()
    return Weights(w_p=paper.w_p(), w_bp=w_bp, w_u=w_u, name="paper")


def auto_bandpass(freq_hz, coupling, *, n_peaks: int = 2, zeta: float | None = None, fmax_hz: float | None = None):
    """Return a band-pass weight (``StateSpace``) whose peaks sit on the coupling resonances of an FRF.

    The Fig. 12 construction: a differentiating 2nd-order band-pass k s / (s^2 + 2 z1 w1 s + w1^2) at
    the largest coupling peak, times (s^2 + 2 zn wn s + wn^2)/(s^2 + 2 zd wd s + wd^2) sections for each
    further peak (a lead-lag lifting the weight over that peak), the gain set so the weight touches the
    coupling magnitude at the first peak. ``coupling`` is the complex off-diagonal FRF at ``freq_hz``.
    """
    import control as ct
    from scipy.signal import find_peaks

    f = np.asarray(freq_hz, dtype=float)
    mag = np.abs(np.asarray(coupling))
    if f.ndim != 1 or mag.shape != f.shape or f.size < 8:
        raise ValueError("freq_hz and coupling must be 1-D arrays of the same length (at least 8 points)")
    if fmax_hz is not None:
        keep = f <= fmax_hz
        f, mag = f[keep], mag[keep]
    pk, _ = find_peaks(20 * np.log10(np.maximum(mag, 1e-300)), prominence=3.0)
    if pk.size == 0:
        raise ValueError("no coupling resonance found in the FRF (no peak with 3 dB prominence)")
    pk = pk[np.argsort(-mag[pk])][:n_peaks]
    pk = np.sort(pk)
    fp = f[pk]
    # Half-power width of the first peak gives its damping; the weight is 2.5x wider (as Eq. 4/5 are).
    i0 = pk[0]
    half = mag[i0] / np.sqrt(2)
    lo = i0
    while lo > 0 and mag[lo] > half:
        lo -= 1
    hi = i0
    while hi < f.size - 1 and mag[hi] > half:
        hi += 1
    z_meas = max((f[hi] - f[lo]) / (2 * fp[0]), 1e-3)
    z1 = zeta if zeta is not None else min(0.5, 2.5 * z_meas)
    w1 = 2 * np.pi * fp[0]
    W = ct.tf([1.0, 0.0], [1.0, 2 * z1 * w1, w1 * w1])
    for fk in fp[1:]:
        wn = 2 * np.pi * fk
        W = W * ct.tf([1.0, 2 * 0.045 * wn, wn * wn], [1.0, 2 * 0.1 * 1.6 * wn, (1.6 * wn) ** 2])
    # Gain: touch the coupling magnitude at the first peak (Fig. 12).
    k = mag[i0] / float(np.abs(ct.evalfr(W, 1j * w1)))
    return ct.ss(W * k)
