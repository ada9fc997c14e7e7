"""Identification of the 2x2 stage from its FRF: subspace fit, LM refinement, fit figures,
and the reduction to the per-axis 2nd-order design models of Eq. (2)/(3).

See docs/identification.md for the method and the order rule.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nanoscan.ident.frf_io import CHANNELS, FRF, _INDEX
from nanoscan.ident.modal import ModalModel
from nanoscan.ident.refine import refine as _refine
from nanoscan.ident.subspace import default_block_rows, min_points, signal_order, subspace_fit, subspace_fits

INPUTS = ["u_x", "u_y"]
OUTPUTS = ["v_x", "v_y"]
MAX_AUTO_ORDER = 32
#: Coherence is clipped to [COH_MIN, COH_MAX] when it is turned into 1/sigma weights: the upper
#: bound caps the weight at a 1 % standard deviation (model error and nonlinearity, which the
#: coherence does not see, dominate below that), the lower one keeps weights finite.
COH_MIN, COH_MAX = 1e-3, 0.9999


@dataclass
class IdentResult:
    """Result of :func:`identify`.

    ``model`` is the final 2x2 continuous ``StateSpace`` (refined unless ``refine=False``),
    ``subspace_model`` the subspace fit alone. ``poles_hz`` / ``damping`` belong to ``model``,
    ``subspace_poles_hz`` / ``subspace_damping`` to ``subspace_model``: one entry per pole
    (complex pairs once, by their positive-frequency member; real poles have damping 1),
    sorted by frequency. ``fit_percent`` and ``rel_error`` are dicts over channels
    'xx', 'xy', 'yx', 'yy' on the fitted band (definitions in :func:`fit_metrics`).
    """

    model: object
    subspace_model: object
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


def _to_ss(md: ModalModel):
    import control as ct

    A, B, C, D = md.to_ss()
    return ct.ss(A, B, C, D, inputs=INPUTS, outputs=OUTPUTS)


def modal_poles(md: ModalModel) -> tuple[np.ndarray, np.ndarray]:
    """Return (freq_hz, damping) of the model's poles, one per pair, sorted by frequency."""
    lam = np.concatenate([md.lam, md.lam_r.astype(complex)]) * md.w0
    wn = np.abs(lam)
    zeta = np.where(wn > 0, -lam.real / np.where(wn > 0, wn, 1.0), 1.0)
    order = np.argsort(wn)
    return wn[order] / (2 * np.pi), zeta[order]


def fit_metrics(G_model: np.ndarray, G: np.ndarray) -> tuple[dict, dict]:
    """Return (fit_percent, rel_error) dicts over the channels xx, xy, yx, yy.

    fit_percent = 100 (1 - ||G_hat - G|| / ||G - mean(G)||) (the normalized root-mean-square
    fit of MATLAB's ``compare``, over complex points); rel_error = ||G_hat - G|| / ||G||.
    """
    fit, rel = {}, {}
    for ab in CHANNELS:
        a, b = _INDEX[ab]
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
    """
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


def identify(frf: FRF, *, order="auto", fmin=None, fmax=None, weight="none", refine=True,
             block_rows=None, max_order=None) -> IdentResult:
    """Return the :class:`IdentResult` of a 2x2 FRF fitted by frequency-domain subspace + LM.

    Parameters
    ----------
    frf : FRF
        The measured 2x2 frequency response (``G[k, a, b] = v_a / u_b``).
    order : int or "auto"
        Model order (number of states). ``"auto"``: n_sv = the number of singular values
        above the noise floor (:func:`nanoscan.ident.subspace.signal_order`); then, with
        ``refine``, the orders n_sv, n_sv + 2, ..., n_sv + 8 are refined briefly (10 LM
        iterations) and the smallest whose relative error ||G_hat - G|| / ||G|| is, in every
        channel, within 10 % (+1e-9) of that channel's best over the candidates is kept (if
        none is, the one with the smallest worst-channel ratio) and refined fully.
        ``order_errors`` holds, per candidate, that worst-channel ratio.
    fmin, fmax : float, optional
        Fit band [Hz]; default: all points.
    weight : {"none", "coherence"}
        Least-squares weights: uniform, or 1/sigma from the coherence.
    refine : bool
        Follow the subspace fit by the Levenberg-Marquardt refinement in modal form.
    block_rows : int, optional
        Number of block rows q of the subspace data matrices (default n + max(5, n // 2);
        for "auto", max_order + 1).
    max_order : int, optional
        Largest order tried by "auto" (default 32, or what the data supports).
    """
    if not isinstance(frf, FRF):
        raise TypeError(f"frf must be an nanoscan.ident.FRF; got {type(frf).__name__}")
    if weight not in ("none", "coherence"):
        raise ValueError(f"weight must be 'none' or 'coherence'; got {weight!r}")
    f = frf.freq_hz
    lo = f[0] if fmin is None else float(fmin)
    hi = f[-1] if fmax is None else float(fmax)
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo < 0 or hi <= lo:
        raise ValueError(f"fmin, fmax must satisfy 0 <= fmin < fmax; got fmin={lo}, fmax={hi}")
    sel = (f >= lo) & (f <= hi)
    K = int(sel.sum())
    G = frf.G[sel]
    f = f[sel]
    need = min_points(default_block_rows(1))
    if K < need:
        raise ValueError(f"frf has {K} frequency points in [{lo:g}, {hi:g}] Hz; identify needs at least {need}")
    for ab in CHANNELS:
        a, b = _INDEX[ab]
        if not np.any(G[:, a, b] != 0):
            raise ValueError(f"channel G_{ab} is zero at every frequency in [{lo:g}, {hi:g}] Hz; "
                             "identify needs a measured response in all four channels")
    nmax = max_order_for(K)
    if order == "auto":
        mo = MAX_AUTO_ORDER if max_order is None else int(max_order)
        if mo < 1:
            raise ValueError(f"max_order must be >= 1; got {mo}")
        mo = min(mo, nmax)
    else:
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
            raise ValueError(f"order must be a positive integer or 'auto'; got {order!r}")
        if order < 1 or order > nmax:
            raise ValueError(f"order must be in [1, {nmax}] for {K} frequency points in "
                             f"[{lo:g}, {hi:g}] Hz; got {order}")
    if block_rows is not None:
        if isinstance(block_rows, bool) or not isinstance(block_rows, (int, np.integer)) or block_rows < 2:
            raise ValueError(f"block_rows must be an integer >= 2; got {block_rows!r}")
        if min_points(block_rows) > K:
            raise ValueError(f"block_rows must be <= {K} for {K} frequency points; got {block_rows}")
        n_req = mo if order == "auto" else order
        if block_rows <= n_req:
            raise ValueError(f"block_rows must exceed the {'max_order' if order == 'auto' else 'order'} "
                             f"{n_req} (q > n); got {block_rows}")
    if weight == "coherence":
        if frf.coherence is None:
            raise ValueError("weight='coherence' needs an FRF with coherence (coh_ab columns); this one has none")
        W = coherence_weights(G, frf.coherence[sel])
    else:
        W = np.ones(G.shape)
    omega = 2 * np.pi * f
    warnings: list[str] = []
    sf = subspace_fit(omega, G, order=order, W=W, block_rows=block_rows, max_order=mo if order == "auto" else None)
    s = 1j * omega / sf.w0
    order_errors = dict(sf.order_errors)
    if order == "auto" and refine:
        # Candidates n_sv, n_sv + 2, ..., n_sv + 8: the lag of the measurement chain needs states
        # that the noise hides in the singular values; a short refinement of each shows them.
        q = sf.block_rows
        cands = [n for n in range(sf.order, sf.order + 9, 2) if n <= mo]
        trials = {}
        fits = subspace_fits(omega, G, cands, W=W, w0=sf.w0, block_rows=q)
        for n in cands:
            sfn = fits[n]
            rr = _refine(sfn.model, s, G, W, max_iter=10)
            trials[n] = (sfn, rr)
            order_errors[n] = (np.linalg.norm(rr.model.frf(s) - G, axis=0) / np.linalg.norm(G, axis=0)).ravel()
        # Every channel within 10 % (+1e-9) of its best error over the candidates; if no
        # candidate is, the one whose worst channel is closest to its best.
        best = np.min([order_errors[n] for n in cands], axis=0)
        ok = [n for n in cands if np.all(order_errors[n] <= 1.1 * best + 1e-9)]
        for n in cands:
            order_errors[n] = float(np.max((order_errors[n] + 1e-9) / (best + 1e-9)))
        n_pick = min(ok) if ok else min(cands, key=lambda n: order_errors[n])
        sf, rr0 = trials[n_pick]
        sf.order_errors = order_errors
        warnings += sf.warnings
        sub = sf.model
        rr = _refine(rr0.model, s, G, W)
        rr = type(rr)(rr.model, rr0.cost_initial, rr.cost_final, rr0.nfev + rr.nfev, rr.message,
                      rr0.reflected + rr.reflected)
    else:
        warnings += sf.warnings
        n_sig = signal_order(sf.singular_values, nmax)
        if order > n_sig + 8:
            warnings.append(f"order {order} is far above the {n_sig} singular values over the noise floor: "
                            f"the extra states fit noise (try --order auto, or an order near {n_sig})")
        sub = sf.model
        rr = _refine(sub, s, G, W) if refine else None
    final = sub
    cost = ()
    if rr is not None:
        final = rr.model
        cost = (rr.cost_initial, rr.cost_final)
        if rr.reflected:
            warnings.append(f"refinement: {rr.reflected} unstable pole(s) reflected into the left half plane")
        if rr.cost_initial > 0 and rr.cost_final >= rr.cost_initial:
            warnings.append("refinement did not lower the weighted cost; the subspace model is kept")
    fit_s, rel_s = fit_metrics(sub.frf(s), G)
    fit_f, rel_f = fit_metrics(final.frf(s), G)
    ph_s, z_s = modal_poles(sub)
    ph_f, z_f = modal_poles(final)
    return IdentResult(
        model=_to_ss(final), subspace_model=_to_ss(sub), singular_values=sf.singular_values,
        order=sf.order, poles_hz=ph_f, damping=z_f, subspace_poles_hz=ph_s, subspace_damping=z_s,
        fit_percent=fit_f, rel_error=rel_f, subspace_fit_percent=fit_s, subspace_rel_error=rel_s,
        fmin_hz=float(f[0]), fmax_hz=float(f[-1]), weight=weight, refined=bool(refine),
        warnings=warnings, modal=final, subspace_modal=sub, order_errors=order_errors,
        block_rows=sf.block_rows, refine_cost=cost,
    )


def _siso_modes(A, B, C, D):
    """Return (D, lam, r): SISO partial fractions G = D + sum r_i / (s - lam_i)."""
    ev, V = np.linalg.eig(A)
    Vi = np.linalg.inv(V)
    r = (C @ V).ravel() * (Vi @ B).ravel()
    return float(np.real(D).ravel()[0]), ev, r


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
    Each model is a continuous SISO ``StateSpace`` (input u_a, output v_a) in modal
    coordinates; ``.nanoscan_meta`` holds num, den, freq_hz, damping, dc_gain.
    """
    import control as ct

    if order != 2:
        raise ValueError(f"order must be 2 (the form of Eq. (2)/(3)); got {order!r}")
    sys = model_or_result.model if isinstance(model_or_result, IdentResult) else model_or_result
    if not isinstance(sys, ct.StateSpace):
        sys = ct.ss(sys)
    if sys.ninputs != 2 or sys.noutputs != 2 or sys.isdtime(strict=True):
        raise ValueError(f"model must be a continuous 2x2 StateSpace; got {sys.noutputs}x{sys.ninputs}, dt={sys.dt}")
    out = {}
    A = np.asarray(sys.A)
    for a, ax in enumerate(("x", "y")):
        B = np.asarray(sys.B)[:, [a]]
        C = np.asarray(sys.C)[[a], :]
        D = np.asarray(sys.D)[[a]][:, [a]]
        d0, lam, r = _siso_modes(A, B, C, D)
        wn = np.abs(lam)
        cand = (lam.imag > 0) & (-lam.real < 0.3 * wn)
        if not np.any(cand):
            raise ValueError(f"G_{ax}{ax} has no lightly damped resonance (zeta < 0.3) to keep")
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
        red = ct.ss(Ar, Br, Cr, [[Dr]], inputs=[f"u_{ax}"], outputs=[f"v_{ax}"])
        red.nanoscan_meta = {"num": [float(v) for v in num], "den": [float(v) for v in den],
                             "freq_hz": float(abs(li) / (2 * np.pi)), "damping": float(-li.real / abs(li)),
                             "dc_gain": dc, "method": "modal truncation with DC matching"}
        out[ax] = red
    return out
