"""Automatic weights (``--weights auto``, issue 11): the highest performance bandwidth the stage supports.

The performance weight keeps the form of the paper's Eq. (6),

    W_p(s) = (s / M + w_b) / (s + w_b A),    1/M = 0.3162, A = 19.87 / 6283 (Eq. 6),

and only its crossover (|W_p| = 1, 1.05 kHz for Eq. 6) is searched: the highest crossover
for which the W_u rule (``choose_wu``) finds a W_u whose digital loop -- the delay, the hold
and the converter and actuator limits included -- meets the margin targets on the design
model and on every verification plant (the identified high-order model, the true stage):

* gain margin >= ``MarginTargets.gain_margin_db`` (6 dB), phase margin >=
  ``phase_margin_deg`` (45 deg), |S| peak <= ``s_peak_db`` (6 dB);
* the drive of a full-range triangle at the scan rate within the actuator range and the noise
  bounds of the W_u rule (the scan rate: 4 % of the first resonance, at most the paper's 100 Hz);
* a controller that is itself stable apart from its integrator (a saturated loop cannot run away).

W_p's high-frequency gain 1/M is the |S| peak target (10^(-s_peak_db/20), 0.5 for 6 dB; Eq. 6
has 0.3162), its low-frequency gain 1/A that of Eq. (6).

Candidates are fractions of the first resonance f1 on a half-octave grid (``FRACTIONS``,
3 % to 96 %), searched by bisection for the highest that passes (the targets get harder as the
crossover rises) and refined by one geometric midpoint; of the passing candidates tried, the
one with the highest achieved |S| bandwidth is kept (the lowest crossover among those within
2 % of it: above some crossover the W_u rule answers with a larger W_u and the achieved
bandwidth stops growing). A pass with gamma > ``GAMMA_DEGENERATE`` (2) counts as a failure in
the bisection: the W_u rule met the margins only with a W_u so large that the whole design is
scaled back, and its bandwidth collapses to a few % of f1.

Two variants of the weights are searched:

* plain: W_p and the coupling band-pass W_bp only, as in the paper. On a well-placed resonance the
  loop keeps gain there and rejects the coupling at the resonance (phase-stabilized).
* notch: a T weight W_t as well (``w_t_for_crossover``), with |W_t| = 1 at 2.5 x the W_p
  crossover and 2 above, and W_bp scaled to a peak gain of at most 1. Where the resonance lies
  beyond what the loop delay lets the loop phase-stabilize, the plain search answers a lightly damped
  mode with a conditionally stable loop (a downward gain margin) that fails the targets. |T| <= 1/2
  over the modes then keeps every phase crossover there at |L| <= 1/3, i.e. the controller
  notches the modes (family seeds 12 and 15: 2 % -> 10 and 14 % of f1).

The notch variant is searched only when the plain one reaches less than ``NOTCH_BELOW_FRACTION``
(12 %) of f1, and the better of the two is kept (``meta.<axis>.weights_auto.t_weight``).
Where no candidate meets the targets, the design at the
lowest crossover with the W_u rule's own floors (6 dB / 30 deg) is returned with a warning that
names the target that binds; where even that has no stabilizing, verified controller the
search raises ``DesignError``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from nanoscan import progress
from nanoscan.design.axis import WuRule, choose_wu
from nanoscan.design.frequency import frf
from nanoscan.design.slycot_free import tf2ss
from nanoscan.design.weights import DEFAULT_WU, Weights
from nanoscan.errors import ArgumentError, DesignError

#: Eq. (6): W_p = (0.3162 s + 6283) / (s + 19.87) = (s/M + w_b)/(s + w_b A).
INV_M = 0.3162
A_LOW = 19.87 / 6283.0
#: Crossover candidates as fractions of the first resonance (half-octave steps, 3 % .. 96 %).
FRACTIONS = tuple(0.03 * 2.0 ** (k / 2) for k in range(11))
#: W_u candidates of the auto search: the rule's quarter decades, extended to 0.1 (stiffer stages need more).
WU_GRID_AUTO = tuple(10.0 ** np.arange(-4.5, -0.99, 0.25))
#: The notch variant (a T weight) is searched too when the plain one reaches less than this fraction of f1
#: (issue 11's median target, 12 %) or only degenerate designs.
NOTCH_BELOW_FRACTION = 0.12
#: Tustin pre-warp of the auto designs: at the lightly damped mode that keeps the loop closest (``axis._best_prewarp``).
PREWARP = "modes"
#: Peak gain of the coupling band-pass weight in the notch variant: with |T| <= 1/T_HF_GAIN at the
#: resonance |S| is ~1 there, so |W_p S W_bp| <= 0.5 x 1.5 x 1 stays below 1 (the coupling term no longer
#: asks the loop for what the notch forbids).
NOTCH_BP_PEAK = 1.0
#: Scan rate of the drive check, as a fraction of f1 (the pipeline's fastest default rate, 4 %).
SCAN_RATE_FRACTION = 0.04


@dataclass(frozen=True)
class MarginTargets:
    """Margin targets of ``--weights auto`` (options ``--gm-db``, ``--pm-deg``, ``--s-peak-db``).

    Parameters
    ----------
    gain_margin_db : float
        Gain margin [dB], in [0, 40] (default 6).
    phase_margin_deg : float
        Phase margin [deg], in [0, 90) (default 45).
    s_peak_db : float
        Peak of |S| [dB], in (0, 40] (default 6).
    """

    gain_margin_db: float = 6.0
    phase_margin_deg: float = 45.0
    s_peak_db: float = 6.0

    def __post_init__(self):
        for name, lo, hi, lo_open, hi_open in (("gain_margin_db", 0.0, 40.0, False, False),
                                               ("phase_margin_deg", 0.0, 90.0, False, True),
                                               ("s_peak_db", 0.0, 40.0, True, False)):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) \
                and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
            if not ok:
                lb, rb = "(" if lo_open else "[", ")" if hi_open else "]"
                raise ArgumentError(f"margin target {name} must be in {lb}{lo:g}, {hi:g}{rb}; got {v!r}")


def w_p_for_crossover(crossover_hz: float, *, inv_m: float = INV_M):
    """Return the performance weight of the form of Eq. (6) whose |W_p| = 1 at ``crossover_hz``.

    Parameters
    ----------
    crossover_hz : float
        Where |W_p(j 2 pi f)| = 1 [Hz] (> 0); Eq. (6) itself has 1054 Hz.
    inv_m : float
        High-frequency gain 1/M of W_p, in (0, 1) (Eq. 6: 0.3162); ``--weights auto`` uses the
        |S| peak target, 1/M = 10^(-s_peak_db/20) (0.5 for 6 dB).

    Returns
    -------
    control.StateSpace
        W_p = (s/M + w_b)/(s + w_b A), w_b = 2 pi crossover_hz sqrt((1 - 1/M^2)/(1 - A^2)).
    """
    if not (np.isfinite(crossover_hz) and crossover_hz > 0):
        raise ArgumentError(f"crossover_hz must be > 0; got {crossover_hz!r}")
    if not (0 < inv_m < 1):
        raise ArgumentError(f"inv_m must be in (0, 1); got {inv_m!r}")
    wb = 2 * np.pi * crossover_hz * np.sqrt((1 - inv_m ** 2) / (1 - A_LOW ** 2))
    return tf2ss([inv_m, wb], [1.0, wb * A_LOW])


#: W_t of the notch variant: |W_t| = 1 at T_CROSSOVER_FACTOR x the W_p crossover (a loop whose |S| crosses 1
#: near the W_p crossover has |T| falling through 1 within about 2x of it), rising to T_HF_GAIN above
#: (|T| <= 1/2: every phase crossover there at |L| <= 1/3, a gain margin of 9.5 dB, above the 6 dB target);
#: T_LF_GAIN at DC, where T = 1 by the integrator (0.01: no demand there). First order, the least that
#: rises from one to the other.
T_CROSSOVER_FACTOR = 2.5
T_HF_GAIN = 2.0
T_LF_GAIN = 0.01


def w_t_for_crossover(crossover_hz: float, *, factor: float = T_CROSSOVER_FACTOR, hf_gain: float = T_HF_GAIN,
                      lf_gain: float = T_LF_GAIN):
    """Return the T weight of the notch variant for a W_p crossover of ``crossover_hz`` (module docstring).

    Parameters
    ----------
    crossover_hz : float
        The W_p crossover [Hz] (> 0).
    factor, hf_gain, lf_gain : float
        |W_t| = 1 at ``factor`` x ``crossover_hz``; gain ``hf_gain`` (> 1) above, ``lf_gain`` (< 1) at DC.

    Returns
    -------
    control.StateSpace
        W_t = (h s + l w0) / (s + w0), w0 = 2 pi factor crossover_hz sqrt((h^2 - 1) / (1 - l^2)).
    """
    if not (np.isfinite(crossover_hz) and crossover_hz > 0):
        raise ArgumentError(f"crossover_hz must be > 0; got {crossover_hz!r}")
    if not (hf_gain > 1 > lf_gain >= 0):
        raise ArgumentError(f"w_t needs lf_gain < 1 < hf_gain; got lf_gain={lf_gain!r}, hf_gain={hf_gain!r}")
    w0 = 2 * np.pi * factor * crossover_hz * np.sqrt((hf_gain ** 2 - 1) / (1 - lf_gain ** 2))
    return tf2ss([hf_gain, lf_gain * w0], [1.0, w0])


def crossover_of_paper_w_p() -> float:
    """Return the crossover [Hz] of Eq. (6) (the paper's W_p): 1054 Hz."""
    return float(6283.0 * np.sqrt((1 - A_LOW ** 2) / (1 - INV_M ** 2)) / (2 * np.pi))


@dataclass
class AutoChoice:
    """Result of ``search_bandwidth``: the weights, W_u and synthesis of the chosen crossover."""

    weights: Weights
    w_u: float
    cache: dict                       # {W_u: SynthesisResult} of the chosen crossover's W_u search
    rule_table: dict                  # the W_u rule's record of the chosen crossover
    record: dict                      # meta.<axis>.weights_auto
    warning: str | None = None
    trace: list = field(default_factory=list)
    #: The other passing candidates, best first: (trace entry, AutoChoice) each, for a design whose final
    #: verification fails (``design_stage`` then takes the next).
    alternatives: list = field(default_factory=list)


def strict_rule(rule: WuRule, targets: MarginTargets, f1_hz: float) -> WuRule:
    """Return ``rule`` with the margin targets as its floors and the scan rate at 4 % of f1 (<= 100 Hz)."""
    grid = rule.grid if len(rule.grid) == 1 else WU_GRID_AUTO
    return dataclasses.replace(rule, min_gain_margin_db=targets.gain_margin_db,
                               min_phase_margin_deg=targets.phase_margin_deg, max_s_peak_db=targets.s_peak_db,
                               scan_rate_hz=min(rule.scan_rate_hz, SCAN_RATE_FRACTION * f1_hz), grid=grid,
                               stable_controller=True)


def _bp_for_notch(w_bp):
    """Return ``w_bp`` scaled down to a peak gain of at most ``NOTCH_BP_PEAK`` (the notch variant, module docstring)."""
    f = np.geomspace(1.0, 1e6, 2000)
    peak = float(np.max(np.abs(frf(w_bp, f)[:, 0, 0])))
    return w_bp * (NOTCH_BP_PEAK / peak) if peak > NOTCH_BP_PEAK else w_bp


def variant_weights(crossover_hz: float, w_bp, *, notch: bool, inv_m: float = 0.5, w_u: float = DEFAULT_WU) -> Weights:
    """Return the ``Weights`` of one search candidate: W_p at ``crossover_hz``, the coupling band-pass, and
    for the notch variant W_t with the band-pass capped (module docstring).

    Parameters
    ----------
    crossover_hz : float
        W_p crossover [Hz].
    w_bp : control.StateSpace
        The axis's coupling band-pass weight.
    notch : bool
        The notch variant (T weight, band-pass peak <= ``NOTCH_BP_PEAK``).
    inv_m : float
        High-frequency gain of W_p (0.5: the 6 dB |S| peak target).
    w_u : float
        W_u (the search replaces it by the W_u rule's).

    Returns
    -------
    Weights
        Named "auto".
    """
    return Weights(w_p=w_p_for_crossover(crossover_hz, inv_m=inv_m), w_bp=_bp_for_notch(w_bp) if notch else w_bp,
                   w_u=w_u, name="auto", w_t=w_t_for_crossover(crossover_hz) if notch else None)


def _trial(G, w_bp, crossover_hz, rule, kw, notch=False):
    """Return (entry, choice or None) of one crossover: the W_u rule run with ``rule`` (T weight when ``notch``)."""
    inv_m = min(0.9, 10 ** (-rule.max_s_peak_db / 20)) if np.isfinite(rule.max_s_peak_db) and rule.max_s_peak_db < 1e3 \
        else INV_M
    W = variant_weights(crossover_hz, w_bp, notch=notch, inv_m=inv_m)
    cache = {}
    try:
        wu, table = choose_wu(G, W, rule=rule, cache=cache, prewarp=PREWARP, **kw)
    except DesignError as exc:
        return {"bandwidth_hz": crossover_hz, "notch": notch, "passes": False, "why": str(exc)}, None
    chosen = table[wu]
    loops = {k: v for k, v in chosen.items() if isinstance(v, dict) and "gain_margin_db" in v}
    entry = {"bandwidth_hz": crossover_hz, "notch": notch, "passes": True, "w_u": wu, "gamma": chosen.get("gamma"),
             "s_bandwidth_hz": min((v["s_bandwidth_hz"] for v in loops.values()
                                    if v.get("s_bandwidth_hz") is not None and np.isfinite(v["s_bandwidth_hz"])),
                                   default=float("nan"))}
    rt = {"chosen": wu, "candidates": {f"{k:.4g}": v for k, v in table.items()},
          "rule": {k: v for k, v in rule.__dict__.items() if k != "grid"}}
    return entry, (W.with_wu(wu), wu, cache, rt)


def _bisect(trial, trace, found, notch):
    """Bisect ``FRACTIONS`` for the highest non-degenerate passing crossover (one variant), then one midpoint."""
    def passes(frac):
        key = (notch, frac)
        if key not in found:
            with progress.task(f"candidate {len(trace) + 1}: crossover {frac:.3g} f1{' with T weight' if notch else ''}"):
                entry, choice = trial(frac, notch)
            entry["fraction_of_f1"] = frac
            trace.append(entry)
            found[key] = (entry, choice)
        entry, choice = found[key]
        return choice is not None and not _degenerate(entry)

    fr = list(FRACTIONS)
    lo, hi = -1, len(fr)                 # largest passing index: lo passes (or -1), hi fails (or n)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if passes(fr[mid]):
            lo = mid
        else:
            hi = mid
    if 0 <= lo and hi < len(fr):
        passes(float(np.sqrt(fr[lo] * fr[hi])))


def search_bandwidth(G, w_bp, *, f1_hz: float, rule: WuRule, targets: MarginTargets, axis: str,
                     extra_models: dict, fs_hz: float, delay_samples: int,
                     integrator_route: str = "shift") -> AutoChoice:
    # Over 60 lines only by its numpydoc docstring; the body is one pass of short steps.
    """Return the ``AutoChoice`` of one axis: the highest W_p crossover that meets ``targets`` (module docstring).

    Parameters
    ----------
    G : control.StateSpace
        SISO continuous design model u [V] -> v [V].
    w_bp : control.StateSpace
        The coupling band-pass weight of the axis.
    f1_hz : float
        First resonance of the axis [Hz].
    rule : WuRule
        The stage's limits (``rule_from_stage``); its floors are replaced by ``targets``.
    targets : MarginTargets
    axis : {"x", "y"}
    extra_models : dict
        Verification plants {name: DigitalPlant}.
    fs_hz : float
        Sample rate [Hz].
    delay_samples : int
        Computation delay [samples].
    integrator_route : {"shift", "disturbance"}

    Returns
    -------
    AutoChoice

    Raises
    ------
    DesignError
        Not even the lowest crossover has a stabilizing, verified controller.
    """
    kw = dict(axis=axis, extra_models=extra_models, fs_hz=fs_hz, delay_samples=delay_samples,
              integrator_route=integrator_route)
    strict = strict_rule(rule, targets, f1_hz)
    trace, found = [], {}

    def trial(frac, notch):
        return _trial(G, w_bp, frac * f1_hz, strict, kw, notch=notch)

    with progress.task(f"auto weights {axis}: W_p crossover search"):
        _bisect(trial, trace, found, notch=False)
        plain = _best(trace)
        if plain is None or _degenerate(plain) or plain["s_bandwidth_hz"] < NOTCH_BELOW_FRACTION * f1_hz:
            _bisect(trial, trace, found, notch=True)
    ranked = _ranked(trace)
    if not ranked:
        return _fallback(G, w_bp, f1_hz, rule, targets, kw, strict, trace)
    choices = []
    for entry in ranked:
        W, wu, cache, rt = found[(entry["notch"], entry["fraction_of_f1"])][1]
        rec = {"bandwidth_hz": entry["bandwidth_hz"], "fraction_of_f1": entry["fraction_of_f1"],
               "first_resonance_hz": f1_hz, "s_bandwidth_hz": entry["s_bandwidth_hz"], "t_weight": bool(entry["notch"]),
               "targets": dataclasses.asdict(targets), "binding": None, "trace": trace}
        choices.append((entry, AutoChoice(weights=W, w_u=wu, cache=cache, rule_table=rt, record=rec, trace=trace)))
    best = choices[0][1]
    best.alternatives = choices[1:]
    return best


#: Passing crossovers whose achieved |S| bandwidths are within this fraction count as equal (the lower wins).
BANDWIDTH_TIE = 0.02
#: A passing crossover whose gamma exceeds this is "degenerate": the W_u rule met the margins only by a W_u so
#: large that the whole design is scaled back (gamma >> 1), and its achieved bandwidth collapses (issue 11,
#: family seeds 12 and 15: gamma 12-28, |S| bandwidth 2 % of f1, against 10-14 % at gamma <= 1.6).
GAMMA_DEGENERATE = 2.0


def _degenerate(entry) -> bool:
    return bool(entry["passes"] and entry.get("gamma") is not None and entry["gamma"] > GAMMA_DEGENERATE)


def _ranked(trace):
    """Return the passing trace entries, best first: the highest achieved |S| bandwidth (ties: the lower crossover).

    Non-degenerate entries (gamma <= ``GAMMA_DEGENERATE``) come first. Above some crossover the
    W_u rule answers a more demanding W_p with a larger W_u, and the achieved |S| bandwidth stops
    growing (the margins bind): among bandwidths within ``BANDWIDTH_TIE`` of each other the lowest
    crossover comes first (the smaller gamma), and the plain variant before the notch one.
    """
    ok = [t for t in trace if t["passes"] and not t.get("relaxed")]
    bw = {id(t): (t["s_bandwidth_hz"] if np.isfinite(t["s_bandwidth_hz"]) else 0.0) for t in ok}
    out = []
    for group in ([t for t in ok if not _degenerate(t)], [t for t in ok if _degenerate(t)]):
        while group:
            top = max(bw[id(t)] for t in group)
            pick = min((t for t in group if bw[id(t)] >= (1 - BANDWIDTH_TIE) * top),
                       key=lambda t: (t["notch"], t["fraction_of_f1"]))
            out.append(pick)
            group.remove(pick)
    return out


def _best(trace):
    """Return the first of ``_ranked(trace)``, or None."""
    r = _ranked(trace)
    return r[0] if r else None


def _fallback(G, w_bp, f1_hz, rule, targets, kw, strict, trace):
    """No crossover meets the targets: the lowest one with the W_u rule's own floors, and what binds."""
    frac = FRACTIONS[0]
    base = dataclasses.replace(strict, min_gain_margin_db=min(rule.min_gain_margin_db, targets.gain_margin_db),
                               min_phase_margin_deg=min(rule.min_phase_margin_deg, targets.phase_margin_deg),
                               max_s_peak_db=1e9)         # recorded, not bounded
    entry, choice = _trial(G, w_bp, frac * f1_hz, base, kw)
    entry.update({"fraction_of_f1": frac, "relaxed": True})
    trace.append(entry)
    if choice is None:
        raise DesignError(f"weights auto, axis {kw['axis']}: no stabilizing, verified controller even at a W_p "
                          f"crossover of {frac * f1_hz:.3g} Hz ({100 * frac:.0f} % of f1 = {f1_hz:.4g} Hz) with "
                          f"{base.min_gain_margin_db:g} dB / {base.min_phase_margin_deg:g} deg: {entry['why']}")
    W, wu, cache, rt = choice
    binding = _binding(rt["candidates"][f"{wu:.4g}"], targets)
    rec = {"bandwidth_hz": frac * f1_hz, "fraction_of_f1": frac, "first_resonance_hz": f1_hz,
           "targets": dataclasses.asdict(targets), "binding": binding, "trace": trace}
    warning = (f"weights auto, axis {kw['axis']}: the margin targets cannot be met at any W_p crossover from "
               f"{100 * FRACTIONS[0]:.0f} % of f1 up ({binding}); returning the verified design at "
               f"{frac * f1_hz:.3g} Hz with the W_u rule's floors")
    return AutoChoice(weights=W, w_u=wu, cache=cache, rule_table=rt, record=rec, warning=warning, trace=trace)


def _binding(figs: dict, targets: MarginTargets) -> str:
    """Return which targets the figures of a W_u-rule candidate miss, and where (one phrase)."""
    worst = {}
    for name, v in figs.items():
        if not (isinstance(v, dict) and "gain_margin_db" in v):
            continue
        for key, better_low in (("gain_margin_db", False), ("phase_margin_deg", False), ("s_peak_db", True)):
            val = v.get(key)
            if val is None or not np.isfinite(val):
                continue
            if key not in worst or (val > worst[key][0] if better_low else val < worst[key][0]):
                worst[key] = (val, name)
    bits = []
    if "gain_margin_db" in worst and worst["gain_margin_db"][0] < targets.gain_margin_db:
        bits.append(f"gain margin {worst['gain_margin_db'][0]:.1f} dB < {targets.gain_margin_db:g} dB on the "
                    f"{worst['gain_margin_db'][1]}")
    if "phase_margin_deg" in worst and worst["phase_margin_deg"][0] < targets.phase_margin_deg:
        bits.append(f"phase margin {worst['phase_margin_deg'][0]:.1f} deg < {targets.phase_margin_deg:g} deg on the "
                    f"{worst['phase_margin_deg'][1]}")
    if "s_peak_db" in worst and worst["s_peak_db"][0] > targets.s_peak_db:
        bits.append(f"|S| peak {worst['s_peak_db'][0]:.1f} dB > {targets.s_peak_db:g} dB on the {worst['s_peak_db'][1]}")
    return "; ".join(bits) or "the drive or noise limits of the W_u rule"
