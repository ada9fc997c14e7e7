"""The generalized plant of Fig. 9/10, built by signal name.

One axis (the paper's SISO design): the H-infinity controller K_h drives an integrator I(s)
cascaded with the plant (Fig. 9), so the implemented controller is K = I(s) K_h::

    u_h  = K_h e                     controller output (V/s: rate of the amplifier input)
    u    = I(s) (u_h [+ w_di d_i])   amplifier input [V]; I = 1/(s + eps) or 1/s
    u_d  = e^{-s tau} u              digital-loop delay (computation + ZOH), Pade approximant
    v    = G(s) u_d                  sensor volts
    e    = r - v - W_bp(s) n_d       tracking error, the measurement (cross-coupling n_d)
    z1   = W_p(s) e,  z2 = W_u u_h
    z3   = W_t(s) v                  only with a T weight (``Weights.w_t``, ``--weights auto``)

Exogenous inputs w = (r, n_d[, d_i]), control input u_h; outputs z = (z1, z2), measurement e.
W_u weights the integrator input u_h (the only signal with a direct path from the control input,
so D12 has full rank); with the integrator this bounds the drive's rate |s K S|.

Integral action, two routes:

* ``"shift"``: synthesis on I = 1/(s + eps), the implemented controller uses the exact 1/s.
  ``eps`` (rad/s) must sit far below the bandwidth; by default it is W_p's pole (19.87 rad/s for
  Eq. 6, see ``default_eps``), which leaves no slow closed-loop tail.
* ``"disturbance"``: the exact 1/s stays in the plant and an input disturbance d_i, weighted by
  ``w_di`` (100 by default), enters the integrator so its mode is excited from w (the second
  imaginary-axis condition then holds). A small w_di (1) leaves a slow tail (0.4 % of a step
  after 0.2 s on Eq. 2); 100 removes it at the cost of 2.5 % in gamma.
"""
from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np

from nanoscan.design.slycot_free import as_ss, tf2ss
from nanoscan.errors import ArgumentError

#: Integrator shift eps of the "shift" route [rad/s] when W_p has no pole to take it from.
DEFAULT_EPS = 20.0
#: Default weight of the input-disturbance channel of the "disturbance" route [(V/s) per unit].
DEFAULT_W_DI = 100.0


def default_eps(weights) -> float:
    """Return the integrator shift eps [rad/s] for ``weights``: the slowest pole of W_p (19.87 rad/s for Eq. 6).

    Why there: the synthesis answers the shifted pole -eps with a controller zero near -eps; with the
    exact 1/s put back that zero leaves a closed-loop pole near -eps. Its residue vanishes when -eps is
    W_p's own pole, so the implemented loop has no slow tail. On Eq. (2) with W_u = 3e-4, eps = 1 rad/s
    leaves 0.5 % of a step after 50 ms; eps = 19.87 rad/s leaves 2e-8.
    """
    p = np.abs(np.linalg.eigvals(weights.w_p.A)) if weights.w_p.nstates else np.zeros(0)
    p = p[p > 0]
    return float(min(p.min(), 100.0)) if p.size else DEFAULT_EPS


@dataclass(frozen=True)
class GeneralizedPlant:
    """The generalized plant P (inputs w..., u_h; outputs z1, z2, e) and how it was built."""

    P: object                 # control.StateSpace, continuous
    nmeas: int
    ncon: int
    integrator: str           # "shift", "disturbance" or "none"
    eps_rad_s: float          # shift of the synthesis integrator (0 for exact 1/s or none)
    delay_s: float            # delay in the design model (Pade), 0 if none
    pade_order: int
    w_di: float               # weight of d_i ("disturbance" route), else 0


def pade_ss(delay_s: float, order: int):
    """Return a ``StateSpace`` of the order-``order`` Pade approximant of e^{-s delay_s}."""
    if delay_s <= 0 or order == 0:
        return ct.ss([], [], [], [[1.0]])
    num, den = ct.pade(1.0, order)
    unit = tf2ss(num, den)
    return ct.ss(unit.A / delay_s, unit.B / delay_s, unit.C, unit.D)


def _named(sys, inputs, outputs):
    s = as_ss(sys)
    return ct.ss(s.A, s.B, s.C, s.D, inputs=inputs, outputs=outputs)


def check_siso_model(G, name="model"):
    """Return ``G`` as a continuous SISO ``StateSpace``; raise ``ValueError`` if it is not one."""
    if isinstance(G, ct.TransferFunction):
        num = np.trim_zeros(np.atleast_1d(np.squeeze(G.num[0][0])), "f") if G.ninputs == G.noutputs == 1 else None
        den = np.trim_zeros(np.atleast_1d(np.squeeze(G.den[0][0]))) if G.ninputs == G.noutputs == 1 else None
        if num is not None and num.size > den.size:
            raise ArgumentError(f"{name} is improper (more zeros than poles)")
    if not isinstance(G, (ct.StateSpace, ct.TransferFunction)):
        raise ArgumentError(f"{name} must be a python-control LTI model; got {type(G).__name__}")
    G = as_ss(G)
    if (G.noutputs, G.ninputs) != (1, 1):
        raise ArgumentError(f"{name} must be SISO (1 input, 1 output) for a per-axis design; got "
                         f"{G.noutputs} outputs x {G.ninputs} inputs")
    if G.dt:
        raise ArgumentError(f"{name} must be continuous time (dt = 0); got dt = {G.dt}")
    for m in ("A", "B", "C", "D"):
        if not np.all(np.isfinite(getattr(G, m))):
            raise ArgumentError(f"{name}: {m} has non-finite entries")
    return G


def axis_plant(G, weights, *, integrator: str = "shift", eps_rad_s: float = DEFAULT_EPS,
               delay_s: float = 0.0, pade_order: int = 2, w_di: float = DEFAULT_W_DI) -> GeneralizedPlant:
    """Return the ``GeneralizedPlant`` of one axis (Fig. 9/10), see the module docstring.

    Parameters
    ----------
    G : LTI, SISO continuous
        Design model u [V] -> v [V] (Eq. 2 or 3).
    weights : Weights
    integrator : {"shift", "disturbance", "none"}
    eps_rad_s : float
        Shift of the synthesis integrator 1/(s + eps) for the "shift" route, in (0, 100] rad/s.
    delay_s : float
        Loop delay put into the design model as a Pade approximant (0: none).
    pade_order : int
        Order of that approximant, in [1, 8].
    w_di : float
        Weight of the integrator-input disturbance d_i ("disturbance" route), > 0.
    """
    G = check_siso_model(G)
    if integrator not in ("shift", "disturbance", "none"):
        raise ArgumentError(f"integrator_route must be 'shift' or 'disturbance' (or integrator=False); got {integrator!r}")
    if integrator == "shift" and not (0 < eps_rad_s <= 100):
        raise ArgumentError(f"eps (integrator shift) must be in (0, 100] rad/s; got {eps_rad_s!r}")
    if not (np.isfinite(delay_s) and delay_s >= 0):
        raise ArgumentError(f"delay_s must be >= 0; got {delay_s!r}")
    if not (isinstance(pade_order, int) and 1 <= pade_order <= 8):
        raise ArgumentError(f"pade_order must be an integer in [1, 8]; got {pade_order!r}")
    if integrator == "disturbance" and not (np.isfinite(w_di) and w_di > 0):
        raise ArgumentError(f"w_di must be > 0; got {w_di!r}")
    blocks = [
        _named(G, ["u_d"], ["v"]),
        _named(pade_ss(delay_s, pade_order), ["u"], ["u_d"]),
        _named(weights.w_p, ["e"], ["z1"]),
        _named(weights.w_bp, ["n_d"], ["d_bp"]),
        _named(ct.ss([], [], [], [[weights.w_u]]), ["u_h"], ["z2"]),
        ct.summing_junction(inputs=["r", "-v", "-d_bp"], output="e"),
    ]
    inputs = ["r", "n_d"]
    if integrator == "none":
        blocks.append(_named(ct.ss([], [], [], [[1.0]]), ["u_h"], ["u"]))
    elif integrator == "shift":
        blocks.append(_named(ct.ss([[-eps_rad_s]], [[1.0]], [[1.0]], [[0.0]]), ["u_i"], ["u"]))
        blocks.append(_named(ct.ss([], [], [], [[1.0]]), ["u_h"], ["u_i"]))
    else:
        blocks.append(_named(ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]]), ["u_i"], ["u"]))
        blocks.append(ct.summing_junction(inputs=["u_h", "d_iw"], output="u_i"))
        blocks.append(_named(ct.ss([], [], [], [[w_di]]), ["d_i"], ["d_iw"]))
        inputs.append("d_i")
    inputs.append("u_h")
    outputs = ["z1", "z2", "e"]
    if weights.w_t is not None:
        blocks.append(_named(weights.w_t, ["v"], ["z3"]))
        outputs = ["z1", "z2", "z3", "e"]
    sys = ct.interconnect(blocks, inplist=inputs, outlist=outputs, check_unused=False)
    P = ct.ss(sys.A, sys.B, sys.C, sys.D, inputs=inputs, outputs=outputs)
    return GeneralizedPlant(P=P, nmeas=1, ncon=1, integrator=integrator,
                            eps_rad_s=float(eps_rad_s) if integrator == "shift" else 0.0,
                            delay_s=float(delay_s), pade_order=pade_order if delay_s > 0 else 0,
                            w_di=float(w_di) if integrator == "disturbance" else 0.0)
