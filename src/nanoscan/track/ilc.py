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


def harmonics(loop: Loop, rate_hz: float, band: Band, *, injection: str = "plant", beta: float = BETA,
              extend_hz: float | None = None) -> Harmonics:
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
    extend_hz : float, optional
        Take the harmonics below this frequency instead of the band's stop edge (Q = 0 beyond
        the band: the data-driven learner decides there, ``nanoscan.track.datadriven``).

    Returns
    -------
    Harmonics
        With K = 0 harmonics when the rate is above the band.
    """
    top = band.stop_hz if extend_hz is None else max(float(extend_hz), band.stop_hz)
    k = np.arange(1, int(np.ceil(top / rate_hz)) + 1)
    k = k[k * rate_hz < top] if extend_hz is None else k[k * rate_hz <= top]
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
    for fs_hz in (1 - PERTURBATION, 1 + PERTURBATION):
        for gs in (1 - PERTURBATION, 1 + PERTURBATION):
            H = loop.perturbed(fs_hz, gs).responses(h.freq_hz)[key]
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
    for fs_hz in (1 - PERTURBATION, 1 + PERTURBATION):
        for gs in (1 - PERTURBATION, 1 + PERTURBATION):
            worst = np.maximum(worst, contraction(np.ones(f.size), learn, loop.perturbed(fs_hz, gs).responses(f)[key]))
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


@dataclass(frozen=True)
class LearnPlan:
    """Index tables of one raster, built once, so that a learning update is a few passes over N.

    Attributes
    ----------
    k : (K,) int ndarray
        Harmonic numbers.
    u0 : int
        First raster sample that enters the estimate (line 1: line 0 holds the start transient).
    bins : (N,) int ndarray
        Phase bin of each raster sample (M bins).
    basis : (K, M) complex ndarray
        exp(-j 2 pi k mean_theta_j) / (N - u0): the bins' harmonic weights.
    line : (N,) int ndarray
        Line of each raster sample; ``lines`` the number of lines.
    trend : (M, lines + 1) ndarray
        Sum, per bin, of the slow trend's interpolation weights on the line means (the trend
        is the line means interpolated linearly between line centres).
    grid_i, grid_w : (k0 + N,) ndarrays
        Synthesis: grid cell and weight of each lead-in and raster sample.
    grid_basis : (g + 1, K) complex ndarray
        exp(j 2 pi k grid) on the synthesis grid.
    fade : (k0 + N,) ndarray
        The correction's fade-in over the end of the lead-in (1 over the raster).
    """

    k: np.ndarray
    u0: int
    bins: np.ndarray
    basis: np.ndarray
    line: np.ndarray
    lines: int
    trend: np.ndarray
    grid_i: np.ndarray
    grid_w: np.ndarray
    grid_basis: np.ndarray
    fade: np.ndarray
    fade_len: int = 0
    parity_bins: np.ndarray | None = None
    parity_basis: np.ndarray | None = None
    parity_trend: np.ndarray | None = None

    def error_harmonics(self, error_v: np.ndarray) -> np.ndarray:
        """Return the (K, 2) harmonics of the detrended, line-averaged ``error_v`` (N, 2) [V]."""
        cnt = np.maximum(np.bincount(self.line, minlength=self.lines), 1)
        out = np.empty((self.k.size, 2), dtype=complex)
        m = self.basis.shape[1]
        for a in range(2):
            e = np.ascontiguousarray(error_v[:, a])
            mean = np.bincount(self.line, weights=e, minlength=self.lines) / cnt
            sums = np.bincount(self.bins[self.u0:], weights=e[self.u0:], minlength=m)
            out[:, a] = self.basis @ (sums - self.trend @ np.append(mean, mean[-1]))
        return out

    def parity_harmonics(self, error_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the (K, 2) harmonics of the even lines and of the odd lines of ``error_v`` (N, 2) [V].

        The same detrending and phase binning as :meth:`error_harmonics`, each half on its own:
        they differ by noise only, which is how the data-driven learner measures its noise.
        """
        cnt = np.maximum(np.bincount(self.line, minlength=self.lines), 1)
        m2 = self.parity_basis.shape[1]
        out = np.empty((2, self.k.size, 2), dtype=complex)
        for a in range(2):
            e = np.ascontiguousarray(error_v[:, a])
            mean = np.bincount(self.line, weights=e, minlength=self.lines) / cnt
            sums = np.bincount(self.parity_bins, weights=e[self.u0:], minlength=m2)
            v = sums - self.parity_trend @ np.append(mean, mean[-1])
            half = m2 // 2
            out[0, :, a] = self.parity_basis[:, :half] @ v[:half]
            out[1, :, a] = self.parity_basis[:, half:] @ v[half:]
        return out[0], out[1]

    def synthesize(self, coef: np.ndarray, base: np.ndarray | None = None, scale=(1.0, 1.0)) -> np.ndarray:
        """Return ``base`` + scale x the (k0 + N, 2) correction with harmonics ``coef`` (K, 2), faded in.

        Zero before the fade-in; linear interpolation on the synthesis grid after it.
        """
        per = 2.0 * np.real(self.grid_basis @ coef)            # (g + 1, 2)
        n = self.grid_i.size
        out = np.zeros((n, 2)) if base is None else np.array(base, dtype=float, copy=True)
        s0 = int(np.argmax(self.fade > 0)) if np.any(self.fade > 0) else n
        gi, w = self.grid_i[s0:], self.grid_w[s0:]
        ramp = self.fade[s0:s0 + self.fade_len]
        for a in range(2):
            p = per[:, a] * scale[a]
            lo = p[gi]
            seg = lo + (p[gi + 1] - lo) * w
            seg[:ramp.size] *= ramp
            out[s0:, a] += seg
        return out


def learn_plan(k: np.ndarray, rate_hz: float, fs_hz: float, line: np.ndarray, lines: int, k0: int) -> LearnPlan:
    """Return the :class:`LearnPlan` of a raster (harmonics ``k``, ``line`` per sample, ``k0`` lead-in samples).

    Parameters
    ----------
    k : (K,) int array
        Harmonic numbers.
    rate_hz, fs_hz : float
        Line and sample rates [Hz].
    line : (N,) int array
        Line of each raster sample.
    lines : int
        Number of lines.
    k0 : int
        Lead-in samples before the raster.

    Returns
    -------
    LearnPlan
    """
    line = np.asarray(line, dtype=np.int64)
    n = line.size
    pb = phase_bins(n, rate_hz, fs_hz, line)
    u0 = int(np.argmax(pb.use)) if pb.use.any() else 0
    m = pb.mean_theta.size
    basis = np.exp(-2j * np.pi * np.outer(k, pb.mean_theta)) / float(max(n - u0, 1))
    idx = np.arange(n, dtype=float)
    cnt = np.bincount(line, minlength=lines)
    centre = np.bincount(line, weights=idx, minlength=lines) / np.maximum(cnt, 1)
    pos = np.clip(np.interp(idx, centre, np.arange(lines, dtype=float)), 0.0, lines - 1.0)
    left = np.minimum(np.floor(pos).astype(np.int64), lines - 1)
    w = pos - left
    trend = np.zeros((m, lines + 1))
    np.add.at(trend, (pb.bins[u0:], left[u0:]), 1.0 - w[u0:])
    np.add.at(trend, (pb.bins[u0:], left[u0:] + 1), w[u0:])
    g = max(64, int(np.ceil(8 * fs_hz / rate_hz)))
    th = np.mod(np.arange(-k0, n, dtype=float) * rate_hz / fs_hz, 1.0) * g
    gi = np.minimum(np.floor(th).astype(np.int64), g - 1)
    grid_basis = np.exp(2j * np.pi * np.outer(np.arange(g + 1) / g, k))
    mf = min(k0, int(round(FADE_IN_S * fs_hz)))
    fade = np.ones(k0 + n)
    fade[:k0 - mf] = 0.0
    if mf:
        fade[k0 - mf:k0] = 0.5 * (1.0 - np.cos(np.pi * (np.arange(mf) + 1.0) / mf))
    pbins, pbasis, ptrend = _parity_tables(k, pb, line[u0:], left[u0:], w[u0:], u0, lines)
    return LearnPlan(k=np.asarray(k), u0=u0, bins=pb.bins, basis=basis, line=line, lines=int(lines), trend=trend,
                     grid_i=gi, grid_w=th - gi, grid_basis=grid_basis, fade=fade, fade_len=mf,
                     parity_bins=pbins, parity_basis=pbasis, parity_trend=ptrend)


def _parity_tables(k, pb: PhaseBins, line, left, w, u0: int, lines: int):
    """Return (bins, basis, trend) of the even and odd lines binned apart (bins m..2m-1: the odd lines)."""
    m = pb.mean_theta.size
    par = (line % 2).astype(np.int64)
    b2 = pb.bins[u0:] + m * par
    th = pb.theta[u0:]
    cnt = np.bincount(b2, minlength=2 * m)
    mean = np.bincount(b2, weights=th, minlength=2 * m) / np.maximum(cnt, 1)
    mean[cnt == 0] = np.tile(pb.mean_theta, 2)[cnt == 0]
    n_par = np.array([np.sum(par == 0), np.sum(par == 1)], dtype=float)
    basis = np.exp(-2j * np.pi * np.outer(k, mean)) / np.repeat(np.maximum(n_par, 1.0), m)[None, :]
    trend = np.zeros((2 * m, lines + 1))
    np.add.at(trend, (b2, left), 1.0 - w)
    np.add.at(trend, (b2, left + 1), w)
    return b2, basis, trend
