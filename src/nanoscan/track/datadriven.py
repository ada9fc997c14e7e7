"""Data-driven learning beyond the model's band: a per-harmonic plant estimate updated every iteration.

Frequency-domain ILC in the manner of the model-free / iterative-inversion learners (Kim & Zou
2013, "A modeling-free inversion-based iterative feedforward control for piezoactuators", IEEE/ASME
T-Mech 18(6); Bolder, Kleinendorst & Oomen 2018, "Data-driven multivariable ILC: enhanced
performance by eliminating L and Q filters", Int. J. Robust Nonlinear Control 28(12)): the learner
estimates the loop's 2x2 response H_k at each line-rate harmonic from its own iterations and learns
with its inverse. Between two scans the correction changed by dC_k and the measured error (the
sensor against the aim, never the true position) by dE_k = -H_k dC_k + noise. Each row h_r of H_k
is estimated by recursive least squares (complex RLS) from these pairs, starting from the model
(prior covariance s_r^2 I, s_r = delta(f) ||H_model row r||, delta the model's relative error
bound of the inverse's band). The posterior covariance P_r says how well the estimate is known
**in the direction the next update takes**: for the candidate step dC = beta H_est^-1 E the
relative uncertainty of the predicted change is

    u_k = sqrt(sum_r dC^T P_r conj(dC)) / ||H_est dC||.

Where 2 u_k <= ``CONFIDENT`` the step removes at least half of what it aims at even at two
standard deviations, and the harmonic is learned with Q = 1 and L = beta H_est^-1 ("confident").
Elsewhere the model's robust learner (its Q filter, L = beta H_model^-1) is kept in the flat
part of the model's learning band; beyond the band the learner takes a cautious probing step (gain
``PROBE`` x beta with the current estimate) that excites the harmonic so the next estimate knows
it; in the roll-off between, the two are blended by Q. The noise variance of E_k comes from the data too: the harmonics of the even and of the odd
lines differ by noise only (var E = |E_even - E_odd|^2 / 4), averaged over neighbouring harmonics.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONFIDENT = 0.5        # 2 u_k (two standard deviations of the relative uncertainty) at most this
PROBE = 0.5            # beyond the model's band, an unconfident harmonic steps with PROBE x beta
DELTA_MIN, DELTA_MAX = 0.2, 2.0   # the prior's relative spread: at least 20 %, at most 200 % of the model
NOISE_SPAN = 3         # noise variance averaged over +-3 neighbouring harmonics


@dataclass
class PlantEstimate:
    """The per-harmonic estimate of the loop's response (mutable: updated in place each iteration).

    Attributes
    ----------
    H : (K, 2, 2) complex ndarray
        Estimated response from the correction to the sensor error [V/V].
    P : (K, 2, 2, 2) complex ndarray
        Posterior covariance of each row of H (index 1: the row).
    updates : int
        Iteration pairs seen.
    """

    H: np.ndarray
    P: np.ndarray
    updates: int = 0


def prior(H_model: np.ndarray, delta: np.ndarray) -> PlantEstimate:
    """Return the :class:`PlantEstimate` before any data: the model, with spread ``delta`` (K,) relative.

    Parameters
    ----------
    H_model : (K, 2, 2) complex array
        The model's response at the harmonics.
    delta : (K,) array
        Relative error bound of the model there (clipped to [0.2, 2]; inf -> 2).

    Returns
    -------
    PlantEstimate
    """
    d = np.clip(np.nan_to_num(np.asarray(delta, float), nan=DELTA_MAX, posinf=DELTA_MAX), DELTA_MIN, DELTA_MAX)
    s2 = (d[:, None] * np.linalg.norm(H_model, axis=2)) ** 2            # (K, 2): per row
    P = s2[:, :, None, None] * np.eye(2)[None, None]
    return PlantEstimate(H=np.array(H_model, dtype=complex), P=P.astype(complex))


def update(est: PlantEstimate, dC: np.ndarray, dE: np.ndarray, noise_var: np.ndarray) -> None:
    """Update ``est`` in place with one iteration pair: dE (K, 2) = -H dC (K, 2) + noise (variance (K, 2) each side).

    Complex recursive least squares per row r: y = -dE_r = a^T h_r with a = dC,
    gain k = P conj(a) / (n + a^T P conj(a)), h_r += k (y - a^T h_r), P -= k a^T P,
    n = 2 x the noise variance of E (the difference of two noisy iterations).
    """
    a = np.asarray(dC, dtype=complex)                                    # (K, 2)
    for r in range(2):
        P = est.P[:, r]                                                  # (K, 2, 2)
        Pa = P @ np.conj(a)[:, :, None]                                  # (K, 2, 1)
        s = np.real(a[:, None, :] @ Pa)[:, 0, 0] + 2.0 * noise_var[:, r]
        gain = Pa[:, :, 0] / np.maximum(s, 1e-300)[:, None]             # (K, 2)
        resid = -dE[:, r] - np.einsum("ki,ki->k", a, est.H[:, r, :])
        est.H[:, r, :] += gain * resid[:, None]
        est.P[:, r] = P - gain[:, :, None] * (a[:, None, :] @ P)
        est.P[:, r] = 0.5 * (est.P[:, r] + np.conj(np.swapaxes(est.P[:, r], 1, 2)))   # keep it Hermitian
    est.updates += 1


def relative_uncertainty(est: PlantEstimate, dC: np.ndarray) -> np.ndarray:
    """Return u_k (K,): the relative standard deviation of the change H dC the step ``dC`` (K, 2) predicts."""
    a = np.asarray(dC, dtype=complex)
    var = sum(np.real(np.einsum("ki,kij,kj->k", a, est.P[:, r], np.conj(a))) for r in range(2))
    pred = np.linalg.norm((est.H @ a[:, :, None])[:, :, 0], axis=1)
    return np.sqrt(np.maximum(var, 0.0)) / np.maximum(pred, 1e-300)


def noise_variance(E_even: np.ndarray, E_odd: np.ndarray) -> np.ndarray:
    """Return the (K, 2) noise variance of the harmonics of all lines, from those of the even and odd lines.

    var(E) = |E_even - E_odd|^2 / 4 per harmonic, averaged over +-``NOISE_SPAN`` neighbours
    (one such difference is a single draw: its own square scatters by 100 %).
    """
    v = np.abs(np.asarray(E_even) - np.asarray(E_odd)) ** 2 / 4.0
    K = v.shape[0]
    c = np.vstack([np.zeros((1, 2)), np.cumsum(v, axis=0)])
    lo = np.clip(np.arange(K) - NOISE_SPAN, 0, K)
    hi = np.clip(np.arange(K) + NOISE_SPAN + 1, 0, K)
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)[:, None]


@dataclass(frozen=True)
class Step:
    """One data-driven learning step.

    Attributes
    ----------
    coef : (K, 2) complex ndarray
        The new correction.
    confident : (K,) bool ndarray
        Harmonics learned with the estimate (Q = 1).
    probing : (K,) bool ndarray
        Harmonics outside the model's flat band stepped cautiously (estimate not yet confident).
    """

    coef: np.ndarray
    confident: np.ndarray
    probing: np.ndarray


def step(est: PlantEstimate, coef: np.ndarray, E: np.ndarray, *, q_model: np.ndarray, learn_model: np.ndarray,
         beta: float) -> Step:
    """Return the :class:`Step` from correction ``coef`` (K, 2) and measured error harmonics ``E`` (K, 2).

    Confident harmonics: C + beta H_est^-1 E. Others: Q (model step) + (1 - Q) (probe step),
    the model step Q (C + L_model E) (the model's robust learner, all of it in the flat band)
    and the probe C + PROBE beta H_est^-1 E (all of it beyond the band, where Q = 0).
    """
    d_est = beta * np.linalg.solve(est.H, E[:, :, None])[:, :, 0]
    conf = 2.0 * relative_uncertainty(est, d_est) <= CONFIDENT
    q = np.asarray(q_model, dtype=float)[:, None]
    model_step = q * (coef + (learn_model @ E[:, :, None])[:, :, 0])
    cautious = q * model_step + (1.0 - q) * (coef + PROBE * d_est)
    new = np.where(conf[:, None], coef + d_est, cautious)
    return Step(coef=new, confident=conf, probing=~conf & (q[:, 0] < 1.0))
