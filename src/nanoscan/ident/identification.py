"""Identification of the 2x2 stage from its FRF: subspace fit, LM refinement, fit figures,
and the reduction to the per-axis 2nd-order design models of Eq. (2)/(3).

See docs/identification.md for the method and the order rule.

python-control is imported lazily, where a ``StateSpace`` is built (``IdentResult.model``,
:func:`reduce_to_design`): it brings matplotlib and takes about 0.6 s to import, and
``nanoscan identify`` writes its model from the arrays (:class:`StateArrays`) without it.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from nanoscan import progress
from nanoscan.errors import ArgumentTypeError, ConfigError
from nanoscan.formats import AXES
from nanoscan.formats.frf_csv import CHANNELS, FRF, INDEX
from nanoscan.formats.memory import check_memory
from nanoscan.ident.modal import ModalModel
from nanoscan.ident.refine import RefineResult
from nanoscan.ident.refine import refine as _refine
from nanoscan.ident.subspace import (default_block_rows, fit_from_basis, min_points, signal_order, subspace_basis,
                                     subspace_fit)

INPUTS = ["u_x", "u_y"]
OUTPUTS = ["v_x", "v_y"]
#: Largest order "auto" tries: 16 pairs, twice the six modes plus the lag states of yong2009's chain.
MAX_AUTO_ORDER = 32
#: Coherence is clipped to [COH_MIN, COH_MAX] when it is turned into 1/sigma weights: the upper
#: bound caps the weight at a 1 % standard deviation (model error and nonlinearity, which the
#: coherence does not see, dominate below that), the lower one keeps weights finite.
COH_MIN, COH_MAX = 1e-3, 0.9999
#: A pair counts as a resonance below this damping ratio (the reduction keeps one such pair).
RESONANCE_DAMPING = 0.3
#: A pole counts as stable when its real part is below -STABLE_MARGIN w0 (w0: the fit's frequency
#: scale, the mean fitted angular frequency): slower than about 1e-6 of the band is an integrator.
STABLE_MARGIN = 1e-6
#: The first resonance must lie at or below this fraction of the sample rate (a quarter: the
#: loop's hold and delay make a mode above fs/4 uncontrollable by a design at that rate).
MAX_RESONANCE_FRACTION_OF_FS = 0.25


@dataclass(frozen=True)
class StateArrays:
    """A continuous state-space model as plain arrays, with the labels of a ``StateSpace``.

    What the model file and the figures need, without python-control: ``A`` (n, n) [1/s],
    ``B`` (n, m), ``C`` (p, n), ``D`` (p, m); ``input_labels`` / ``output_labels``; ``dt`` 0
    (continuous); ``nanoscan_meta`` the meta record (None: none). :meth:`to_ss` gives the
    python-control ``StateSpace``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    input_labels: tuple
    output_labels: tuple
    nanoscan_meta: dict | None = None
    dt: float = 0

    @property
    def ninputs(self) -> int:
        return self.B.shape[1]

    @property
    def noutputs(self) -> int:
        return self.C.shape[0]

    def to_ss(self):
        """Return the python-control ``StateSpace`` (with ``nanoscan_meta`` if set)."""
        import control as ct  # imported lazily: see the module docstring

        sys = ct.ss(self.A, self.B, self.C, self.D, inputs=list(self.input_labels), outputs=list(self.output_labels))
        if self.nanoscan_meta is not None:
            sys.nanoscan_meta = dict(self.nanoscan_meta)
        return sys


def state_arrays(md: ModalModel) -> StateArrays:
    """Return the 2x2 model (u_x, u_y -> v_x, v_y) of ``md`` as :class:`StateArrays` (rad/s)."""
    A, B, C, D = md.to_ss()
    return StateArrays(A, B, C, D, tuple(INPUTS), tuple(OUTPUTS))


@dataclass
class IdentResult:
    """Result of :func:`identify`.

    ``model`` is the final 2x2 continuous ``StateSpace`` (refined unless ``refine=False``),
    ``subspace_model`` the subspace fit alone (both built on first use, from ``modal`` and
    ``subspace_modal``). ``poles_hz`` / ``damping`` belong to ``model``,
    ``subspace_poles_hz`` / ``subspace_damping`` to ``subspace_model``: one entry per pole
    (complex pairs once, by their positive-frequency member; real poles have damping 1),
    sorted by frequency. ``fit_percent`` and ``rel_error`` are dicts over channels
    'xx', 'xy', 'yx', 'yy' on the fitted band (definitions in :func:`fit_metrics`).
    ``first_resonance_hz`` is {"x": f, "y": f}: per direct channel, the frequency [Hz] of the
    lightly damped pair with the largest modal peak (the one :func:`reduce_to_design` keeps).
    """

    singular_values: np.ndarray
    order: int
    poles_hz: np.ndarray
    damping: np.ndarray
    subspace_poles_hz: np.ndarray
    subspace_damping: np.ndarray
    fit_percent: dict
    rel_error: dict
    subspace_fit_percent: dict
    subspace_rel_error: dict
    fmin_hz: float
    fmax_hz: float
    weight: str
    refined: bool
    warnings: list = field(default_factory=list)
    modal: ModalModel | None = None
    subspace_modal: ModalModel | None = None
    order_errors: dict = field(default_factory=dict)
    block_rows: int = 0
    refine_cost: tuple = ()
    first_resonance_hz: dict = field(default_factory=dict)
    fs_hz: float | None = None

    @cached_property
    def model(self):
        """The final 2x2 continuous python-control ``StateSpace`` (of ``modal``)."""
        return state_arrays(self.modal).to_ss()

    @cached_property
    def subspace_model(self):
        """The subspace fit's 2x2 continuous python-control ``StateSpace`` (of ``subspace_modal``)."""
        return state_arrays(self.subspace_modal).to_ss()


def modal_poles(md: ModalModel) -> tuple[np.ndarray, np.ndarray]:
    """Return (freq_hz, damping) of the model's poles, one per pair, sorted by frequency.

    Parameters
    ----------
    md : ModalModel
        A model in normalized modal form.

    Returns
    -------
    freq_hz : ndarray
        Natural frequencies [Hz]: pairs once (by their positive-frequency member), then real poles.
    damping : ndarray
        Damping ratios [-] (1 for real poles), in the order of ``freq_hz``.
    """
    lam = np.concatenate([md.lam, md.lam_r.astype(complex)]) * md.w0
    wn = np.abs(lam)
    zeta = np.where(wn > 0, -lam.real / np.where(wn > 0, wn, 1.0), 1.0)
    order = np.argsort(wn)
    return wn[order] / (2 * np.pi), zeta[order]


def first_resonances(md: ModalModel) -> dict:
    """Return {"x": f, "y": f}: each direct channel's dominant lightly damped pair [Hz], or None.

    Parameters
    ----------
    md : ModalModel
        A 2x2 model in normalized modal form.

    Returns
    -------
    dict
        Per axis, the natural frequency [Hz] of the pair with damping below
        :data:`RESONANCE_DAMPING` whose modal peak |r| / |Re lam| in G_aa is largest (the pair
        :func:`reduce_to_design` keeps); None where G_aa has no such pair.
    """
    wn = np.abs(md.lam)
    light = -md.lam.real < RESONANCE_DAMPING * wn
    out = {}
    for a, ax in enumerate(AXES):
        peak = np.abs(md.c[a] * md.b[:, a]) / np.maximum(-md.lam.real, 1e-300)
        peak = np.where(light, peak, -np.inf)
        out[ax] = float(wn[int(np.argmax(peak))] * md.w0 / (2 * np.pi)) if np.any(light) else None
    return out


def fit_metrics(G_model: np.ndarray, G: np.ndarray) -> tuple[dict, dict]:
    """Return (fit_percent, rel_error) dicts over the channels xx, xy, yx, yy.

    fit_percent = 100 (1 - ||G_hat - G|| / ||G - mean(G)||) (the normalized root-mean-square
    fit of MATLAB's ``compare``, over complex points); rel_error = ||G_hat - G|| / ||G||.

    Parameters
    ----------
    G_model : ndarray, shape (K, 2, 2)
        Model response [V/V] at the data's frequencies.
    G : ndarray, shape (K, 2, 2)
        Measured response [V/V].

    Returns
    -------
    fit_percent : dict
        {channel: fit [%]} (NaN for a constant channel).
    rel_error : dict
        {channel: relative error [-]} (NaN for an all-zero channel).
    """
    fit, rel = {}, {}
    for ab in CHANNELS:
        a, b = INDEX[ab]
        g, gh = G[:, a, b], G_model[:, a, b]
        e = np.linalg.norm(gh - g)
        den_fit = np.linalg.norm(g - np.mean(g))
        den_rel = np.linalg.norm(g)
        fit[ab] = float(100.0 * (1.0 - e / den_fit)) if den_fit > 0 else float("nan")
        rel[ab] = float(e / den_rel) if den_rel > 0 else float("nan")
    return fit, rel


def coherence_weights(G: np.ndarray, coh: np.ndarray) -> np.ndarray:
    """Return 1/sigma weights (K, 2, 2) from the FRF and its coherence, scaled to max 1.

    For one-at-a-time excitation (ordinary coherence per channel) the H1 estimate's standard
    deviation is sigma_ab ~ |G_ab| sqrt((1 - g2) / g2) (Bendat & Piersol, 9.3); when both
    columns of an output carry the same (multiple) coherence, |G_ab| is replaced by the rms
    over the inputs of that output (its noise does not depend on which input is read).
    The number of averages is common to all points and drops out of the weights.

    Parameters
    ----------
    G : ndarray, shape (K, 2, 2)
        The FRF [V/V].
    coh : ndarray, shape (K, 2, 2)
        Its coherence [-], in [0, 1].

    Returns
    -------
    ndarray, shape (K, 2, 2)
        Weights [-], largest 1.

    Raises
    ------
    ConfigError
        The coherence is (nearly) zero everywhere: the data carry no response to weight.
    """
    if not np.any(coh >= COH_MIN):
        raise ConfigError(f"weight='coherence': the coherence is below {COH_MIN:g} at every point "
                          f"(largest {float(np.max(coh)):.3g}); the FRF carries no measured response to weight")
    g2 = np.clip(coh, COH_MIN, COH_MAX)
    mag = np.abs(G).copy()
    for a in range(2):
        if np.array_equal(coh[:, a, 0], coh[:, a, 1]):
            mag[:, a, :] = np.sqrt(np.mean(np.abs(G[:, a, :]) ** 2, axis=1))[:, None]
    tiny = 1e-12 * np.max(mag)
    sigma = np.maximum(mag, tiny) * np.sqrt((1.0 - g2) / g2)
    W = 1.0 / sigma
    return W / np.max(W)


def max_order_for(points: int) -> int:
    """Return the largest order the subspace step supports with ``points`` frequency points."""
    n = 0
    while min_points(default_block_rows(n + 1)) <= points and 2 * points * 2 >= (n + 1) + 2:
        n += 1
    return n


def fs_hz_of(frf: FRF) -> float | None:
    """Return the sample rate [Hz] an FRF was measured at, from its meta or comments, or None.

    ``frf.meta["fs_hz"]`` (set by :func:`~nanoscan.ident.estimate_frf` and
    :func:`~nanoscan.ident.frf_experiment`) or a comment line ``fs_hz: <number>`` (as
    ``measure-frf`` and ``frf-from-logs`` write them).
    """
    cands = [frf.meta.get("fs_hz")]
    cands += [c.split(":", 1)[1] for c in frf.meta.get("comments", ()) if isinstance(c, str)
              and c.split(":", 1)[0].strip() == "fs_hz" and ":" in c]
    for v in cands:
        try:
            v = float(json.loads(v) if isinstance(v, str) else v)
        except (TypeError, ValueError):
            continue
        if np.isfinite(v) and v > 0:
            return v
    return None


def _band_edges(f, fmin_hz, fmax_hz, fmin, fmax) -> tuple[float, float]:
    """Return the fit band [Hz] from the new (``fmin_hz``) or old (``fmin``) keywords."""
    for new, old, name in ((fmin_hz, fmin, "fmin"), (fmax_hz, fmax, "fmax")):
        if new is not None and old is not None and float(new) != float(old):
            raise ConfigError(f"{name}_hz and {name} (its old name) disagree: {new} and {old}; give one")
    lo = fmin_hz if fmin_hz is not None else fmin
    hi = fmax_hz if fmax_hz is not None else fmax
    lo = f[0] if lo is None else float(lo)
    hi = f[-1] if hi is None else float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo < 0 or hi <= lo:
        raise ConfigError(f"fmin, fmax must satisfy 0 <= fmin < fmax; got fmin={lo}, fmax={hi}")
    return lo, hi


def _check_data(G, K, lo, hi) -> None:
    need = min_points(default_block_rows(1))
    if K < need:
        raise ConfigError(f"frf has {K} frequency points in [{lo:g}, {hi:g}] Hz; identify needs at least {need}")
    for ab in CHANNELS:
        a, b = INDEX[ab]
        if not np.any(G[:, a, b] != 0):
            raise ConfigError(f"channel G_{ab} is zero at every frequency in [{lo:g}, {hi:g}] Hz; "
                              "identify needs a measured response in all four channels")


#: Peak memory of the subspace step per frequency point and block row [bytes], for a 2x2 FRF: the
#: complex data matrices Y and U (q*2 x 2K each, with their broadcast temporaries) and the real
#: stacked matrix and its transposed copy for the QR (4q x 4K each). Measured with tracemalloc:
#: 405 bytes (K = 5,000 and 20,000; q = 10 and 33); 512 leaves room for LAPACK's workspace.
SUBSPACE_BYTES_PER_POINT_ROW = 512


def _check_order(order, max_order, block_rows, K, lo, hi) -> int:
    """Validate order / max_order / block_rows; return the largest order to try (or the order)."""
    nmax = max_order_for(K)
    if order == "auto":
        mo = MAX_AUTO_ORDER if max_order is None else int(max_order)
        if mo < 1:
            raise ConfigError(f"max_order must be >= 1; got {mo}")
        mo = min(mo, nmax)
    else:
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
            raise ConfigError(f"order must be a positive integer or 'auto'; got {order!r}")
        if order < 1 or order > nmax:
            raise ConfigError(f"order must be in [1, {nmax}] for {K} frequency points in "
                              f"[{lo:g}, {hi:g}] Hz; got {order}")
        mo = int(order)
    if block_rows is not None:
        if isinstance(block_rows, bool) or not isinstance(block_rows, (int, np.integer)) or block_rows < 2:
            raise ConfigError(f"block_rows must be an integer >= 2; got {block_rows!r}")
        if min_points(block_rows) > K:
            raise ConfigError(f"block_rows must be <= {K} for {K} frequency points; got {block_rows}")
        if block_rows <= mo:
            raise ConfigError(f"block_rows must exceed the {'max_order' if order == 'auto' else 'order'} "
                              f"{mo} (q > n); got {block_rows}")
    return mo


def _weights(G, coh, weight) -> np.ndarray:
    if weight == "coherence":
        if coh is None:
            raise ConfigError("weight='coherence' needs an FRF with coherence (coh_ab columns); this one has none")
        return coherence_weights(G, coh)
    return np.ones(G.shape)


def _channel_errors(md: ModalModel, s, G) -> np.ndarray:
    return (np.linalg.norm(md.frf(s) - G, axis=0) / np.linalg.norm(G, axis=0)).ravel()


def _choose_order(trials: dict, G, s) -> tuple[int, dict]:
    """Return (order, {n: worst-channel ratio}) by the "auto" rule over briefly refined candidates.

    Every channel within 10 % (+1e-9) of its best error over the candidates; if no candidate
    is, the one whose worst channel is closest to its best.
    """
    errs = {n: _channel_errors(rr.model, s, G) for n, (_, rr) in trials.items()}
    best = np.min(list(errs.values()), axis=0)
    ok = [n for n in trials if np.all(errs[n] <= 1.1 * best + 1e-9)]
    ratio = {n: float(np.max((errs[n] + 1e-9) / (best + 1e-9))) for n in trials}
    return (min(ok) if ok else min(trials, key=lambda n: ratio[n])), ratio


def _fit_auto(omega, G, W, mo, block_rows, refine):
    """Return (subspace fit, refinement or None, order_errors) for ``order="auto"``.

    n_sv = the singular values over the noise floor; with ``refine``, the candidates n_sv,
    n_sv + 2, ..., n_sv + 8 (the lag of the measurement chain needs states that the noise hides
    in the singular values) are each refined briefly (10 LM iterations), :func:`_choose_order`
    picks one, and that one's refinement is continued (40 more). One QR and SVD serve all.
    """
    basis = subspace_basis(omega, G, W=W, block_rows=block_rows or (mo + 1))
    n_sv = signal_order(basis.singular_values, mo)
    if not refine:
        sf = fit_from_basis(basis, n_sv, G, W)
        return sf, None, dict(sf.order_errors)
    trials = {}
    orders = [n for n in range(n_sv, n_sv + 9, 2) if n <= mo]
    with progress.task("order search", total=len(orders), unit="orders") as t:
        for n in orders:
            t.note(f"order {n}")
            sfn = fit_from_basis(basis, n, G, W)
            trials[n] = (sfn, _refine(sfn.model, basis.s, G, W, max_iter=10))
            t.advance()
    n_pick, order_errors = _choose_order(trials, G, basis.s)
    sf, rr0 = trials[n_pick]
    sf.order_errors = order_errors
    with progress.task(f"refine order {n_pick}"):
        rr = _refine(rr0.model, basis.s, G, W)
    rr = RefineResult(rr.model, rr0.cost_initial, rr.cost_final, rr0.nfev + rr.nfev, rr.message,
                      rr0.reflected + rr.reflected)
    return sf, rr, order_errors


def _fit_fixed(omega, G, W, order, block_rows, refine, nmax):
    """Return (subspace fit, refinement or None, order_errors, warnings) for a given order."""
    sf = subspace_fit(omega, G, order=order, W=W, block_rows=block_rows)
    notes = []
    n_sig = signal_order(sf.singular_values, nmax)
    if order > n_sig + 8:
        notes.append(f"order {order} is far above the {n_sig} singular values over the noise floor: "
                     f"the extra states fit noise (try --order auto, or an order near {n_sig})")
    rr = _refine(sf.model, 1j * omega / sf.w0, G, W) if refine else None
    return sf, rr, dict(sf.order_errors), notes


def _refine_notes(rr) -> list:
    if rr is None:
        return []
    notes = []
    if rr.reflected:
        notes.append(f"refinement: {rr.reflected} unstable pole(s) reflected into the left half plane")
    if rr.cost_initial > 0 and rr.cost_final >= rr.cost_initial:
        notes.append("refinement did not lower the weighted cost; the subspace model is kept")
    return notes


def check_model(md: ModalModel, fmin_hz: float, fmax_hz: float, fs_hz: float | None = None) -> dict:
    """Return the first resonances of an identified model after checking it is fit for design.

    Parameters
    ----------
    md : ModalModel
        The identified model (after the reflection of unstable poles).
    fmin_hz, fmax_hz : float
        The fitted band [Hz].
    fs_hz : float, optional
        The loop's sample rate [Hz]; None skips the fs/4 check.

    Returns
    -------
    dict
        :func:`first_resonances` of ``md``, {"x": f, "y": f} [Hz].

    Raises
    ------
    ConfigError
        The model is not stable after reflection (a pole on the imaginary axis or not finite);
        a direct channel has no lightly damped resonance in the band; a first resonance lies
        above fs/4. One line naming the problem and the value.
    """
    lam = md.poles()
    bad = ~(np.isfinite(lam) & (lam.real < -STABLE_MARGIN * md.w0))
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ConfigError(f"the identified model is not stable after reflection: pole at "
                          f"{abs(lam[k]) / (2 * np.pi):.6g} Hz has real part {lam[k].real:.3g} rad/s "
                          f"(needs < {-STABLE_MARGIN * md.w0:.3g}); the FRF looks like an integrator or an undamped mode")
    res = first_resonances(md)
    for ax, f1 in res.items():
        if f1 is None or not fmin_hz <= f1 <= fmax_hz:
            where = "has no lightly damped pair" if f1 is None else f"has its largest peak at {f1:.6g} Hz"
            raise ConfigError(f"the FRF has no resonance of G_{ax}{ax} in its band [{fmin_hz:g}, {fmax_hz:g}] Hz: "
                              f"the identified model {where} (damping < {RESONANCE_DAMPING}); "
                              "measure a band that holds the first resonance")
        if fs_hz is not None and f1 > MAX_RESONANCE_FRACTION_OF_FS * fs_hz:
            raise ConfigError(f"the first resonance of G_{ax}{ax} at {f1:.6g} Hz is above fs/4 = "
                              f"{MAX_RESONANCE_FRACTION_OF_FS * fs_hz:.6g} Hz (fs_hz {fs_hz:g}); a loop at this "
                              "sample rate cannot control it: measure at a higher rate or check the FRF's frequencies")
    return res


def _fit_data(frf, weight, band):
    """Return (fmin, fmax [Hz], f, G, W): the checked points of the fit band and their weights."""
    if not isinstance(frf, FRF):
        raise ArgumentTypeError(f"frf must be an nanoscan.ident.FRF; got {type(frf).__name__}")
    if weight not in ("none", "coherence"):
        raise ConfigError(f"weight must be 'none' or 'coherence'; got {weight!r}")
    lo, hi = _band_edges(frf.freq_hz, *band)
    sel = (frf.freq_hz >= lo) & (frf.freq_hz <= hi)
    f, G = frf.freq_hz[sel], frf.G[sel]
    _check_data(G, f.size, lo, hi)
    return lo, hi, f, G, _weights(G, None if frf.coherence is None else frf.coherence[sel], weight)


def identify(frf: FRF, *, order="auto", fmin_hz=None, fmax_hz=None, weight="none", refine=True,
             block_rows=None, max_order=None, fs_hz=None, fmin=None, fmax=None) -> IdentResult:
    """Return the :class:`IdentResult` of a 2x2 FRF fitted by frequency-domain subspace + LM.

    Parameters
    ----------
    frf : FRF
        The measured 2x2 frequency response (``G[k, a, b] = v_a / u_b`` [V/V]).
    order : int or "auto"
        Model order (number of states). ``"auto"``: n_sv = the number of singular values
        above the noise floor (:func:`nanoscan.ident.subspace.signal_order`); then, with
        ``refine``, the orders n_sv, n_sv + 2, ..., n_sv + 8 are refined briefly (10 LM
        iterations) and the smallest whose relative error ||G_hat - G|| / ||G|| is, in every
        channel, within 10 % (+1e-9) of that channel's best over the candidates is kept (if
        none is, the one with the smallest worst-channel ratio) and refined fully.
        ``order_errors`` holds, per candidate, that worst-channel ratio.
    fmin_hz, fmax_hz : float, optional
        Fit band [Hz]; default: all points. ``fmin`` / ``fmax`` are their old names.
    weight : {"none", "coherence"}
        Least-squares weights: uniform, or 1/sigma from the coherence.
    refine : bool
        Follow the subspace fit by the Levenberg-Marquardt refinement in modal form.
    block_rows : int, optional
        Number of block rows q of the subspace data matrices (default n + max(5, n // 2);
        for "auto", max_order + 1).
    max_order : int, optional
        Largest order tried by "auto" (default 32, or what the data supports).
    fs_hz : float, optional
        Sample rate [Hz] of the loop the model is for; default the FRF's own
        (:func:`fs_hz_of`), if it records one. The first resonance must lie at or below fs/4.

    Returns
    -------
    IdentResult
        The refined and the subspace model, poles, fit figures, first resonances, warnings.

    Raises
    ------
    TypeError
        ``frf`` is not an :class:`~nanoscan.formats.FRF`.
    ConfigError
        A bad argument (weight, band, order, block rows), too few points in the band, an
        all-zero channel, coherence weights without (or with all-zero) coherence, or a
        model unfit for design (:func:`check_model`: unstable after reflection, no
        resonance in the band, first resonance above fs/4). One line naming the value.
    """
    lo, hi, f, G, W = _fit_data(frf, weight, (fmin_hz, fmax_hz, fmin, fmax))
    mo = _check_order(order, max_order, block_rows, f.size, lo, hi)
    q = block_rows or (mo + 1 if order == "auto" else default_block_rows(mo))
    check_memory(SUBSPACE_BYTES_PER_POINT_ROW * q * f.size,
                 f"identify of {f.size} frequency points at {q} block rows")
    omega = 2 * np.pi * f
    if order == "auto":
        sf, rr, order_errors = _fit_auto(omega, G, W, mo, block_rows, refine)
        notes = []
    else:
        sf, rr, order_errors, notes = _fit_fixed(omega, G, W, order, block_rows, refine, max_order_for(f.size))
    warnings = list(sf.warnings) + notes + _refine_notes(rr)
    final = sf.model if rr is None else rr.model
    fs_hz = fs_hz_of(frf) if fs_hz is None else float(fs_hz)
    first = check_model(final, lo, hi, fs_hz)
    return _result(sf, final, rr, G, 1j * omega / sf.w0, f, weight, refine, warnings, order_errors, first, fs_hz)


def _result(sf, final, rr, G, s, f, weight, refine, warnings, order_errors, first, fs_hz) -> IdentResult:
    sub = sf.model
    fit_s, rel_s = fit_metrics(sub.frf(s), G)
    fit_f, rel_f = fit_metrics(final.frf(s), G)
    ph_s, z_s = modal_poles(sub)
    ph_f, z_f = modal_poles(final)
    return IdentResult(
        singular_values=sf.singular_values,
        order=sf.order, poles_hz=ph_f, damping=z_f, subspace_poles_hz=ph_s, subspace_damping=z_s,
        fit_percent=fit_f, rel_error=rel_f, subspace_fit_percent=fit_s, subspace_rel_error=rel_s,
        fmin_hz=float(f[0]), fmax_hz=float(f[-1]), weight=weight, refined=bool(refine),
        warnings=warnings, modal=final, subspace_modal=sub, order_errors=order_errors,
        block_rows=sf.block_rows, refine_cost=() if rr is None else (rr.cost_initial, rr.cost_final),
        first_resonance_hz=first, fs_hz=fs_hz,
    )


def _siso_modes(A, B, C, D):
    """Return (D, lam, r): SISO partial fractions G = D + sum r_i / (s - lam_i)."""
    ev, V = np.linalg.eig(A)
    Vi = np.linalg.inv(V)
    r = (C @ V).ravel() * (Vi @ B).ravel()
    return float(np.real(D).ravel()[0]), ev, r


def _reduce_axis(A, B, C, D, ax: str):
    """Return the 2nd-order design model of one direct channel (see :func:`reduce_to_design`)."""
    d0, lam, r = _siso_modes(A, B, C, D)
    wn = np.abs(lam)
    cand = (lam.imag > 0) & (-lam.real < RESONANCE_DAMPING * wn)
    if not np.any(cand):
        raise ConfigError(f"G_{ax}{ax} has no lightly damped resonance (zeta < {RESONANCE_DAMPING}) to keep")
    peak = np.where(cand, np.abs(r) / np.maximum(-lam.real, 1e-300 * wn + 1e-300), -np.inf)
    i = int(np.argmax(peak))
    li, ri = lam[i], r[i]
    dc = float(np.real(d0 - np.sum(r / lam)))  # G(0) = D - sum r_i / lam_i
    q = -2.0 * np.real(ri * np.conj(li))       # residual numerator constant of the pair
    a0 = abs(li) ** 2
    a1 = -2.0 * li.real
    Dr = dc - q / a0
    num = [Dr, 2.0 * ri.real + Dr * a1, q + Dr * a0]
    den = [1.0, a1, a0]
    k = np.sqrt(max(abs(ri), 1e-300) / 2.0)
    Ar = np.array([[li.real, li.imag], [-li.imag, li.real]])
    Br = np.array([[2.0 * k], [0.0]])
    Cr = np.array([[ri.real / k, ri.imag / k]])
    meta = {"num": [float(v) for v in num], "den": [float(v) for v in den],
            "freq_hz": float(abs(li) / (2 * np.pi)), "damping": float(-li.real / abs(li)),
            "dc_gain": dc, "method": "modal truncation with DC matching"}
    return StateArrays(Ar, Br, Cr, np.array([[Dr]], dtype=float), (f"u_{ax}",), (f"v_{ax}",), meta)


def reduce_to_design(model_or_result, *, order: int = 2) -> dict:
    """Return {"x": ss, "y": ss}: per-axis 2nd-order design models in the form of Eq. (2)/(3).

    For axis a, channel G_aa of the identified model is split into partial fractions; the
    first resonance (the lightly damped pair, zeta < 0.3, with the largest modal peak
    |r| / |Re lam|) is kept with its complex residue r, and the rest is replaced by the
    constant that keeps the DC gain (modal truncation with DC matching):

        G_r(s) = D_r + (2 Re(r) s - 2 Re(r conj(lam))) / (s^2 - 2 Re(lam) s + |lam|^2),
        D_r = G_aa(0) + 2 Re(r conj(lam)) / |lam|^2,

    i.e. (b2 s^2 + b1 s + b0) / (s^2 + a1 s + a0) as in Eq. (2)/(3): the complex residue
    keeps the measurement chain's phase lag at the resonance, D_r the static gain.

    Parameters
    ----------
    model_or_result : IdentResult or control.StateSpace or LTI or StateArrays
        The identified 2x2 continuous model (u_x, u_y [V] -> v_x, v_y [V]).
    order : int
        Order of the design models; only 2 (the form of Eq. (2)/(3)).

    Returns
    -------
    dict
        {"x": ss, "y": ss}: continuous SISO ``StateSpace`` models (input u_a [V], output
        v_a [V], time in s) in modal coordinates; ``.nanoscan_meta`` holds num, den,
        freq_hz [Hz], damping [-], dc_gain [V/V].

    Raises
    ------
    ConfigError
        ``order`` is not 2, the model is not a continuous 2x2 system, or a direct channel
        has no lightly damped resonance (zeta < 0.3).
    """
    return {ax: red.to_ss() for ax, red in design_model_arrays(model_or_result, order=order).items()}


def design_model_arrays(model_or_result, *, order: int = 2) -> dict:
    """Return {"x": StateArrays, "y": StateArrays}: :func:`reduce_to_design` as plain arrays.

    The same models (same numbers, ``nanoscan_meta`` included) without building python-control
    objects; python-control is imported only for a model that is neither an
    :class:`IdentResult` nor :class:`StateArrays`. Parameters and errors as
    :func:`reduce_to_design`.
    """
    if order != 2:
        raise ConfigError(f"order must be 2 (the form of Eq. (2)/(3)); got {order!r}")
    if isinstance(model_or_result, IdentResult) and model_or_result.modal is not None:
        sys = state_arrays(model_or_result.modal)
    elif isinstance(model_or_result, StateArrays):
        sys = model_or_result
    else:
        sys = model_or_result.model if isinstance(model_or_result, IdentResult) else model_or_result
        sys = _as_continuous_ss(sys)
    if sys.ninputs != 2 or sys.noutputs != 2:
        raise ConfigError(f"model must be a continuous 2x2 StateSpace; got {sys.noutputs}x{sys.ninputs}, dt={sys.dt}")
    A, B, C, D = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    return {ax: _reduce_axis(A, B[:, [a]], C[[a], :], D[[a]][:, [a]], ax) for a, ax in enumerate(AXES)}


def _as_continuous_ss(sys):
    """Return ``sys`` as a python-control ``StateSpace``; ConfigError unless continuous 2x2."""
    import control as ct  # imported lazily: see the module docstring

    if not isinstance(sys, ct.StateSpace):
        sys = ct.ss(sys)
    if sys.ninputs != 2 or sys.noutputs != 2 or sys.isdtime(strict=True):
        raise ConfigError(f"model must be a continuous 2x2 StateSpace; got {sys.noutputs}x{sys.ninputs}, dt={sys.dt}")
    return sys
