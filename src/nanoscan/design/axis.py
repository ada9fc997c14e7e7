"""Per-axis H-infinity design (the paper's Sec. 5): ``hinf_axis`` and its result ``HinfDesign``.

The loop delay of the digital implementation (``delay_samples`` of computation plus half a
sample of ZOH, at ``fs_hz``) is in the design model as a Pade approximant: designing without it
and discretizing afterwards leaves |S| at the X resonance at only -6 dB (issue #5).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import control as ct
import numpy as np

from nanoscan.design.discretize import discretize
from nanoscan.design.frequency import DigitalPlant, FrfEvaluator, frf
from nanoscan.design.plant import DEFAULT_W_DI, GeneralizedPlant, axis_plant, check_siso_model, default_eps
from nanoscan.design.slycot_free import as_ss
from nanoscan.design.synth import SynthesisResult, hinfsyn
from nanoscan.design.verification import Verification, controller_stability, siso_loop, verify
from nanoscan.design.weights import DEFAULT_WU, Weights, paper_weights
from nanoscan.errors import ArgumentError, DesignError
from nanoscan.formats import jsonable


@dataclass(frozen=True)
class HinfDesign:
    """One axis's H-infinity design: controllers, gamma, achieved norm, weights and every check's figures."""

    axis: str
    controller: object            # continuous K = I(s) K_h (exact 1/s), u = K e, e = r/sensor_gain - v [V]
    controller_d: object          # discrete controller at fs (Tustin pre-warped at the first resonance)
    k_hinf: object                # the synthesized K_h (continuous, without the integrator)
    gamma: float                  # level of the central controller (the guaranteed bound)
    gamma_opt: float              # smallest feasible gamma of the bisection
    achieved_norm: float          # ||F_l(P, K_h)||_inf, computed independently
    weights: Weights
    plant: GeneralizedPlant
    synthesis: SynthesisResult
    verification: Verification
    fs_hz: float
    delay_samples: int
    first_resonance_hz: float
    design_time_s: float
    extra: dict = field(default_factory=dict)
    design_model: object = None   # the SISO design model (continuous)

    @property
    def riccati(self) -> dict:
        """Condition figures of the final Riccati solutions."""
        return self.synthesis.riccati

    def record(self) -> dict:
        """Return the JSON-able design record (the controller file's ``meta.<axis>``)."""
        loops = {k: v.to_dict() for k, v in self.verification.loops.items()}
        main = self.verification.loops.get("design model, digital")
        rec = {
            "method": "hinf",
            "gamma": self.gamma,
            "gamma_opt": self.gamma_opt,
            "achieved_norm": self.achieved_norm,
            "achieved_norm_sweep": self.verification.achieved_norm_sweep,
            "norm_peak_hz": self.verification.peak_hz,
            "w_u": self.weights.w_u,
            "weights": self.weights.name,
            "weights_tf": self.weights.to_dict(),
            "integrator_route": self.plant.integrator,
            "eps_rad_s": self.plant.eps_rad_s,
            "w_di": self.plant.w_di,
            "design_delay_s": self.plant.delay_s,
            "pade_order": self.plant.pade_order,
            "delay_samples": self.delay_samples,
            "controller_order": int(self.controller_d.nstates),
            "discretization": self.extra.get("discretization", "tustin"),
            "first_resonance_hz": self.first_resonance_hz,
            "time_scale_rad_s": self.synthesis.time_scale_rad_s,
            "bisection_iterations": self.synthesis.iterations,
            "riccati": jsonable(self.synthesis.riccati),
            "preflight": jsonable(self.synthesis.preflight),
            "loops": loops,
            "design_time_s": self.design_time_s,
        }
        if main is not None:
            rec.update({"gain_margin_db": main.gain_margin_db, "phase_margin_deg": main.phase_margin_deg,
                        "delay_margin_s": main.delay_margin_s, "s_bandwidth_hz": main.s_bandwidth_hz,
                        "t_bandwidth_hz": main.t_bandwidth_hz, "s_peak_db": main.s_peak_db,
                        "t_peak_db": main.t_peak_db, "ks_peak_db": main.ks_peak_db})
        rec.update(jsonable(self.extra))
        return jsonable(rec)


#: Kept for callers of the old private name; the one converter is ``nanoscan.formats.jsonable``.
_jsonable = jsonable


def first_resonance_hz(G) -> float:
    """Return the frequency [Hz] of the most lightly damped pole pair of ``G`` (its first resonance).

    Parameters
    ----------
    G : LTI
        Continuous model.

    Returns
    -------
    float
        The lowest natural frequency [Hz] among the pole pairs with damping < 0.3 (of all pairs
        when none is that light); nan without a complex pole pair.
    """
    p = as_ss(G).poles()
    p = p[p.imag > 0]
    if p.size == 0:
        return float("nan")
    zeta = -p.real / np.abs(p)
    light = p[zeta < 0.3]
    if light.size == 0:
        light = p
    return float(np.min(np.abs(light)) / (2 * np.pi))


def _resolve_weights(weights, axis, wu):
    if isinstance(weights, str):
        if weights != "paper":
            raise ArgumentError(f"weights must be 'paper' or a Weights object for hinf_axis; got {weights!r}")
        w = paper_weights(axis, DEFAULT_WU if wu is None else wu)
    elif isinstance(weights, Weights):
        w = weights if wu is None else weights.with_wu(wu)
    else:
        raise ArgumentError(f"weights must be 'paper' or a Weights object; got {type(weights).__name__}")
    return w


def _check_axis_args(axis, delay_samples, fs_hz, wu, integrator_route):
    if axis not in ("x", "y"):
        raise ArgumentError(f"axis must be 'x' or 'y'; got {axis!r}")
    if not (isinstance(delay_samples, (int, np.integer)) and 0 <= delay_samples <= 16):
        raise ArgumentError(f"delay_samples must be an integer in [0, 16]; got {delay_samples!r}")
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise ArgumentError(f"fs_hz must be a sample rate > 0 Hz; got {fs_hz!r}")
    if wu is not None and (not np.isfinite(wu) or wu <= 0):
        raise ArgumentError(f"wu must be a finite constant > 0 (W_u = 0 leaves the control effort unpenalized and "
                         f"D12 rank deficient); got {wu!r}")
    if integrator_route not in ("shift", "disturbance"):
        raise ArgumentError(f"integrator_route must be 'shift' or 'disturbance'; got {integrator_route!r}")


#: The exact integrator 1/s of the implemented controller K = I(s) K_h.
def _integrator():
    return ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]])


def _implement(Kh, G, fs_hz, *, integrator=True, discretization="tustin", prewarp="f1"):
    """Return (K, Kd, f1, prewarp_hz): K = I(s) K_h and its discretization (Tustin pre-warped at f1,
    or with ``prewarp="modes"`` at the one of the lightly damped modes that keeps the loop closest, see
    ``_best_prewarp``)."""
    K = ct.series(Kh, _integrator()) if integrator else Kh
    f1 = first_resonance_hz(G)
    pre = f1 if np.isfinite(f1) and f1 < fs_hz / 2 else None
    if discretization == "tustin" and prewarp == "modes":
        pre, Kd = _best_prewarp(K, G, fs_hz, pre)
        return K, Kd, f1, pre
    Kd = discretize(K, fs_hz, method=discretization, prewarp_hz=pre if discretization == "tustin" else None)
    return K, Kd, f1, pre


#: Modes of the design model the Tustin map may be pre-warped at: damping below this, below 0.45 fs.
PREWARP_MAX_DAMPING = 0.05


def _best_prewarp(K, G, fs_hz, f1):
    """Return (prewarp_hz, Kd): the Tustin pre-warp, among f1 and the design model's lightly damped
    modes, whose discrete controller stays closest to the continuous loop.

    The map is exact at one frequency only; a notch on a second mode 1.3x away is moved by ~0.7 %
    (family seed 28 x, fs/14: 42 Hz against a half-power width of 12 Hz), which turned a design with
    |S| <= 1.4 dB into a digital loop with a 3 dB gain margin. The measure is the largest change of
    the loop relative to its return difference, max |G| |K_d - K| / |1 + G K| (the size of the
    perturbation against the distance to -1), on 4,000 points up to Nyquist.
    """
    p = as_ss(G).poles()
    p = p[(p.imag > 0) & (-p.real / np.abs(p) < PREWARP_MAX_DAMPING) & (np.abs(p) / (2 * np.pi) < 0.45 * fs_hz)]
    cands = [f1] + sorted({float(np.abs(x) / (2 * np.pi)) for x in p} - {f1})
    cands = [c for c in cands if c is not None and np.isfinite(c) and 0 < c < fs_hz / 2]
    if len(cands) <= 1:
        return f1, discretize(K, fs_hz, method="tustin", prewarp_hz=f1)
    f = np.geomspace(1.0, 0.499 * fs_hz, 4000)
    Gf, Kf = frf(G, f)[:, 0, 0], frf(K, f)[:, 0, 0]
    best = None
    for c in cands:
        Kd = discretize(K, fs_hz, method="tustin", prewarp_hz=c)
        err = float(np.max(np.abs(Gf) * np.abs(frf(Kd, f)[:, 0, 0] - Kf) / np.abs(1.0 + Gf * Kf)))
        if best is None or err < best[0]:
            best = (err, c, Kd)
    return best[1], best[2]


def _verify_axis(gp, syn, K, Kd, G, f1, fs_hz, delay_samples, verify_models, rtol):
    """Return the ``Verification`` of one axis: the norm check and the digital loops (design + ``verify_models``)."""
    loops = [dict(G=G, K=Kd, fs_hz=fs_hz, delay_samples=delay_samples, name="design model, digital", first_resonance_hz=f1)]
    for name, Gm in (verify_models or {}).items():
        if not isinstance(Gm, DigitalPlant):
            Gm = check_siso_model(Gm, f"verify_models[{name!r}]")
        loops.append(dict(G=Gm, K=Kd, fs_hz=fs_hz, delay_samples=delay_samples, name=name, first_resonance_hz=f1))
    fastest_hz = float(np.max(np.abs(K.poles())) / (2 * np.pi)) if K.nstates else 0.0
    try:
        return verify(gp.P, syn.controller, syn.gamma, nmeas=gp.nmeas, ncon=gp.ncon, gamma_lower=syn.gamma_infeasible,
                      rtol=rtol, loops=loops, at_floor=syn.at_floor)
    except DesignError as exc:
        if "closed-loop stability on" in str(exc) and fastest_hz > fs_hz / 2:
            raise DesignError(f"{exc}; the continuous design is stable, but its controller has poles up to "
                              f"{fastest_hz / 1e3:.3g} kHz, above Nyquist ({fs_hz / 2e3:g} kHz), which no discretization "
                              f"keeps: penalize high-frequency effort (larger W_u, or the integrator route)") from None
        raise


def hinf_axis(model, weights="paper", *, axis: str = "x", integrator: bool = True,
              integrator_route: str = "shift", wu: float | None = None, delay_samples: int = 1,
              fs_hz: float | None = None, gamma_tol: float = 1e-3, gamma_max: float = 1e6, backoff: float = 1.005,
              eps: float | None = None, w_di: float = DEFAULT_W_DI, pade_order: int = 2, zoh_in_design: bool = True,
              discretization: str = "tustin", verify_models: dict | None = None,
              rtol: float = 0.01, synthesis: SynthesisResult | None = None,
              prewarp: str = "f1") -> HinfDesign:
    # Over 60 lines only by its numpydoc docstring; the body is a short sequence of named steps.
    """Return the verified ``HinfDesign`` of one axis on the SISO design model ``model``.

    Parameters
    ----------
    model : LTI, SISO, continuous
        Design model u [V] -> v [V], e.g. Eq. (2) (``nanoscan.paper.gxx()``).
    weights : "paper" or Weights
        "paper": W_bp of the axis (Eq. 4/5) and W_p (Eq. 6); W_u from ``wu`` (default 1e-3).
    axis : {"x", "y"}
    integrator : bool
        Cascade an integrator with the plant (Fig. 9); the implemented controller has the exact 1/s.
    integrator_route : {"shift", "disturbance"}
        How the integrator enters the synthesis (see ``nanoscan.design.plant``).
    wu : float, optional
        Constant control-effort weight W_u (> 0, dimensionless); overrides the one in ``weights``.
    delay_samples : int
        Computation delay of the digital loop [samples], in [0, 16]; put into the design model with
        the ZOH half sample (``zoh_in_design``) as a Pade approximant of order ``pade_order``.
    fs_hz : float
        Sample rate of the digital loop [Hz] (default 40e3).
    gamma_tol, gamma_max, backoff : float
        Bisection tolerance (relative), the largest gamma tried, and the final gamma as a multiple
        of the optimum.
    eps : float, optional
        Integrator shift [rad/s] of the "shift" route; default W_p's slowest pole (``default_eps``).
    w_di : float
        Weight of the integrator-input disturbance of the "disturbance" route.
    discretization : {"tustin", "zoh"}
        Tustin is pre-warped at the first resonance of ``model`` (``prewarp="f1"``).
    prewarp : {"f1", "modes"}
        "modes" (``--weights auto``): pre-warp at whichever of f1 and the lightly damped modes of
        ``model`` keeps the digital loop closest to the continuous one (``_best_prewarp``).
    verify_models : dict, optional
        Further SISO models {name: LTI or DigitalPlant} (e.g. the high-order identified diagonal
        element, the stage's true linear model) the discrete loop must also be stable on.
    rtol : float
        Relative tolerance of the achieved-norm check.
    synthesis : SynthesisResult, optional
        A synthesis already run on exactly this generalized plant (``choose_wu`` keeps them);
        the verification is run all the same.

    Returns
    -------
    HinfDesign
        Continuous and discrete controllers, gamma, the independently computed norm, the loop figures.

    Raises
    ------
    DesignError
        A pre-flight check, the synthesis, or a verification check failed (message names it).
    ValueError
        Bad arguments (wrong model shape, improper weight, W_u <= 0, ...).
    """
    t0 = time.perf_counter()
    fs_hz = (40e3 if fs_hz is None else fs_hz)
    _check_axis_args(axis, delay_samples, fs_hz, wu, integrator_route)
    G = check_siso_model(model, "model")
    W = _resolve_weights(weights, axis, wu)
    route = integrator_route if integrator else "none"
    delay_s = delay_samples / fs_hz + (0.5 / fs_hz if zoh_in_design else 0.0)
    gp = axis_plant(G, W, integrator=route, eps_rad_s=default_eps(W) if eps is None else eps, delay_s=delay_s,
                    pade_order=pade_order, w_di=w_di)
    syn = synthesis if synthesis is not None else hinfsyn(gp.P, gp.nmeas, gp.ncon, gamma_tol=gamma_tol,
                                                          gamma_max=gamma_max, backoff=backoff)
    if prewarp not in ("f1", "modes"):
        raise ArgumentError(f"prewarp must be 'f1' or 'modes'; got {prewarp!r}")
    K, Kd, f1, pre = _implement(syn.controller, G, fs_hz, integrator=integrator, discretization=discretization,
                                prewarp=prewarp)
    ver = _verify_axis(gp, syn, K, Kd, G, f1, fs_hz, delay_samples, verify_models, rtol)
    return HinfDesign(axis=axis, controller=K, controller_d=Kd, k_hinf=syn.controller, gamma=syn.gamma,
                      gamma_opt=syn.gamma_opt, achieved_norm=ver.achieved_norm, weights=W, plant=gp, synthesis=syn,
                      verification=ver, fs_hz=float(fs_hz), delay_samples=int(delay_samples), first_resonance_hz=f1,
                      design_time_s=time.perf_counter() - t0, design_model=G,
                      extra={"discretization": discretization, "prewarp_hz": pre if discretization == "tustin" else None})


# --------------------------------------------------------------------------------------------
# The W_u rule
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class WuRule:
    """Limits of the W_u rule (``choose_wu``); SI units."""

    scan_rate_hz: float = 100.0          # the fastest scan of the paper (Sec. 6)
    scan_range_m: float = 10e-6          # 10 um x 10 um raster (Sec. 4/6)
    sensor_gain_m_per_v: float = 2.5e-6  # Sec. 3
    u_limit_v: float = 2.0               # drive headroom around the bias point [V] (yong2009: min(|u_lo|, u_hi))
    noise_v_per_rthz: float = 1.28e-5    # sensor noise at the ADC [V/sqrt(Hz)] (yong2009: 3.2e-11 m / 2.5e-6 m/V)
    noise_fraction: float = 0.05         # 6 sigma of the noise-driven drive <= this fraction of u_limit_v
    ks_max_db: float = 20.0              # |KS| peak bound: sensor noise amplified at most 10x into the drive
    min_gain_margin_db: float = 6.0      # robustness floors on every verification loop
    min_phase_margin_deg: float = 30.0
    max_s_peak_db: float = float("inf")  # |S| peak bound on every verification loop (--weights auto: 6 dB)
    stable_controller: bool = False      # the controller itself stable apart from its integrator (--weights auto)
    # Verification loops of a tolerance box's vertices (design_stage(verify_stages=)): each must be
    # stable with this SISO disk gain margin instead of the floors above, the box's own requirement
    # (robust.design.verify_box: 3 dB multiloop disk margin at every vertex), not the nominal targets.
    vertex_models: tuple = ()
    min_vertex_disk_margin_db: float = 3.0
    grid: tuple = tuple(10.0 ** np.arange(-4.5, -1.99, 0.25))    # candidate W_u, most aggressive first
    refine_steps: int = 2               # geometric bisections after the grid search (to 1/16 decade)


def triangle_drive_peak(ks_fn, rate_hz, amplitude_v, fs_hz):
    """Return the peak |u(t)| [V] of a triangle of ``amplitude_v`` (half peak-to-peak) at ``rate_hz`` through KS.

    Parameters
    ----------
    ks_fn : callable
        ``ks_fn(f_hz)`` returns the complex KS at frequencies ``f_hz`` [Hz].
    rate_hz : float
        Triangle rate [Hz].
    amplitude_v : float
        Half the peak-to-peak amplitude of the reference [V].
    fs_hz : float
        Sample rate [Hz]: odd harmonics are summed up to Nyquist,
        tri(t) = 8A/pi^2 sum_k (-1)^((k-1)/2) sin(k w t)/k^2.

    Returns
    -------
    float
        The peak drive [V].
    """
    k = np.arange(1, int(fs_hz / 2 / rate_hz) + 1, 2)
    c = 8 * amplitude_v / np.pi**2 * (-1.0) ** ((k - 1) // 2) / k**2
    H = ks_fn(k * rate_hz)
    t = np.linspace(0, 1 / rate_hz, 801)
    u = np.imag(np.exp(1j * 2 * np.pi * rate_hz * np.outer(t, k)) @ (c * H))
    return float(np.max(np.abs(u)))


def _drive_figures(Gp: DigitalPlant, Kd, fs_hz, rule: "WuRule"):
    """Return the drive figures of the W_u rule: triangle drive peak, |KS| peak, noise-driven drive."""
    Ke = FrfEvaluator(Kd)

    def ks_fn(f):
        g = Gp.eval(f)[:, 0, 0]
        k = Ke(f)[:, 0, 0]
        return k / (1.0 + g * k)

    f = Gp.f
    Kf = Ke(f)[:, 0, 0]
    ks = np.abs(Kf / (1.0 + Gp.Gf[:, 0, 0] * Kf))
    amp = rule.scan_range_m / rule.sensor_gain_m_per_v / 2
    return {"drive_peak_v": triangle_drive_peak(ks_fn, rule.scan_rate_hz, amp, fs_hz), "drive_limit_v": rule.u_limit_v,
            "ks_peak_db": float(20 * np.log10(ks.max())),
            "noise_drive_rms_v": float(rule.noise_v_per_rthz * np.sqrt(np.trapezoid(ks**2, f)))}


def _rule_figures(G, Kd, fs_hz, delay_samples, rule: WuRule, extra_models):
    """Return (passes, figures) of the W_u rule for the digital controller Kd (``G`` a ``DigitalPlant``)."""
    figs = {}
    ok = True
    for name, Gm in [("design model", G)] + list(extra_models.items()):
        lf = siso_loop(Gm, Kd, fs_hz=fs_hz, delay_samples=delay_samples, name=name)
        figs[name] = {"stable": lf.stable, "gain_margin_db": lf.gain_margin_db, "phase_margin_deg": lf.phase_margin_deg,
                      "s_bandwidth_hz": lf.s_bandwidth_hz}
        if name in rule.vertex_models:
            figs[name]["disk_margin_db"] = lf.disk_margin_db
            ok &= lf.stable and lf.disk_margin_db >= rule.min_vertex_disk_margin_db
            continue
        ok &= lf.stable and lf.gain_margin_db >= rule.min_gain_margin_db and lf.phase_margin_deg >= rule.min_phase_margin_deg
        if np.isfinite(rule.max_s_peak_db):
            figs[name]["s_peak_db"] = lf.s_peak_db
            ok &= lf.s_peak_db <= rule.max_s_peak_db
    if rule.stable_controller:
        cs = controller_stability(Kd)
        figs.update(cs)
        ok &= cs["controller_stable"]
    figs.update(_drive_figures(G, Kd, fs_hz, rule))
    ok &= figs["drive_peak_v"] <= rule.u_limit_v and 6 * figs["noise_drive_rms_v"] <= rule.noise_fraction * rule.u_limit_v \
        and figs["ks_peak_db"] <= rule.ks_max_db
    return bool(ok), figs


class _WuCandidates:
    """The candidates of one W_u search: each synthesized, implemented and checked once (``table``)."""

    def __init__(self, G, weights, axis, rule, extra_models, fs_hz, delay_samples, cache, design_kw):
        # Discretize every verification plant once; each candidate only adds its controller.
        self.G, self.weights, self.axis, self.rule, self.fs_hz = G, weights, axis, rule, fs_hz
        self.delay_samples, self.cache, self.kw = delay_samples, cache, design_kw
        self.Gp = DigitalPlant(G, fs_hz, delay_samples)
        self.extra = {k: v if isinstance(v, DigitalPlant) else DigitalPlant(check_siso_model(v, k), fs_hz, delay_samples)
                      for k, v in (extra_models or {}).items()}
        self.grid = list(rule.grid)
        self.table = {}

    def _hint(self, wu):
        # gamma grows with W_u: the candidates already done bracket this one.
        below = [v["gamma"] for k, v in self.table.items() if k < wu and "gamma" in v]
        above = [v["gamma"] for k, v in self.table.items() if k > wu and "gamma" in v]
        return (max(below) / 1.006, min(above)) if below and above else None

    def _check(self, wu):
        kw = self.kw
        W = _resolve_weights(self.weights, self.axis, wu)
        gp = axis_plant(self.G, W, integrator=kw.get("integrator_route", "shift"), eps_rad_s=kw.get("eps") or default_eps(W),
                        delay_s=self.delay_samples / self.fs_hz + 0.5 / self.fs_hz, pade_order=kw.get("pade_order", 2),
                        w_di=kw.get("w_di", DEFAULT_W_DI))
        # Same synthesis settings as hinf_axis, so the pick is exactly the controller the rule checked.
        syn = hinfsyn(gp.P, 1, 1, gamma_tol=kw.get("gamma_tol", 1e-3), backoff=kw.get("backoff", 1.005),
                      gamma_hint=self._hint(wu))
        _, Kd, _, _ = _implement(syn.controller, self.G, self.fs_hz, prewarp=kw.get("prewarp", "f1"))
        ok, figs = _rule_figures(self.Gp, Kd, self.fs_hz, self.delay_samples, self.rule, self.extra)
        figs["gamma"] = syn.gamma
        if self.cache is not None:
            self.cache[wu] = syn
        return ok, figs

    def passes(self, i):
        """Return whether candidate ``grid[i]`` passes the rule (computed once)."""
        wu = self.grid[i]
        if wu not in self.table:
            try:
                ok, figs = self._check(wu)
            except DesignError as exc:
                ok, figs = False, {"error": str(exc)}
            figs["passes"] = ok
            self.table[wu] = figs
        return self.table[wu]["passes"]


def choose_wu(model, weights="paper", *, axis="x", rule: WuRule | None = None, extra_models: dict | None = None,
              fs_hz: float | None = None, delay_samples: int = 1, cache: dict | None = None,
              **design_kw):
    # Over 60 lines only by its numpydoc docstring; the body is a short sequence of named steps.
    """Return ``(w_u, table)``: the W_u of the documented rule and the figures of every candidate tried.

    The rule (issue #5; the paper does not print W_u): the smallest constant W_u -- i.e. the largest
    |KS| -- for which, on the digital loop with the computation delay,

    1. the drive of a full-range (``scan_range_m``) triangle at ``scan_rate_hz`` through KS stays
       within ``u_limit_v`` of the bias point,
    2. sensor noise is amplified boundedly: |KS| peak <= ``ks_max_db`` and 6 sigma of the
       noise-driven drive <= ``noise_fraction`` x ``u_limit_v``,
    3. every verification loop (design model and ``extra_models``) is stable with gain margin
       >= 6 dB and phase margin >= 30 deg.

    Candidates are ``rule.grid`` (quarter decades from 10^-4.5 to 10^-2); the search bisects the
    grid assuming the criteria hold above some W_u (they do on Eq. 2/3), then refines between the
    last failing and the first passing value by ``rule.refine_steps`` geometric bisections.

    Parameters
    ----------
    model : LTI
        SISO continuous design model u [V] -> v [V].
    weights : "paper" or Weights
        The weights whose W_u is chosen.
    axis : {"x", "y"}
    rule : WuRule, optional
        The limits (default ``WuRule()``, the paper's stage).
    extra_models : dict, optional
        Further verification plants {name: LTI or DigitalPlant}.
    fs_hz : float
        Sample rate [Hz] (default 40e3).
    delay_samples : int
        Computation delay [samples].
    cache : dict, optional
        Receives {W_u: SynthesisResult} of every candidate (for ``hinf_axis``).
    **design_kw
        ``integrator_route``, ``eps``, ``pade_order``, ``w_di``, ``gamma_tol``, ``backoff``, ``prewarp`` as
        in ``hinf_axis``.

    Returns
    -------
    (float, dict)
        The chosen W_u and {W_u: figures} of every candidate.

    Raises
    ------
    DesignError
        Even the most conservative candidate fails the rule.
    """
    rule = rule or WuRule()
    c = _WuCandidates(check_siso_model(model), weights, axis, rule, extra_models, (40e3 if fs_hz is None else fs_hz),
                      delay_samples, cache, design_kw)
    # Smallest passing index by bisection over [-1, n-1] (index n-1, the most conservative, is
    # assumed to pass and checked at the end if nothing else did).
    lo, hi = -1, len(c.grid) - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if c.passes(mid):
            hi = mid
        else:
            lo = mid
    if not c.passes(hi):
        raise DesignError(f"W_u rule: even the most conservative W_u = {c.grid[hi]:g} fails the rule "
                          f"({_why(c.table[c.grid[hi]], rule)}); check the design model and the limits")
    if lo < 0:
        return c.grid[hi], c.table
    # Refine between the last failing and the first passing candidate (geometric midpoints).
    w_fail, w_pass = c.grid[lo], c.grid[hi]
    for _ in range(rule.refine_steps):
        mid = float(np.sqrt(w_fail * w_pass))
        c.grid.append(mid)
        if c.passes(len(c.grid) - 1):
            w_pass = mid
        else:
            w_fail = mid
    return w_pass, c.table


def _why(figs, rule):
    if "error" in figs:
        return figs["error"]
    bits = []
    if figs.get("drive_peak_v", 0) > rule.u_limit_v:
        bits.append(f"drive peak {figs['drive_peak_v']:.3g} V > {rule.u_limit_v:g} V")
    for k, v in figs.items():
        if isinstance(v, dict) and "gain_margin_db" in v:
            if not v["stable"]:
                bits.append(f"{k} unstable")
            elif k in rule.vertex_models:
                if v["disk_margin_db"] < rule.min_vertex_disk_margin_db:
                    bits.append(f"{k} disk margin {v['disk_margin_db']:.1f} dB")
            elif v["gain_margin_db"] < rule.min_gain_margin_db or v["phase_margin_deg"] < rule.min_phase_margin_deg:
                bits.append(f"{k} margins {v['gain_margin_db']:.1f} dB / {v['phase_margin_deg']:.0f} deg")
            elif v.get("s_peak_db", -np.inf) > rule.max_s_peak_db:
                bits.append(f"{k} |S| peak {v['s_peak_db']:.1f} dB")
    if figs.get("controller_stable") is False:
        bits.append(f"controller unstable (|z| = {figs['controller_max_pole_abs']:.4f})")
    return "; ".join(bits) or "noise bound"


def rule_from_stage(stage, axis: str) -> WuRule:
    """Return the ``WuRule`` with the limits of ``stage`` (drive headroom, sensor gain and noise).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    axis : {"x", "y"}

    Returns
    -------
    WuRule
        The paper's scan (100 Hz, 10 um) with the stage's drive limit [V], sensor gain [m/V] and
        sensor noise [V/sqrt(Hz)].
    """
    ax = stage.axes[axis]
    lo, hi = ax.amplifier.u_limits()
    lim = min(abs(lo), abs(hi), stage.converters.range_v)
    g = ax.sensor.gain_m_per_v
    return WuRule(sensor_gain_m_per_v=g, u_limit_v=lim, noise_v_per_rthz=ax.sensor.noise_m_per_rthz / g)
