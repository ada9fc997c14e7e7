"""Baselines on the same verification: integral (PI) control, notch + integral, and a 2x2 MIMO H-infinity.

* ``pi_axis``: K = k_i / s (integral-only PI, the classic controller of piezo stages), with k_i the
  largest gain for which the digital loop (ZOH + computation delay) on the design model keeps the
  target phase margin (that of the H-infinity design) and a 6 dB gain margin.
* ``notch_pi_axis``: the same integral controller behind a notch on the first resonance,
  N(s) = (s^2 + 2 zeta_m w s + w^2)/(s^2 + 2 zeta_n w s + w^2), zeta_m the model's damping of the mode
  and zeta_n = 0.5 (the notch width); Tustin pre-warped at the notch frequency.
* ``hinf_mimo``: one 2x2 H-infinity design on a balanced truncation of the 2x2 model: the coupling
  is plant dynamics, not a disturbance; the same W_p and W_u on both loops, the axes' band-pass
  weights as shaped output disturbances, integrators (shifted) and the loop delay on both inputs.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import control as ct
import numpy as np

from nanoscan.design.axis import first_resonance_hz
from nanoscan.design.discretize import discretize
from nanoscan.design.slycot_free import as_ss, tf2ss
from nanoscan.design.reduce import balanced_truncation
from nanoscan.design.synth import hinfsyn
from nanoscan.design.plant import DEFAULT_EPS, check_siso_model, default_eps, pade_ss
from nanoscan.design.verification import DigitalPlant, LoopFigures, require_stable, siso_loop, verify
from nanoscan.errors import ArgumentError, DesignError
from nanoscan.formats import jsonable


@dataclass(frozen=True)
class BaselineDesign:
    """A baseline controller of one axis and its verification figures."""

    axis: str
    method: str                  # "pi" or "notch-pi"
    controller: object           # continuous, u = K e
    controller_d: object         # discrete at fs
    ki: float                    # integral gain [1/s]
    target_phase_margin_deg: float
    fs_hz: float
    delay_samples: int
    loops: dict = field(default_factory=dict)     # name -> LoopFigures
    notch_hz: float = float("nan")
    design_time_s: float = 0.0

    def record(self) -> dict:
        """Return the JSON-able design record."""
        main = self.loops.get("design model, digital")
        rec = {"method": self.method, "gamma": None, "achieved_norm": None, "ki": self.ki,
               "target_phase_margin_deg": self.target_phase_margin_deg, "notch_hz": self.notch_hz,
               "controller_order": int(self.controller_d.nstates), "delay_samples": self.delay_samples,
               "loops": {k: v.to_dict() for k, v in self.loops.items()}, "design_time_s": self.design_time_s}
        if main is not None:
            rec.update({"gain_margin_db": main.gain_margin_db, "phase_margin_deg": main.phase_margin_deg,
                        "delay_margin_s": main.delay_margin_s, "s_bandwidth_hz": main.s_bandwidth_hz,
                        "t_bandwidth_hz": main.t_bandwidth_hz, "s_peak_db": main.s_peak_db,
                        "t_peak_db": main.t_peak_db, "ks_peak_db": main.ks_peak_db,
                        "bandwidth_s_hz": main.s_bandwidth_hz, "bandwidth_t_hz": main.t_bandwidth_hz})
        return jsonable(rec)


def _tune_integral(G, pre, target_pm, fs_hz, delay_samples, min_gm_db=6.0, prewarp_hz=None):
    """Return the largest k_i with PM >= target_pm and GM >= min_gm_db for K = pre(s) k_i / s (bisection in log)."""
    dc = float(np.real(ct.evalfr(ct.series(pre, G), 1e-9j)))
    if dc == 0:
        raise DesignError("baseline: the plant has no DC gain; integral control cannot track")
    sign = np.sign(dc)
    Gp = DigitalPlant(G, fs_hz, delay_samples)

    def ok(ki):
        K = ct.series(ct.ss([[0.0]], [[1.0]], [[sign * ki]], [[0.0]]), pre)
        Kd = discretize(K, fs_hz, prewarp_hz=prewarp_hz)
        f = siso_loop(Gp, Kd, fs_hz=fs_hz, delay_samples=delay_samples, name="t")
        return f.stable and f.phase_margin_deg >= target_pm and f.gain_margin_db >= min_gm_db

    lo, hi = 1e-1, 1e6
    if not ok(lo):
        raise DesignError(f"baseline: even k_i = {lo:g} /s misses the phase margin {target_pm:.1f} deg / 6 dB gain margin")
    for _ in range(50):
        mid = np.sqrt(lo * hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
        if hi / lo < 1.001:
            break
    return sign * lo


def _baseline(G, axis, method, target_pm_deg, fs_hz, delay_samples, verify_models):
    t0 = time.perf_counter()
    G = check_siso_model(G)
    f1 = first_resonance_hz(G)
    if method == "notch-pi":
        p = G.poles()
        p = p[p.imag > 0]
        pole = p[np.argmin(np.abs(np.abs(p) - 2 * np.pi * f1))]
        w, zm = abs(pole), -pole.real / abs(pole)
        pre = tf2ss([1.0, 2 * zm * w, w * w], [1.0, 2 * 0.5 * w, w * w])
    else:
        pre = ct.ss([], [], [], [[1.0]])
    pw = f1 if method == "notch-pi" else None
    ki = _tune_integral(G, pre, target_pm_deg, fs_hz, delay_samples, prewarp_hz=pw)
    K = ct.series(ct.ss([[0.0]], [[1.0]], [[ki]], [[0.0]]), pre)
    Kd = discretize(K, fs_hz, prewarp_hz=pw)
    loops = {}
    for name, Gm in [("design model, digital", G)] + list((verify_models or {}).items()):
        fig = siso_loop(Gm, Kd, fs_hz=fs_hz, delay_samples=delay_samples, name=name, first_resonance_hz=f1)
        require_stable(fig)
        loops[name] = fig
    return BaselineDesign(axis=axis, method=method, controller=K, controller_d=Kd, ki=float(ki),
                          target_phase_margin_deg=float(target_pm_deg), fs_hz=float(fs_hz), delay_samples=int(delay_samples),
                          loops=loops, notch_hz=float(f1) if method == "notch-pi" else float("nan"),
                          design_time_s=time.perf_counter() - t0)


#: The docstring both baselines share (filled with what each is).
_BASELINE_DOC = """Return the {what} baseline of one axis, tuned to ``target_pm_deg`` (see module docstring).

    Parameters
    ----------
    G : LTI
        SISO continuous design model u [V] -> v [V].
    axis : {{"x", "y"}}
    target_pm_deg : float
        Phase margin the integral gain is tuned to [deg].
    fs_hz : float
        Sample rate [Hz] (default 40e3).
    delay_samples : int
        Computation delay [samples].
    verify_models : dict, optional
        Further SISO plants {{name: LTI or DigitalPlant}} the loop must be stable on.

    Returns
    -------
    BaselineDesign

    Raises
    ------
    DesignError
        No integral gain meets the margins, or a verification loop is unstable.
    """


def pi_axis(G, *, axis="x", target_pm_deg=60.0, fs_hz=None, delay_samples=1, verify_models=None) -> BaselineDesign:
    """Return the integral-only (PI) baseline of one axis (``_BASELINE_DOC`` has the full text)."""
    return _baseline(G, axis, "pi", target_pm_deg, (40e3 if fs_hz is None else fs_hz), delay_samples, verify_models)


pi_axis.__doc__ = _BASELINE_DOC.format(what='integral-only (PI)')


def notch_pi_axis(G, *, axis="x", target_pm_deg=60.0, fs_hz=None, delay_samples=1, verify_models=None) -> BaselineDesign:
    """Return the notch + integral baseline of one axis (``_BASELINE_DOC`` has the full text)."""
    return _baseline(G, axis, "notch-pi", target_pm_deg, (40e3 if fs_hz is None else fs_hz), delay_samples, verify_models)


notch_pi_axis.__doc__ = _BASELINE_DOC.format(what='notch + integral')


@dataclass(frozen=True)
class MimoDesign:
    """The 2x2 H-infinity design: controller, gamma, achieved norm, synthesis figures."""

    controller: object            # continuous 2x2 (with exact integrators), u = K e
    controller_d: object          # discrete 2x2 at fs
    gamma: float
    gamma_opt: float
    achieved_norm: float
    design_model: object          # the 2x2 reduced model the design used
    synthesis: object
    verification: object
    fs_hz: float
    delay_samples: int
    design_time_s: float

    def record(self) -> dict:
        """Return the JSON-able design record."""
        return jsonable({"method": "hinf-mimo", "gamma": self.gamma, "gamma_opt": self.gamma_opt,
                          "achieved_norm": self.achieved_norm, "controller_order": int(self.controller_d.nstates),
                          "design_model_order": int(self.design_model.nstates),
                          "riccati": self.synthesis.riccati, "design_time_s": self.design_time_s})


def mimo_plant(G2, weights_x, weights_y, *, eps_rad_s=DEFAULT_EPS, delay_s=0.0, pade_order=2):
    """Return the 2x2 generalized plant (inputs r_x, r_y, n_x, n_y, u_x, u_y; outputs z1x, z1y, z2x, z2y, e_x, e_y)."""
    blocks = [ct.ss(G2, inputs=["ud_x", "ud_y"], outputs=["v_x", "v_y"])]
    for ax, W in (("x", weights_x), ("y", weights_y)):
        blocks += [
            ct.ss(ct.ss([[-eps_rad_s]], [[1.0]], [[1.0]], [[0.0]]), inputs=[f"u_{ax}"], outputs=[f"ui_{ax}"]),
            ct.ss(pade_ss(delay_s, pade_order), inputs=[f"ui_{ax}"], outputs=[f"ud_{ax}"]),
            ct.ss(W.w_p, inputs=[f"e_{ax}"], outputs=[f"z1{ax}"]),
            ct.ss(W.w_bp, inputs=[f"n_{ax}"], outputs=[f"d_{ax}"]),
            ct.ss([], [], [], [[W.w_u]], inputs=[f"u_{ax}"], outputs=[f"z2{ax}"]),
            ct.summing_junction(inputs=[f"r_{ax}", f"-v_{ax}", f"-d_{ax}"], output=f"e_{ax}"),
        ]
    ins = ["r_x", "r_y", "n_x", "n_y", "u_x", "u_y"]
    outs = ["z1x", "z1y", "z2x", "z2y", "e_x", "e_y"]
    sys = ct.interconnect(blocks, inplist=ins, outlist=outs, check_unused=False)
    return ct.ss(sys.A, sys.B, sys.C, sys.D, inputs=ins, outputs=outs)


def hinf_mimo(G2, weights_x, weights_y, *, order: int = 12, fs_hz=None, delay_samples=1, eps=None,
              gamma_tol=1e-3, backoff=1.005) -> MimoDesign:
    """Return the 2x2 H-infinity design on ``G2`` reduced to ``order`` states (see module docstring).

    Parameters
    ----------
    G2 : control.StateSpace
        Continuous 2x2 model u [V] -> v [V].
    weights_x, weights_y : Weights
        The weights of the two loops.
    order : int
        States of the balanced truncation of ``G2`` the design is made on.
    fs_hz : float
        Sample rate [Hz] (default 40e3).
    delay_samples : int
        Computation delay [samples].
    eps : float, optional
        Integrator shift [rad/s] (default: W_p's slowest pole).
    gamma_tol, backoff : float
        As in ``hinfsyn``.

    Returns
    -------
    MimoDesign

    Raises
    ------
    DesignError
        The synthesis or its verification failed.
    ValueError
        ``G2`` is not a continuous 2x2 model.
    """
    t0 = time.perf_counter()
    fs_hz = (40e3 if fs_hz is None else fs_hz)
    G2 = as_ss(G2)
    if (G2.noutputs, G2.ninputs) != (2, 2) or G2.dt:
        raise ArgumentError(f"hinf-mimo needs a continuous 2x2 model; got {G2.noutputs}x{G2.ninputs}, dt={G2.dt}")
    Gr = balanced_truncation(G2, min(order, G2.nstates)).model if G2.nstates > order else G2
    delay_s = delay_samples / fs_hz + 0.5 / fs_hz
    if eps is None:
        eps = default_eps(weights_x)
    P = mimo_plant(Gr, weights_x, weights_y, eps_rad_s=eps, delay_s=delay_s)
    syn = hinfsyn(P, 2, 2, gamma_tol=gamma_tol, backoff=backoff)
    Kh = syn.controller
    integ = ct.ss(np.zeros((2, 2)), np.eye(2), np.eye(2), np.zeros((2, 2)))
    K = ct.series(Kh, integ)
    Kd = discretize(K, fs_hz, prewarp_hz=None)
    ver = verify(P, Kh, syn.gamma, nmeas=2, ncon=2, gamma_lower=syn.gamma_infeasible)
    return MimoDesign(controller=K, controller_d=Kd, gamma=syn.gamma, gamma_opt=syn.gamma_opt,
                      achieved_norm=ver.achieved_norm, design_model=Gr, synthesis=syn, verification=ver,
                      fs_hz=float(fs_hz), delay_samples=int(delay_samples), design_time_s=time.perf_counter() - t0)


__all__ = ["BaselineDesign", "LoopFigures", "MimoDesign", "hinf_mimo", "mimo_plant", "notch_pi_axis", "pi_axis"]
