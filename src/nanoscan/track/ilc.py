"""Iterative learning control over the repeated lines of a raster, per line-rate harmonic.

Every line of a raster repeats the same X triangle and the same Y step, so the repeatable
error is periodic in the line phase theta = frac(n rate / fs) (a line need not be a whole
number of samples: 40 kHz / 270 Hz = 148.1). Each iteration scans the whole raster, takes
the sensor error against the aim (the sensor's own response to the reference, never the true
position), removes its slow trend (feedback's job), averages it over all lines in phase bins,
and reads its harmonics E_k at k x rate. The correction C_k (2 axes) learns

    C_k <- Q_k (C_k + beta L_k E_k),   L_k = H_k^-1   (H = P: plant input; H = T: reference),

with H from the identified model. Monotone convergence in the harmonic 2-norm needs
||Q_k (I - beta L_k H_true,k)|| < 1 at every harmonic; :func:`convergence` evaluates it on the
model and on the +-10 % spread of resonances and gains. ``docs/tracking.md`` has the reasoning.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nanoscan.track.inversion import PASS_FRACTION, PERTURBATION, Band
from nanoscan.track.loop import Loop

BETA = 0.5                 # learning gain: 0.5 + 0.5 delta < 1 for any model error delta < 1
CONTRACTION_MAX = 0.8      # the learning band stops where the worst-case contraction reaches 0.8
FADE_IN_S = 0.01           # the correction fades in over the last 10 ms of the lead-in [s]


@dataclass(frozen=True)
class Harmonics:
    """The line-rate harmonics the learner works on, and its filters there.

    Attributes
    ----------
    k : (K,) int ndarray
        Harmonic numbers 1..K (k x rate below the band's stop edge).
    freq_hz : (K,) ndarray
        k x rate_hz [Hz].
    q : (K,) ndarray
        The robustness filter Q at each harmonic (the band's raised cosine).
    learn : (K, 2, 2) complex ndarray
        beta L_k, the learning matrices (model inverse of the injected response).
    response : (K, 2, 2) complex ndarray
        H_k, the model's response from the correction to the sensor [V/V].
    """

    k: np.ndarray
    freq_hz: np.ndarray
    q: np.ndarray
    learn: np.ndarray
    response: np.ndarray


def harmonics(loop: Loop, rate_hz: float, band: Band, *, injection: str = "plant", beta: float = BETA) -> Harmonics:
    """Return the :class:`Harmonics` of a raster at ``rate_hz`` learned within ``band``.

    Parameters
    ----------
    loop : Loop
        The loop model.
    rate_hz : float
        Line rate [Hz].
    band : Band
        Band of the learning (Q filter).
    injection : {"plant", "reference"}
        Where the correction enters (H = P or T).
    beta : float
        Learning gain, in (0, 1].

    Returns
    -------
    Harmonics
        With K = 0 harmonics when the rate is above the band.
    """
    k = np.arange(1, int(np.ceil(band.stop_hz / rate_hz)) + 1)
    k = k[k * rate_hz < band.stop_hz]
    f = k * float(rate_hz)
    if k.size == 0:
        empty = np.zeros((0, 2, 2), dtype=complex)
        return Harmonics(k=k, freq_hz=f, q=np.zeros(0), learn=empty, response=empty)
    H = loop.responses(f)["P" if injection == "plant" else "T"]
    return Harmonics(k=k, freq_hz=f, q=band.q(f), learn=beta * np.linalg.inv(H), response=H)


@dataclass(frozen=True)
class Convergence:
    """The monotone-convergence check ||Q (I - beta L H)|| < 1 over the harmonics.

    Attributes
    ----------
    nominal : float
        Its largest value with H the model itself.
    worst : float
        Its largest value over the +-10 % spread of resonances and gains.
    worst_hz : float
        The harmonic where ``worst`` occurs [Hz] (nan without harmonics).
    monotone : bool
        ``worst < 1``.
    """

    nominal: float
    worst: float
    worst_hz: float
    monotone: bool

    def to_dict(self) -> dict:
        """Return the check as a JSON-ready dict."""
        return {"nominal": self.nominal, "worst": self.worst, "worst_hz": self.worst_hz, "monotone": self.monotone}


def contraction(q, learn, response) -> np.ndarray:
    """Return ||Q_k (I - L_k H_k)||_2 per harmonic for (K,) q and (K, 2, 2) L, H.

    Parameters
    ----------
    q : (K,) array
        Robustness filter.
    learn : (K, 2, 2) array
        Learning matrices (gain included).
    response : (K, 2, 2) array
        Plant responses the learner acts on.

    Returns
    -------
    (K,) ndarray
        Largest singular value of Q_k (I - L_k H_k).
    """
    M = np.abs(np.asarray(q))[:, None, None] * (np.eye(2)[None] - np.asarray(learn) @ np.asarray(response))
    return np.linalg.svd(M, compute_uv=False)[:, 0] if M.shape[0] else np.zeros(0)


def convergence(loop: Loop, h: Harmonics, *, injection: str = "plant") -> Convergence:
    """Return the :class:`Convergence` check of the learner ``h`` on ``loop`` and its +-10 % spread.

    Parameters
    ----------
    loop : Loop
        The loop model the learner was built on.
    h : Harmonics
        The learner.
    injection : {"plant", "reference"}
        The injected response.

    Returns
    -------
    Convergence
    """
    if h.k.size == 0:
        return Convergence(nominal=0.0, worst=0.0, worst_hz=float("nan"), monotone=True)
    key = "P" if injection == "plant" else "T"
    nominal = contraction(h.q, h.learn, h.response)
    worst = nominal.copy()
    for fs in (1 - PERTURBATION, 1 + PERTURBATION):
        for gs in (1 - PERTURBATION, 1 + PERTURBATION):
            H = loop.perturbed(fs, gs).responses(h.freq_hz)[key]
            worst = np.maximum(worst, contraction(h.q, h.learn, H))
    i = int(np.argmax(worst))
    return Convergence(nominal=float(nominal.max()), worst=float(worst[i]), worst_hz=float(h.freq_hz[i]),
                       monotone=bool(worst[i] < 1.0))


def choose_ilc_band(loop: Loop, *, injection: str = "plant", beta: float = BETA,
                    contraction_max: float = CONTRACTION_MAX) -> Band:
    """Return the learning band: up to where ||I - beta H_model^-1 H|| reaches ``contraction_max`` on the spread.

    The learner may reach further than the one-shot inverse (:func:`nanoscan.track.inversion.choose_band`):
    an error of the model's magnitude only slows learning down, it does not make it diverge,
    as long as the contraction stays below one on every stage of the +-10 % spread.

    Parameters
    ----------
    loop : Loop
        The loop model.
    injection : {"plant", "reference"}
        The injected response.
    beta : float
        Learning gain.
    contraction_max : float
        Largest accepted worst-case contraction, in (0, 1).

    Returns
    -------
    Band
        Raised-cosine band, flat to 0.8 x stop.
    """
    f = np.geomspace(10.0, 0.45 * loop.fs_hz, 600)
    key = "P" if injection == "plant" else "T"
    learn = beta * np.linalg.inv(loop.responses(f)[key])
    worst = np.zeros(f.size)
    for fs in (1 - PERTURBATION, 1 + PERTURBATION):
        for gs in (1 - PERTURBATION, 1 + PERTURBATION):
            worst = np.maximum(worst, contraction(np.ones(f.size), learn, loop.perturbed(fs, gs).responses(f)[key]))
    over = np.nonzero(worst >= contraction_max)[0]
    stop = f[over[0]] if over.size else f[-1]
    why = (f"worst-case contraction on the +-{PERTURBATION:.0%} spread reaches {contraction_max:g} at {stop:.0f} Hz"
           if over.size else "the contraction stays below its limit up to 0.45 fs")
    return Band(pass_hz=PASS_FRACTION * stop, stop_hz=stop, reason=why, freq_hz=f, delta=worst)


@dataclass(frozen=True)
class PhaseBins:
    """Phase bookkeeping of a raster: bin of each sample, and what averaging needs.

    Attributes
    ----------
    theta : (N,) ndarray
        Line phase of each raster sample, in [0, 1).
    bins : (N,) int ndarray
        Phase bin of each sample (M = floor(fs / rate) bins per line).
    mean_theta : (M,) ndarray
        Mean phase of the samples in each bin.
    use : (N,) bool ndarray
        Samples that enter the estimate (all lines but the first, whose start is a transient).
    """

    theta: np.ndarray
    bins: np.ndarray
    mean_theta: np.ndarray
    use: np.ndarray


def phase_bins(n_samples: int, rate_hz: float, fs_hz: float, line: np.ndarray) -> PhaseBins:
    """Return the :class:`PhaseBins` of ``n_samples`` raster samples at ``rate_hz`` (``line``: line index).

    Parameters
    ----------
    n_samples : int
        Raster samples N.
    rate_hz, fs_hz : float
        Line rate and sample rate [Hz].
    line : (N,) int array
        Line of each sample.

    Returns
    -------
    PhaseBins
    """
    n = np.arange(n_samples, dtype=float)
    theta = np.mod(n * rate_hz / fs_hz, 1.0)
    m = max(8, int(np.floor(fs_hz / rate_hz)))
    bins = np.minimum((theta * m).astype(np.int64), m - 1)
    use = np.asarray(line) >= (1 if np.max(line) >= 1 else 0)
    cnt = np.bincount(bins[use], minlength=m)
    mean = np.bincount(bins[use], weights=theta[use], minlength=m) / np.maximum(cnt, 1)
    empty = cnt == 0
    mean[empty] = (np.arange(m)[empty] + 0.5) / m
    return PhaseBins(theta=theta, bins=bins, mean_theta=mean, use=use)


def _detrend(e: np.ndarray, line: np.ndarray, n_lines: int) -> np.ndarray:
    """Return e minus its slow trend: the line means, interpolated linearly between line centres."""
    cnt = np.bincount(line, minlength=n_lines)
    idx = np.arange(e.shape[0], dtype=float)
    centre = np.bincount(line, weights=idx, minlength=n_lines) / np.maximum(cnt, 1)
    out = np.empty_like(e)
    for a in range(e.shape[1]):
        mean = np.bincount(line, weights=e[:, a], minlength=n_lines) / np.maximum(cnt, 1)
        out[:, a] = e[:, a] - np.interp(idx, centre[cnt > 0], mean[cnt > 0])
    return out


def error_harmonics(error_v: np.ndarray, line: np.ndarray, n_lines: int, pb: PhaseBins, k: np.ndarray) -> np.ndarray:
    """Return the (K, 2) complex harmonics E_k of a raster's periodic error (mean over all lines).

    e(theta) ~ sum_k 2 Re(E_k exp(j 2 pi k theta)): the error is detrended, averaged in phase
    bins over every line but the first, and its harmonics taken at the bins' mean phases.

    Parameters
    ----------
    error_v : (N, 2) array
        Sensor error against the aim, raster samples only [V].
    line : (N,) int array
        Line index of each sample.
    n_lines : int
        Number of lines.
    pb : PhaseBins
        Phase bookkeeping (:func:`phase_bins`).
    k : (K,) int array
        Harmonic numbers.

    Returns
    -------
    (K, 2) complex ndarray
    """
    e = _detrend(np.asarray(error_v, dtype=float), line, n_lines)[pb.use]
    b = pb.bins[pb.use]
    m = pb.mean_theta.size
    sums = np.stack([np.bincount(b, weights=e[:, a], minlength=m) for a in range(2)], axis=1)   # (M, 2)
    basis = np.exp(-2j * np.pi * np.outer(k, pb.mean_theta))                                    # (K, M)
    return basis @ sums / float(e.shape[0])


def synthesize(coef: np.ndarray, k: np.ndarray, theta: np.ndarray, samples_per_line: float) -> np.ndarray:
    """Return the (len(theta), 2) periodic signal sum_k 2 Re(C_k exp(j 2 pi k theta)).

    Evaluated on a grid of 8 points per sample of one line and interpolated linearly (error
    below 1e-4 of the signal for harmonics under a quarter of the grid's rate).

    Parameters
    ----------
    coef : (K, 2) complex array
        Harmonic coefficients.
    k : (K,) int array
        Harmonic numbers.
    theta : (n,) array
        Phases [periods].
    samples_per_line : float
        fs / rate (sets the grid).

    Returns
    -------
    (n, 2) ndarray
    """
    if len(k) == 0:
        return np.zeros((np.size(theta), 2))
    g = max(64, int(np.ceil(8 * samples_per_line)))
    grid = np.arange(g + 1) / g
    per = 2.0 * np.real(np.exp(2j * np.pi * np.outer(grid, k)) @ coef)     # (g + 1, 2)
    th = np.mod(theta, 1.0)
    return np.column_stack([np.interp(th, grid, per[:, a]) for a in range(2)])


def correction_signal(coef: np.ndarray, k: np.ndarray, rate_hz: float, fs_hz: float, k0: int, n: int) -> np.ndarray:
    """Return the (k0 + n, 2) learned correction over lead-in and raster, faded in before the raster.

    Parameters
    ----------
    coef : (K, 2) complex array
        Harmonic coefficients of the correction.
    k : (K,) int array
        Harmonic numbers.
    rate_hz, fs_hz : float
        Line and sample rates [Hz].
    k0 : int
        Lead-in samples (the raster's sample 0 is at index k0).
    n : int
        Raster samples.

    Returns
    -------
    (k0 + n, 2) ndarray
    """
    idx = np.arange(-k0, n, dtype=float)
    sig = synthesize(coef, k, idx * rate_hz / fs_hz, fs_hz / rate_hz)
    m = min(k0, int(round(FADE_IN_S * fs_hz)))
    w = np.ones(k0 + n)
    w[:k0 - m] = 0.0
    if m:
        w[k0 - m:k0] = 0.5 * (1.0 - np.cos(np.pi * (np.arange(m) + 1.0) / m))
    return sig * w[:, None]
