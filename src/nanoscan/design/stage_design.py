"""Design both axes of a stage or an identified model: ``design_stage`` -> ``DesignResult``.

Inputs: a ``Stage`` (or preset name / TOML path), or a ``nanoscan.lti/1`` MODEL.json holding the
2x2 identified model with ``meta.design_models = {"x": lti, "y": lti}`` (per-axis 2nd-order,
continuous). Each axis is designed on its design model and verified -- with ZOH and the
computation delay of the digital loop -- on the design model, on the 2x2 high-order model, and
on the stage's true linear model when a stage is given, each axis alone and as the 2x2 loop.
The cross-coupling figure is the closed-loop off-diagonal FRF from (r_x, r_y) to (v_x, v_y)
against the open-loop one normalized to unit DC gain (G_ab / G_bb(0)), at the open-loop
coupling peak near the first resonance (Fig. 14).
"""
from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import control as ct
import numpy as np
import scipy.linalg as sla
from scipy.signal import find_peaks

from nanoscan import paper
from nanoscan.formats import lti_json as lti
from nanoscan.formats.controller_json import Controller
from nanoscan.design.auto import PREWARP, MarginTargets, search_bandwidth
from nanoscan.design.axis import WuRule, choose_wu, first_resonance_hz, hinf_axis, rule_from_stage
from nanoscan.design.baselines import hinf_mimo, notch_pi_axis, pi_axis
from nanoscan.design.frequency import DigitalPlant, digital_plant, grid_hz, loop_frf
from nanoscan.design.frequency import frf as frf_eval
from nanoscan.design.slycot_free import as_ss
from nanoscan.design.reduce import balanced_truncation
from nanoscan.design.verification import _first_crossing, controller_stability, margins, require_stable, siso_loop
from nanoscan.design.weights import DEFAULT_WU, Weights, auto_bandpass, paper_weights, paper_weights_hint
from nanoscan.errors import ArgumentError, DesignError
from nanoscan.formats import AXES, jsonable
from nanoscan.formats.meta import meta_value
from nanoscan.ident import read_frf_csv, reduce_to_design
from nanoscan.stage import Stage
from nanoscan.stage import load as load_stage

METHODS = ("hinf", "pi", "notch-pi", "hinf-mimo")


@dataclass(frozen=True)
class DesignResult:
    """Result of ``design_stage``: the controller file's content and every figure behind it.

    Attributes
    ----------
    controller : nanoscan.formats.Controller
        The controller to deploy: discrete at ``fs_hz`` (``dt = 1 / fs_hz`` [s]), per axis
        e [V] -> u [V] (or one 2x2 for ``hinf-mimo``); what ``nanoscan design`` writes.
        ``controller.to_control()`` gives it as a python-control ``StateSpace``.
    method : str
        "hinf", "pi", "notch-pi" or "hinf-mimo".
    axes : dict
        {"x": record, "y": record}: gamma, achieved_norm (dimensionless), w_u, margins
        (``gain_margin_db`` [dB], ``phase_margin_deg`` [deg], ``delay_margin_s`` [s]),
        bandwidths (``s_bandwidth_hz``, ``t_bandwidth_hz`` [Hz]), ...; as ``controller.meta``.
    designs : dict
        {"x": HinfDesign | BaselineDesign, "y": ...} ({"xy": MimoDesign} for hinf-mimo): the
        design-side objects. Their ``controller`` is the **continuous-time** python-control
        ``StateSpace`` of the synthesis (time in s, before discretization); ``controller_d`` is
        the discrete one that ``controller`` above holds. Use ``controller`` to deploy.
    design_models : dict
        {"x": SISO continuous ``control.StateSpace``, "y": ...}, u [V] -> v [V].
    model : control.StateSpace or None
        The 2x2 continuous high-order model, u [V] -> v [V].
    stage : nanoscan.stage.Stage or None
        The true stage the design was verified on.
    weights : dict
        {"x": Weights, "y": Weights}.
    coupling : dict
        {"xy": {...}, "yx": {...}}: closed vs open-loop coupling at the first resonance
        (``freq_hz`` [Hz], ``open_db``, ``closed_db``, ``reduction_db`` [dB]).
    mimo_loops : dict
        {"high-order model": {...}, "true stage": {...}}: the 2x2 loop's stability and
        loop-at-a-time margins.
    fs_hz : float
        Sample rate [Hz] of the controller.
    delay_samples : int
        Computation delay [samples] the design was verified with.
    design_time_s : float
        Wall time of the design [s].
    wu_rule : dict
        The W_u rule's table per axis.
    warnings : list of str
        One line each; the CLI prints them as "warning: ...".
    """

    controller: object            # nanoscan.formats.Controller (discrete at fs_hz)
    method: str
    axes: dict                    # {"x": record, "y": record}: gamma, achieved_norm, margins, bandwidths, ...
    designs: dict                 # {"x": HinfDesign | BaselineDesign, "y": ...}; {"xy": MimoDesign} for hinf-mimo
    design_models: dict           # {"x": SISO ct.StateSpace, "y": ...}
    model: object                 # 2x2 high-order model (ct.StateSpace) or None
    stage: object                 # nanoscan.stage.Stage or None
    weights: dict                 # {"x": Weights, "y": Weights}
    coupling: dict                # {"xy": {...}, "yx": {...}} closed vs open loop at the first resonance
    mimo_loops: dict              # {"high-order model": {...}, "true stage": {...}} 2x2 loop figures
    fs_hz: float
    delay_samples: int
    design_time_s: float
    wu_rule: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)     # one line each; the CLI prints them as "warning: ..."

    @property
    def summary_lines(self) -> list:
        """The lines the CLI prints (gamma, norm, bandwidths, margins, coupling in dB), a list of str.

        It was a method: ``summary_lines()`` still works for a while (with a DeprecationWarning).
        """
        out = [f"method {self.method}, fs {self.fs_hz / 1e3:g} kHz, computation delay {self.delay_samples} sample(s), "
               f"design time {self.design_time_s:.2f} s"]
        for ax in AXES:
            r = self.axes[ax]
            g = r.get("gamma")
            head = (f"  {ax}: gamma {g:.4g}, achieved norm {r['achieved_norm']:.4g}" if g is not None
                    else f"  {ax}: {r.get('method')} (k_i {r.get('ki', float('nan')):.4g} /s)")
            if r.get("w_u") is not None:
                head += f", W_u {r['w_u']:.3g}"
            if r.get("controller_max_pole_abs") is not None:
                head += (f"; controller {'stable' if r['controller_stable'] else 'UNSTABLE'} (largest pole |z| = "
                         f"{r['controller_max_pole_abs']:.4f} apart from the integrator)")
            out.append(head)
            out.append(f"     |S| crosses -3 dB at {_f(r.get('s_bandwidth_hz'))} Hz, |T| falls to -3 dB at "
                       f"{_f(r.get('t_bandwidth_hz'))} Hz; gain margin {_f(r.get('gain_margin_db'), 1)} dB, "
                       f"phase margin {_f(r.get('phase_margin_deg'), 1)} deg, delay margin "
                       f"{_f(1e6 * r['delay_margin_s'] if r.get('delay_margin_s') else None)} us")
        for key, c in self.coupling.items():
            out.append(f"  coupling {key[0]}<-{key[1]} at {c['freq_hz']:.0f} Hz ({c['plant']}): open loop "
                       f"{c['open_db']:.1f} dB, closed loop {c['closed_db']:.1f} dB, reduction {c['reduction_db']:.1f} dB "
                       f"(relative to the direct channel: {c['relative_open_db']:.1f} -> {c['relative_closed_db']:.1f} dB)")
        for name, m in self.mimo_loops.items():
            out.append(f"  2x2 loop on {name}: {'stable' if m['stable'] else 'UNSTABLE'} "
                       f"(pole margin {m['pole_margin']:.2e})")
        return _Lines(out)


class _Lines(list):
    """The list of ``DesignResult.summary_lines``; calling it (the old method) returns it, with a warning."""

    def __call__(self) -> list:
        warnings.warn("DesignResult.summary_lines is a property now: drop the ()", DeprecationWarning, stacklevel=2)
        return list(self)


def _f(v, nd=0):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a"
    return f"{v:.{nd}f}"


def siso_of(G2, a: int, b: int):
    """Return the SISO channel u_b -> v_a of a 2x2 ``StateSpace`` (``a``, ``b`` in 0, 1)."""
    return ct.ss(G2.A, np.asarray(G2.B)[:, [b]], np.asarray(G2.C)[[a], :], np.asarray(G2.D)[[a]][:, [b]], G2.dt)


def _load_inputs(src, stage):
    """Return (model_2x2 or None, design_models or None, stage or None, meta)."""
    model, dms, meta = None, None, {}
    if isinstance(src, Stage):
        stage = src
    elif isinstance(src, ct.StateSpace):
        model = src
        meta = dict(getattr(src, "nanoscan_meta", {}))
    elif isinstance(src, (str, Path)):
        p = Path(src)
        if p.suffix.lower() == ".json" or (p.exists() and p.read_text(encoding="utf-8")[:200].lstrip().startswith("{")):
            model = lti.load(p)
            meta = dict(getattr(model, "nanoscan_meta", {}))
        else:
            stage = load_stage(src) if stage is None else stage
    else:
        raise ArgumentError(f"design input must be a Stage, a StateSpace, a preset name, a stage TOML or a model JSON; "
                         f"got {type(src).__name__}")
    if model is not None:
        if (model.noutputs, model.ninputs) != (2, 2):
            raise ArgumentError(f"the model must be the 2x2 u -> v model (2 inputs, 2 outputs); got "
                             f"{model.noutputs} outputs x {model.ninputs} inputs")
        if model.dt:
            raise ArgumentError("the 2x2 model must be continuous time (dt = null)")
        raw = meta.get("design_models")
        if raw is not None:
            if not isinstance(raw, dict) or set(raw) < {"x", "y"}:
                raise ArgumentError("meta.design_models must be an object with keys 'x' and 'y' (nanoscan.lti/1 each)")
            dms = {ax: lti.from_dict(raw[ax], where=f"meta.design_models.{ax}") for ax in AXES}
        if stage is None and isinstance(meta.get("stage"), str):
            try:
                stage = load_stage(meta["stage"])
            except (FileNotFoundError, ValueError):
                stage = None
    return model, dms, stage, meta


#: Relative H-infinity error bound of the minimal realization of each diagonal channel before the
#: modal reduction (a minimal SISO realization has one residue per pole; 1e-10 drops only the
#: states the channel cannot see).
MINIMAL_RTOL = 1e-10


def _reduce(G2):
    """Return the per-axis design models of the 2x2 model ``G2`` (``ident.reduce_to_design``).

    Each diagonal channel G_aa is first brought to a minimal realization (balanced truncation to
    a relative error bound of ``MINIMAL_RTOL``, scipy only). The x and y mechanics of a stage
    share pole values, so in the 2x2 realization a pole is repeated and its two eigenvectors,
    hence the residue the modal reduction keeps, depend on the realization (python-control gives
    another one when slycot is installed: gamma_x 1.857 instead of 1.909 on yong2009). In the
    minimal SISO realization each pole has one residue, the sum over the repeated pair.
    """
    parts = [balanced_truncation(siso_of(G2, i, i), rtol=MINIMAL_RTOL).model for i in range(2)]
    A = sla.block_diag(*[np.asarray(p.A) for p in parts])
    B = sla.block_diag(*[np.asarray(p.B) for p in parts])
    C = sla.block_diag(*[np.asarray(p.C) for p in parts])
    D = np.diag([float(np.asarray(p.D)[0, 0]) for p in parts])
    return reduce_to_design(ct.ss(A, B, C, D))


def mimo_figures(G2, K2d, fs_hz, delay_samples, f_hz):
    """Return (figures, T, Gf): stability of the digital 2x2 loop and its closed-loop FRF r -> v at ``f_hz``.

    figures: ``stable``, ``pole_margin`` (1 - max|z|) and loop-at-a-time margins at the plant
    inputs (break u_i with the other loop closed: l_i = 1 / [(I + K G)^-1]_ii - 1).
    """
    Gd = digital_plant(G2, fs_hz, delay_samples)
    cl = ct.feedback(ct.series(K2d, Gd), np.eye(2), sign=-1)
    pm = 1.0 - float(np.max(np.abs(cl.poles())))
    Gf, Kf = loop_frf(G2, K2d, f_hz, fs_hz=fs_hz, delay_samples=delay_samples)
    L = Gf @ Kf
    T = np.linalg.solve(np.eye(2)[None] + L, L)
    Si = np.linalg.inv(np.eye(2)[None] + Kf @ Gf)
    lat = {}
    for i, ax in enumerate(AXES):
        gm, _, pmg, wc, dm = margins(1.0 / Si[:, i, i] - 1.0, f_hz)
        lat[ax] = {"gain_margin_db": gm, "phase_margin_deg": pmg, "crossover_hz": wc, "delay_margin_s": dm}
    return {"stable": bool(pm > 0), "pole_margin": pm, "loop_at_a_time": lat}, T, Gf


def _diag_controller(Kx, Ky):
    return ct.append(as_ss(Kx), as_ss(Ky))


def coupling_figures(T, Gf, f, f1_by_input):
    """Return {"xy": ..., "yx": ...}: closed vs open-loop off-diagonal magnitudes at the coupling peak."""
    out = {}
    dc = np.abs(Gf[0].diagonal())           # the grid starts at a low frequency: DC gain of each input
    for a, b, key in ((0, 1, "xy"), (1, 0, "yx")):
        f1 = f1_by_input[b]
        band = (f >= 0.8 * f1) & (f <= 1.25 * f1)
        if not np.any(band):
            continue
        open_n = np.abs(Gf[:, a, b]) / dc[b]
        idx = np.flatnonzero(band)
        k = idx[np.argmax(open_n[idx])]
        od = 20 * np.log10(open_n[k])
        cd = 20 * np.log10(np.abs(T[k, a, b]))
        # Relative to the direct channel at the same frequency: does the loop decouple, or merely
        # not pass the reference at 2.7 kHz? (|T_ab / T_bb| against |G_ab / G_bb|.)
        rel_o = 20 * np.log10(np.abs(Gf[k, a, b] / Gf[k, b, b]))
        rel_c = 20 * np.log10(np.abs(T[k, a, b] / T[k, b, b]))
        out[key] = {"freq_hz": float(f[k]), "open_db": float(od), "closed_db": float(cd),
                    "reduction_db": float(od - cd), "relative_open_db": float(rel_o),
                    "relative_closed_db": float(rel_c),
                    "closed_worst_in_band_db": float(20 * np.log10(np.max(np.abs(T[idx, a, b]))))}
    return out


@dataclass
class _Setup:
    """What every step of ``design_stage`` shares: the models, the loop's rate and delay, the grid."""

    model: object                 # 2x2 high-order model (continuous)
    dms: dict                     # {"x": SISO design model, "y": ...}
    stage: object                 # Stage or None
    true2: object                 # the stage's true 2x2 linear model or None
    meta: dict
    fs_hz: float
    delay_samples: int
    f: np.ndarray                 # analysis grid [Hz]
    verify_models: dict = field(default_factory=dict)    # {axis: {name: DigitalPlant}}
    vertex_names: tuple = ()                             # the verify_stages among them (WuRule.vertex_models)
    vertex_disk_margin_db: float = 3.0                   # and the disk gain margin they must keep
    defaults: list = field(default_factory=list)         # one line per default used for a missing/null meta value

    def plants2(self):
        """Return [(name, 2x2 plant)] of the verification plants (the high-order model unless it is the stage)."""
        return [(n, G2) for n, G2 in (("high-order model", self.model if self.model is not self.true2 else None),
                                      ("true stage", self.true2)) if G2 is not None]


def _check_args(method, discretization, weights, wu):
    if method not in METHODS:
        raise ArgumentError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
    if discretization not in ("tustin", "zoh"):
        raise ArgumentError(f"discretization must be 'tustin' or 'zoh'; got {discretization!r}")
    if weights not in ("paper", "auto"):
        raise ArgumentError(f"weights must be 'paper' or 'auto'; got {weights!r}")
    if wu is not None and (isinstance(wu, bool) or not np.isfinite(wu) or wu <= 0):
        raise ArgumentError(f"wu must be a finite constant > 0 (W_u = 0 leaves the control effort unpenalized); got {wu!r}")


def _read_frf(frf):
    if frf is not None and not hasattr(frf, "G"):
        frf = read_frf_csv(frf)
    if frf is not None and np.asarray(frf.G).shape[1:] != (2, 2):
        raise ArgumentError(f"frf must be a 2x2 FRF; got shape {np.asarray(frf.G).shape}")
    return frf


#: ``--weights auto`` designs on the high-order model itself, each diagonal channel reduced by balanced
#: truncation to this relative H-infinity error bound (its higher modes and the sensor lag stay in).
AUTO_MODEL_RTOL = 1e-3


def _auto_design_models(G2):
    """Return {axis: SISO design model}: the balanced truncation of each diagonal channel of ``G2``."""
    return {ax: balanced_truncation(siso_of(G2, i, i), rtol=AUTO_MODEL_RTOL).model for i, ax in enumerate(AXES)}


def _setup(src, stage, fs_hz, delay_samples, weights="paper", verify_stages=None,
           verify_stage_disk_margin_db=3.0) -> _Setup:
    """Return the ``_Setup`` of a design: inputs loaded, design models checked, verification plants prepared
    (``verify_stages``: ``{name: Stage}`` verified besides the model and the stage)."""
    model, dms, stage, meta = _load_inputs(src, stage)
    true2 = stage.linear() if stage is not None else None
    if model is None:
        model = true2
    if weights == "auto":
        dms = _auto_design_models(model)
    elif dms is None:
        dms = _reduce(model)
    for ax in AXES:
        G = as_ss(dms[ax])
        if (G.noutputs, G.ninputs) != (1, 1) or G.dt:
            raise ArgumentError(f"design model {ax!r} must be continuous SISO; got {G.noutputs}x{G.ninputs}, dt={G.dt}")
        dms[ax] = G
    where = f"model {src}" if isinstance(src, (str, Path)) else "model"
    defaults = []
    if fs_hz is None:
        fs_hz = stage.fs_hz if stage is not None else float(meta_value(
            meta, "fs_hz", paper.SAMPLE_RATE_HZ, where=where, why="the paper's loop rate, Sec. 3", kind="sample_rate",
            record=defaults, stacklevel=4))
    if delay_samples is None:
        delay_samples = (int(stage.converters.computation_delay_samples) if stage is not None
                         else int(meta_value(meta, "computation_delay_samples", 1, where=where,
                                              why="one sample of compute latency", kind="integer>=0",
                                              record=defaults, stacklevel=4)))
    su = _Setup(model=model, dms=dms, stage=stage, true2=true2, meta=meta, fs_hz=fs_hz, delay_samples=delay_samples,
                f=grid_hz(fs_hz), defaults=defaults)
    # Every verification plant discretized (ZOH + delay) and its FRF computed once, reused by the
    # W_u rule, the designs and the baselines; each on the log grid refined across its own lightly
    # damped modes (``mode_refined_grid``).
    for i, ax in enumerate(AXES):
        su.verify_models[ax] = {name: DigitalPlant(siso_of(G2, i, i), fs_hz, delay_samples) for name, G2 in su.plants2()}
        seen = []                    # a stage whose channel equals one already kept adds nothing (e.g. box
        probe = np.geomspace(1.0, fs_hz / 2, 16)                # vertices that differ in the other axis's gain)
        for name, other in (verify_stages or {}).items():
            G = siso_of(other.linear(), i, i)
            key = np.asarray(frf_eval(G, probe))
            if any(np.allclose(key, k, rtol=1e-9, atol=0.0) for k in seen):      # equal up to rounding
                continue
            seen.append(key)
            su.verify_models[ax][name] = DigitalPlant(G, fs_hz, delay_samples)
    if verify_stage_disk_margin_db is not None:
        su.vertex_names, su.vertex_disk_margin_db = tuple(verify_stages or ()), float(verify_stage_disk_margin_db)
    return su


def _coupling_frf(su: _Setup, frf_data):
    """Return (freq_hz, H): the measured 2x2 FRF when given, else the 2x2 model's on the analysis grid."""
    if frf_data is not None:
        return np.asarray(frf_data.freq_hz, dtype=float), np.asarray(frf_data.G)
    return su.f, frf_eval(su.model, su.f)


def _bandpass(fa, coup, f1_hz, fmax_hz):
    """Return the band-pass weight on the coupling peaks (Fig. 12); on a stage without a coupling peak, a
    band-pass of the same shape at the first resonance touching the coupling magnitude there."""
    try:
        return auto_bandpass(fa, coup, fmax_hz=fmax_hz)
    except ValueError:
        k = int(np.argmin(np.abs(fa - f1_hz)))
        mag = max(float(np.abs(coup[k])), 1e-9)
        flat = np.full(fa.size, mag * 1e-3)
        flat[k] = mag
        return auto_bandpass(fa, flat, fmax_hz=fmax_hz, zeta=0.05)


def _weights(su: _Setup, weights, wu, frf_data):
    """Return ({axis: Weights}, warnings): the paper's, or the band-pass placed on the coupling peaks ("auto").

    W_u is a placeholder (the rule chooses it); under "auto" W_p too (``search_bandwidth`` chooses it).
    """
    w0 = wu if wu is not None else DEFAULT_WU
    fa, H = _coupling_frf(su, frf_data)
    if weights == "paper":
        W = {ax: paper_weights(ax, w0) for ax in AXES}
        note = _misplaced_paper_weights(fa, H, W, [first_resonance_hz(su.dms[ax]) for ax in AXES])
        if note:
            # before the design, whether it then succeeds or fails (issue 26 item 3)
            warnings.warn(note, PaperWeightsWarning, stacklevel=3)
        return W, [note] if note else []
    W = {}
    for i, ax in enumerate(AXES):
        # Fig. 12: W_bp of the x loop sits on the coupling G_xy into x from the y input.
        other = 1 - i
        coup = H[:, i, other] / abs(H[0, other, other])
        W[ax] = Weights(w_p=paper.w_p(), w_bp=_bandpass(fa, coup, first_resonance_hz(su.dms[ax]), 0.45 * su.fs_hz),
                        w_u=w0, name="auto")
    return W, []


class PaperWeightsWarning(UserWarning):
    """The paper's weights are placed for another stage (issued before the design starts)."""


#: Issue 11: the paper's band-pass weights are misplaced when their centre is this far from the stage's first
#: coupling peak (relative).
MISPLACED_FRACTION = 0.10


def first_coupling_peak_hz(freq_hz, coupling) -> float:
    """Return the lowest-frequency coupling peak [Hz] (3 dB prominence, within 20 dB of the largest); nan if none."""
    f = np.asarray(freq_hz, dtype=float)
    db = 20 * np.log10(np.maximum(np.abs(np.asarray(coupling)), 1e-300))
    pk, _ = find_peaks(db, prominence=3.0)
    if pk.size == 0:
        return float("nan")
    pk = pk[db[pk] >= db[pk].max() - 20.0]
    return float(f[pk.min()])


def _misplaced_paper_weights(fa, H, W, f1):
    """Return the one-line warning when a paper band-pass centre is > 10 % from the stage's first coupling peak."""
    bits, bad = [], False
    for i, ax in enumerate(AXES):
        other = 1 - i
        peak = first_coupling_peak_hz(fa, H[:, i, other])
        wbp = W[ax].w_bp
        p = np.asarray(wbp.poles())
        centre = float(np.min(np.abs(p[p.imag > 0])) / (2 * np.pi)) if np.any(p.imag > 0) else float("nan")
        if not np.isfinite(peak):
            peak = f1[i]
        bits.append(f"{ax}: centre {centre:.0f} Hz, coupling {ax}<-{AXES[other]} peak {peak:.0f} Hz")
        bad |= bool(np.isfinite(centre) and abs(centre - peak) > MISPLACED_FRACTION * peak)
    if not bad:
        return None
    return (f"paper weights: a band-pass centre is more than {100 * MISPLACED_FRACTION:.0f} % from the stage's first "
            f"coupling peak ({'; '.join(bits)}); --weights auto places the weights on this stage")


def _rule_wu(su: _Setup, ax, W_ax, integrator_route, cache=None):
    """Return (W_u, table record) of the W_u rule on axis ``ax`` (the one place the rule is run)."""
    rule = rule_from_stage(su.stage, ax) if su.stage is not None else WuRule()
    rule = dataclasses.replace(rule, vertex_models=su.vertex_names, min_vertex_disk_margin_db=su.vertex_disk_margin_db)
    w_ax, table = choose_wu(su.dms[ax], W_ax, axis=ax, rule=rule, extra_models=su.verify_models[ax], fs_hz=su.fs_hz,
                            delay_samples=su.delay_samples, integrator_route=integrator_route, cache=cache)
    return w_ax, {"chosen": w_ax, "candidates": {f"{k:.4g}": v for k, v in table.items()},
                  "rule": {k: v for k, v in rule.__dict__.items() if k != "grid"}}


def _auto_axis(su: _Setup, ax, W_ax, wu, opts, rule_tables, notes):
    """Return (design, Weights, weights_auto record) of the bandwidth search on axis ``ax``.

    The search's best candidate is designed and verified in full (``hinf_axis``); when that
    verification fails (e.g. the two norm computations disagree on a near-cancelled mode), the next
    candidate is taken, and the rejection is recorded in the trace. Only when every candidate
    fails does the first failure propagate.
    """
    rule = dataclasses.replace(rule_from_stage(su.stage, ax) if su.stage is not None else WuRule(),
                               vertex_models=su.vertex_names, min_vertex_disk_margin_db=su.vertex_disk_margin_db)
    if wu is not None:                        # W_u given: the search checks that one value only
        rule = dataclasses.replace(rule, grid=(float(wu),), refine_steps=0)
    ch = search_bandwidth(su.dms[ax], W_ax.w_bp, f1_hz=first_resonance_hz(su.dms[ax]), rule=rule,
                          targets=opts["targets"], axis=ax, extra_models=su.verify_models[ax], fs_hz=su.fs_hz,
                          delay_samples=su.delay_samples, integrator_route=opts["integrator_route"])
    first_error = None
    for cand in [ch] + [c for _, c in ch.alternatives]:
        try:
            d = hinf_axis(su.dms[ax], cand.weights.with_wu(cand.w_u), axis=ax,
                          integrator_route=opts["integrator_route"], fs_hz=su.fs_hz, delay_samples=su.delay_samples,
                          verify_models=su.verify_models[ax], synthesis=cand.cache.get(cand.w_u),
                          discretization=opts["discretization"], prewarp=PREWARP)
        except DesignError as exc:
            first_error = first_error or exc
            entry = next(t for t in ch.trace if t["passes"] and t["bandwidth_hz"] == cand.record["bandwidth_hz"]
                         and t.get("notch", False) == cand.record.get("t_weight", False))
            entry["rejected"] = str(exc)
            continue
        if wu is None:
            rule_tables[ax] = cand.rule_table
        if cand.warning:
            notes.append(cand.warning)
        return d, cand.weights.with_wu(cand.w_u), cand.record
    raise first_error


def _siso_axis(su: _Setup, ax, W_ax, wu, method, opts, rule_tables, notes):
    """Return (design, record, Weights) of one axis: H-infinity (W_u by the rule unless given), or a baseline on it."""
    syn_cache, auto_rec = {}, None
    w_ax = wu
    if opts["weights"] == "auto":
        d, W_ax, auto_rec = _auto_axis(su, ax, W_ax, wu, opts, rule_tables, notes)
    else:
        if w_ax is None:
            w_ax, rule_tables[ax] = _rule_wu(su, ax, W_ax, opts["integrator_route"], syn_cache)
        W_ax = W_ax.with_wu(w_ax)
        d = hinf_axis(su.dms[ax], W_ax, axis=ax, integrator_route=opts["integrator_route"], fs_hz=su.fs_hz,
                      delay_samples=su.delay_samples, verify_models=su.verify_models[ax],
                      synthesis=syn_cache.get(w_ax), discretization=opts["discretization"])
    if method == "hinf":
        if opts["controller_order"] is not None:
            d = reduce_design(d, opts["controller_order"], su.verify_models[ax])
        rec = d.record()
        if auto_rec is not None:
            rec["weights_auto"] = jsonable(auto_rec)
        return d, rec, W_ax
    pm = d.verification.loops["design model, digital"].phase_margin_deg
    fn = pi_axis if method == "pi" else notch_pi_axis
    b = fn(su.dms[ax], axis=ax, target_pm_deg=pm, fs_hz=su.fs_hz, delay_samples=su.delay_samples,
           verify_models=su.verify_models[ax])
    rec = b.record()
    if auto_rec is not None:
        rec["weights_auto"] = jsonable(auto_rec)
    rec["hinf_reference"] = {"gamma": d.gamma, "phase_margin_deg": pm,
                             "s_bandwidth_hz": d.verification.loops["design model, digital"].s_bandwidth_hz}
    return b, rec, W_ax


def _mimo_design(su: _Setup, W, wu, mimo_order, integrator_route, rule_tables):
    """Return (MimoDesign, W): the 2x2 design, W_u raised from the per-axis rule's until the 2x2 loop passes.

    W_u of the 2x2 design: the per-axis rule's (or the one given); when the rule chose it, raised by
    quarter decades until the 2x2 digital loop on every verification plant is stable with
    loop-at-a-time margins >= 6 dB / 30 deg (the SISO rule's floors).
    """
    if wu is None:
        for ax in AXES:
            w_ax, rule_tables[ax] = _rule_wu(su, ax, W[ax], integrator_route)
            W[ax] = W[ax].with_wu(w_ax)
    steps = [0.0] if wu is not None else [0.25 * k for k in range(9)]
    tried = []
    for st_ in steps:
        Wm = {ax: W[ax].with_wu(W[ax].w_u * 10 ** st_) for ax in AXES}
        cand = hinf_mimo(su.model, Wm["x"], Wm["y"], order=mimo_order, fs_hz=su.fs_hz, delay_samples=su.delay_samples)
        ok = True
        for _, G2 in su.plants2():
            lat = mimo_figures(G2, cand.controller_d, su.fs_hz, su.delay_samples, su.f)[0]
            ok &= lat["stable"] and all(lat["loop_at_a_time"][a]["gain_margin_db"] >= 6.0
                                        and lat["loop_at_a_time"][a]["phase_margin_deg"] >= 30.0 for a in AXES)
        tried.append({"w_u": {ax: Wm[ax].w_u for ax in AXES}, "passes": bool(ok)})
        if ok or wu is not None:
            rule_tables["xy"] = {"tried": tried}
            return cand, Wm
    raise DesignError(f"hinf-mimo: no W_u up to {10 ** steps[-1]:g} x the per-axis rule's gives a stable 2x2 "
                      f"digital loop with 6 dB / 30 deg loop-at-a-time margins")


def _lat_shortfall(su: _Setup, designs, targets):
    """Return {axis: (GM shortfall dB, PM shortfall deg)} of the loop-at-a-time margins (the other loop
    closed) on every 2x2 verification plant against ``targets``; axes that meet them are left out."""
    K2d = _diag_controller(designs["x"].controller_d, designs["y"].controller_d)
    short = {}
    for _, G2 in su.plants2():
        lat = mimo_figures(G2, K2d, su.fs_hz, su.delay_samples, su.f)[0]["loop_at_a_time"]
        for ax in AXES:
            dg = targets.gain_margin_db - lat[ax]["gain_margin_db"]
            dp = targets.phase_margin_deg - lat[ax]["phase_margin_deg"]
            if dg > 0 or dp > 0:
                g0, p0 = short.get(ax, (0.0, 0.0))
                short[ax] = (max(g0, dg), max(p0, dp))
    return short


def _loop_at_a_time_targets(su: _Setup, W0, W, wu, opts, designs, records, rule_tables, notes):
    """``--weights auto``: where the other loop closed costs an axis its margins (family seed 27 y: PM 45.7
    deg alone, 39.7 deg loop-at-a-time), that axis is designed once more with its own targets raised by
    the shortfall (plus 1 dB / 2 deg); a shortfall that remains is a one-line warning."""
    targets = opts["targets"]
    # An axis whose own search already returned the fallback (a target binds alone) is not redone.
    met = {ax for ax in AXES if (records[ax].get("weights_auto") or {}).get("binding") is None}
    short = {ax: v for ax, v in _lat_shortfall(su, designs, targets).items() if ax in met}
    for ax, (dg, dp) in short.items():
        raised = dataclasses.replace(targets, gain_margin_db=min(targets.gain_margin_db + max(dg, 0.0) + (1.0 if dg > 0 else 0.0), 40.0),
                                     phase_margin_deg=min(targets.phase_margin_deg + max(dp, 0.0) + (2.0 if dp > 0 else 0.0), 89.0))
        redo = _siso_axis(su, ax, W0[ax], wu, "hinf", dict(opts, targets=raised), rule_tables, notes)
        designs[ax], records[ax], W[ax] = redo
        records[ax]["weights_auto"]["loop_at_a_time"] = {"shortfall_gm_db": dg, "shortfall_pm_deg": dp,
                                                         "raised_targets": dataclasses.asdict(raised)}
    left = {ax: v for ax, v in _lat_shortfall(su, designs, targets).items() if ax in short} if short else {}
    for ax, (dg, dp) in left.items():
        notes.append(f"weights auto, axis {ax}: with the other loop closed the margins stay below the targets "
                     f"(gain margin short by {max(dg, 0):.1f} dB, phase margin by {max(dp, 0):.1f} deg)")


def _mimo_checks(su: _Setup, K2d):
    """Return (mimo_loops, (T, Gf, name) of the truest plant or None); an unstable 2x2 loop raises ``DesignError``."""
    mimo_loops, T_true = {}, None
    for name, G2 in su.plants2():
        figs, T, Gf = mimo_figures(G2, K2d, su.fs_hz, su.delay_samples, su.f)
        mimo_loops[name] = figs
        if not figs["stable"]:
            raise DesignError(f"check 'closed-loop stability of the 2x2 loop on the {name}' failed: largest closed-loop "
                              f"pole |z| = {1 - figs['pole_margin']:.6f} >= 1 (both axes closed, with ZOH and "
                              f"{su.delay_samples} sample(s) of delay)")
        T_true = (T, Gf, name)
    return mimo_loops, T_true


def _require_bandwidth(ax, rec, G):
    """Refuse a controller that does nothing: no |S| -3 dB crossing above 0.1 Hz (loop gain below 1 throughout)."""
    bw = rec.get("s_bandwidth_hz")
    if bw is not None and np.isfinite(bw):
        return
    dc = abs(complex(frf_eval(G, [0.0])[0, 0, 0]))
    raise DesignError(f"check 'loop bandwidth' failed on axis {ax}: the loop gain stays below 1 from 0.1 Hz up, so "
                      f"the controller does nothing (design model DC gain {dc:.3g} V/V, W_u {rec.get('w_u', float('nan')):.3g},"
                      f" gamma {rec.get('gamma') or float('nan'):.4g}); check the model's gain or give a smaller --wu")


def _add_aliases(rec):
    """Add the alias keys of the published controller.json meta (docs/design.md lists them)."""
    rec["wu"] = rec["w_u"]
    rec["bandwidth_s_hz"] = rec.get("s_bandwidth_hz")
    rec["bandwidth_t_hz"] = rec.get("t_bandwidth_hz")


def _mimo_records(records, mimo_loops, T_true, f):
    """Per-axis figures of the 2x2 controller: loop-at-a-time margins and the closed-loop diagonal's bandwidths.

    Per-axis loop figures of the 2x2 controller with the other loop closed are not SISO margins;
    the bandwidths come from the diagonal of the closed-loop FRF on the truest plant.
    """
    T, _, name = T_true
    lat = mimo_loops[name]["loop_at_a_time"]
    for i, ax in enumerate(AXES):
        records[ax].update({k: lat[ax][k] for k in ("gain_margin_db", "phase_margin_deg", "delay_margin_s")})
        records[ax]["margins_note"] = f"loop-at-a-time at the plant input, on the {name}"
        S = 1 - T[:, i, i]
        records[ax]["s_bandwidth_hz"] = records[ax]["bandwidth_s_hz"] = _first_crossing(
            f, 20 * np.log10(np.abs(S)), -3.0, True)
        records[ax]["t_bandwidth_hz"] = records[ax]["bandwidth_t_hz"] = _first_crossing(
            f, 20 * np.log10(np.abs(T[:, i, i])), -3.0, False)


def design_stage(stage_or_model_json, *, weights="paper", wu=None, method: str = "hinf", stage=None,
                 integrator_route: str = "shift", fs_hz: float | None = None, delay_samples: int | None = None,
                 controller_order: int | None = None, mimo_order: int = 16, frf=None,
                 discretization: str = "tustin", margin_targets=None, verify_stages=None,
                 verify_stage_disk_margin_db: float | None = 3.0) -> DesignResult:
    # Over 60 lines only by its numpydoc docstring; the body is a short sequence of named steps.
    """Return the verified ``DesignResult`` of both axes.

    Parameters
    ----------
    stage_or_model_json : Stage, str or Path, or control.StateSpace
        A stage (object, preset name, TOML path) or an identified model (``nanoscan.lti/1`` JSON
        path, or the 2x2 continuous ``StateSpace``, u [V] -> v [V]) with ``meta.design_models``.
    weights : {"paper", "auto"}
        "paper": Eq. (4)/(5)/(6) verbatim (a warning when a band-pass centre is > 10 % from the
        stage's first coupling peak). "auto": the band-pass weight placed on the coupling
        resonances of the 2x2 model's off-diagonal FRF (Fig. 12), and W_p of the form of Eq. (6)
        with the highest crossover that meets ``margin_targets`` (``nanoscan.design.auto``);
        ``meta.<axis>.weights_auto`` records the search.
    wu : float, optional
        Constant W_u (> 0, dimensionless) for both axes; by default chosen per axis by the W_u
        rule (``choose_wu``).
    method : {"hinf", "pi", "notch-pi", "hinf-mimo"}
    stage : Stage, optional
        The true stage, for verification, when the first argument is a model.
    integrator_route : {"shift", "disturbance"}
        How the integrator enters the synthesis (``nanoscan.design.plant``).
    fs_hz : float, optional
        Sample rate [Hz] (default: the stage's, the model's ``meta.fs_hz``, or 40 kHz).
    delay_samples : int, optional
        Computation delay [samples] (default: the stage's, or the model's meta, or 1).
    controller_order : int, optional
        Reduce each axis controller to this order by balanced truncation (verification re-run).
    mimo_order : int
        Order of the 2x2 model the "hinf-mimo" design is made on.
    frf : nanoscan.ident.FRF or path, optional
        Measured 2x2 FRF for ``weights="auto"`` (default: the FRF of the 2x2 model).
    discretization : {"tustin", "zoh"}
        Of the H-infinity controllers (Tustin pre-warped at each axis's first resonance).
    margin_targets : MarginTargets, optional
        Targets of ``weights="auto"`` (default 6 dB, 45 deg, |S| peak 6 dB; ``nanoscan.design.auto``).
    verify_stages : dict, optional
        ``{name: Stage}``: more stages every axis loop is verified on (each diagonal channel, ZOH
        and the delay), e.g. the vertices of a tolerance box (``nanoscan.robust.design``). With
        ``weights="auto"`` the bandwidth search meets ``margin_targets`` on each of them too, and
        the W_u rule checks them; ``meta.<axis>.loops`` records each.
    verify_stage_disk_margin_db : float or None
        What each of ``verify_stages`` must keep: stable with this SISO disk gain margin [dB]
        (default 3, a tolerance box's own requirement), or None: the nominal floors and targets.

    Returns
    -------
    DesignResult
        The controller (discrete at ``fs_hz``) and every figure behind it.

    Raises
    ------
    DesignError
        A design or verification check failed (the message names it).
    ValueError
        Bad arguments or inputs (the message names the argument, the allowed range and the value).
    """
    t0 = time.perf_counter()
    _check_args(method, discretization, weights, wu)
    su = _setup(stage_or_model_json, stage, fs_hz, delay_samples, weights, verify_stages, verify_stage_disk_margin_db)
    W, notes = _weights(su, weights, wu, _read_frf(frf))
    notes = list(su.defaults) + notes
    opts = {"integrator_route": integrator_route, "discretization": discretization, "controller_order": controller_order,
            "weights": weights, "targets": margin_targets if margin_targets is not None else MarginTargets(),
            "method": method, "mimo_order": mimo_order, "wu": wu, "t0": t0, "src": stage_or_model_json}
    try:
        return _design(su, W, notes, opts)
    except DesignError as exc:
        hint = paper_weights_hint(min(first_resonance_hz(su.dms[ax]) for ax in AXES)) if weights == "paper" else None
        if hint is None or "--weights auto" in str(exc):
            raise
        raise DesignError(f"{exc}; {hint}") from exc


def _design(su: _Setup, W, notes, opts) -> DesignResult:
    """Return the ``DesignResult`` of ``design_stage`` once the inputs and the weights are set up."""
    method, weights, wu, integrator_route = opts["method"], opts["weights"], opts["wu"], opts["integrator_route"]
    rule_tables, designs, records = {}, {}, {}
    if method == "hinf-mimo":
        md, W = _mimo_design(su, W, wu, opts["mimo_order"], integrator_route, rule_tables)
        designs["xy"] = md
        K2d, ctrl_parts = md.controller_d, {"xy": md.controller_d}
        records = {ax: dict(md.record()) for ax in AXES}
    else:
        W0 = dict(W)
        for ax in AXES:
            designs[ax], records[ax], W[ax] = _siso_axis(su, ax, W0[ax], wu, method, opts, rule_tables, notes)
        if weights == "auto" and method == "hinf":
            _loop_at_a_time_targets(su, W0, W, wu, opts, designs, records, rule_tables, notes)
        K2d = _diag_controller(designs["x"].controller_d, designs["y"].controller_d)
        ctrl_parts = {"x": designs["x"].controller_d, "y": designs["y"].controller_d}
    mimo_loops, T_true = _mimo_checks(su, K2d)
    coupling = _coupling(su, T_true)
    for ax in AXES:
        records[ax]["w_u"] = W[ax].w_u
        _add_aliases(records[ax])
        kd = designs["xy"].controller_d if method == "hinf-mimo" else designs[ax].controller_d
        records[ax].update(controller_stability(kd, n_integrators=kd.ninputs))
        if not records[ax]["controller_stable"]:
            notes.append(f"the {ax} controller is itself unstable (pole at |z| = {records[ax]['controller_max_pole_abs']:.4f}"
                         f" > 1 apart from the integrator): the closed loop verifies, but a saturated or opened loop "
                         f"lets it run away")
        if method != "hinf-mimo":
            _require_bandwidth(ax, records[ax], su.dms[ax])
    if method == "hinf-mimo" and T_true is not None:
        _mimo_records(records, mimo_loops, T_true, su.f)
    return _result(su, opts["src"], method, weights, designs, records, W, coupling, mimo_loops, rule_tables,
                   ctrl_parts, time.perf_counter() - opts["t0"], notes)


def _coupling(su: _Setup, T_true):
    """Return the cross-coupling figures on the truest verification plant ({} without one)."""
    if T_true is None:
        return {}
    coupling = coupling_figures(T_true[0], T_true[1], su.f, [first_resonance_hz(su.dms[ax]) for ax in AXES])
    for c in coupling.values():
        c["plant"] = T_true[2]
    return coupling


def _result(su: _Setup, src, method, weights, designs, records, W, coupling, mimo_loops, rule_tables, ctrl_parts,
            dt_total, notes) -> DesignResult:
    """Return the ``DesignResult`` with the controller file's meta."""
    meta_out = {"method": method, "weights": weights, "x": jsonable(records["x"]), "y": jsonable(records["y"]),
                "coupling": jsonable(coupling), "mimo_loops": jsonable(mimo_loops),
                "computation_delay_samples": int(su.delay_samples), "design_time_s": dt_total,
                "source": str(src) if isinstance(src, (str, Path)) else type(src).__name__}
    if su.stage is not None:
        meta_out["stage"] = su.stage.name
    if rule_tables:
        meta_out["wu_rule"] = jsonable(rule_tables)
    if notes:
        meta_out["warnings"] = list(notes)
    ctrl = Controller(fs_hz=float(su.fs_hz), meta=meta_out, **ctrl_parts)
    return DesignResult(controller=ctrl, method=method, axes={ax: meta_out[ax] for ax in AXES}, designs=designs,
                        design_models=su.dms, model=su.model, stage=su.stage, weights=W, coupling=coupling,
                        mimo_loops=mimo_loops, fs_hz=float(su.fs_hz), delay_samples=int(su.delay_samples),
                        design_time_s=dt_total, wu_rule=rule_tables, warnings=list(notes))


def reduce_design(d, order: int, verify_models: dict):
    """Return ``d`` with its controller reduced to ``order`` states by balanced truncation, re-verified.

    The integrator (pole at z = 1) is kept exactly; the digital loops are verified again on the
    design model and on ``verify_models`` (a failure raises ``DesignError``). The record gains
    ``reduced_from`` and the reduction's error bound.

    Parameters
    ----------
    d : HinfDesign
        The full design.
    order : int
        States of the reduced controller.
    verify_models : dict
        Verification plants {name: LTI or DigitalPlant}.

    Returns
    -------
    HinfDesign
        The design with the reduced discrete controller and its loop figures.

    Raises
    ------
    DesignError
        A loop is unstable, or its margins fall below the rule's (or the full design's) floors.
    """
    red = balanced_truncation(d.controller_d, order)
    loops = {}
    for name, Gm in [("design model, digital", d.design_model)] + list(verify_models.items()):
        fig = siso_loop(Gm, red.model, fs_hz=d.fs_hz, delay_samples=d.delay_samples, name=name,
                        first_resonance_hz=d.first_resonance_hz)
        require_stable(fig)
        # The reduced controller must keep the robustness the W_u rule asked of the full one
        # (6 dB / 30 deg, or the full design's own margins if they were lower), within 0.5 dB / 3 deg.
        full = d.verification.loops.get(name)
        gm_floor = min(6.0, full.gain_margin_db if full else 6.0) - 0.5
        pm_floor = min(30.0, full.phase_margin_deg if full else 30.0) - 3.0
        if fig.gain_margin_db < gm_floor or fig.phase_margin_deg < pm_floor:
            raise DesignError(
                f"check 'margins after reduction' failed on {name}: {red.order} states give gain margin "
                f"{fig.gain_margin_db:.2f} dB (floor {gm_floor:.2f}) and phase margin {fig.phase_margin_deg:.1f} deg "
                f"(floor {pm_floor:.1f}); the full controller has {d.controller_d.nstates} states: ask for a higher order")
        loops[name] = fig
    ver = dataclasses.replace(d.verification, loops=loops)
    extra = dict(d.extra)
    extra.update({"reduced_from": int(d.controller_d.nstates), "reduction_error_bound": red.error_bound})
    return dataclasses.replace(d, controller_d=red.model, verification=ver, extra=extra)
