"""The paper's FRF experiment (Sec. 4) run on the simulated stage.

Band-limited random noise of ``amplitude`` volts peak (30 mV in the paper) in ``band``
(10 Hz - 10 kHz) drives the amplifier inputs, one input at a time (the record is split in
two halves) or both at once with independent noises; the sensor voltages come from
``nanoscan.sim.simulate_drive`` with sensor noise and converters on and hysteresis, creep
and drift as chosen (default: all on, as a real measurement). The FRF is the H1 estimate
(:func:`nanoscan.ident.estimate.estimate_frf`).

``signal="multisine"``: a random-phase multisine on the DFT grid of one period of
``nperseg`` samples (lines in ``band``, equal amplitudes, phases uniform), repeated an
integer number of times; the first period of each run is dropped (transient) and each
remaining period is one rectangular-window segment, so there is no leakage. With
``excite="both"`` two runs are made, [s_x, s_y] and [s_x, -s_y] (a 2x2 Hadamard design),
which makes the input spectral matrix invertible at every line.

ZOH: the record is taken at the DAC and ADC samples, so the raw estimate contains the
DAC's zero-order hold, e^{-j w T/2} sin(w T/2)/(w T/2). With ``zoh="compensate"``
(default) it is divided out, giving the response from the analog amplifier-input voltage,
as the paper's spectrum analyzer measured it (and as Eq. (2)/(3) model it); a design that
is discretized by ZOH then does not count the hold twice.
"""
from __future__ import annotations

import numpy as np

from nanoscan.errors import ConfigError
from nanoscan.formats import FRF
from nanoscan.ident.estimate import classify_segments, default_nperseg, estimate_frf, h1_mimo, h1_siso, segment_spectra
from nanoscan.ident.options import EXCITE, SIGNALS
from nanoscan.sim import simulate_drive

#: Multisine period [samples] when none is given: 16384 at 40 kHz, 2.44 Hz lines (the random
#: noise experiment's resolution over 20 s).
MULTISINE_PERIOD = 16384


def _rate(fs_hz):
    """Return the sample rate [Hz] ``fs_hz`` as a float; it must be given."""
    if fs_hz is None:
        raise ConfigError("give the sample rate as fs_hz")
    return float(fs_hz)


def band_limited_noise(n: int, fs_hz=None, band=None, amplitude: float = None, rng=None) -> np.ndarray:
    """Return n samples of Gaussian noise band-limited to ``band`` (FFT mask), scaled to peak ``amplitude``.

    Parameters
    ----------
    n : int
        Number of samples.
    fs_hz : float
        Sample rate [Hz].
    band : (float, float)
        Pass band [Hz].
    amplitude : float
        Peak value [V].
    rng : numpy.random.Generator
        Source of the noise.

    Returns
    -------
    ndarray, shape (n,)
        The signal [V].
    """
    fs_hz = _rate(fs_hz)
    x = rng.normal(size=n)
    X = np.fft.rfft(x)
    f = np.fft.rfftfreq(n, 1.0 / fs_hz)
    X[(f < band[0]) | (f > band[1])] = 0.0
    y = np.fft.irfft(X, n)
    return amplitude * y / np.max(np.abs(y))


def multisine(period: int, fs_hz=None, band=None, amplitude: float = None, rng=None) -> tuple[np.ndarray, np.ndarray]:
    """Return (one period of a random-phase multisine scaled to peak ``amplitude``, excited line indices).

    Parameters
    ----------
    period : int
        Period [samples].
    fs_hz : float
        Sample rate [Hz].
    band : (float, float)
        Excited band [Hz]: every DFT line of the period in it, equal amplitudes.
    amplitude : float
        Peak value [V].
    rng : numpy.random.Generator
        Source of the phases (uniform).

    Returns
    -------
    signal : ndarray, shape (period,)
        One period [V].
    lines : ndarray of int
        Indices of the excited DFT lines.
    """
    fs_hz = _rate(fs_hz)
    f = np.fft.rfftfreq(period, 1.0 / fs_hz)
    lines = np.nonzero((f >= band[0]) & (f <= band[1]) & (f > 0) & (f < fs_hz / 2))[0]
    X = np.zeros(f.size, complex)
    X[lines] = np.exp(2j * np.pi * rng.uniform(size=lines.size))
    x = np.fft.irfft(X, period)
    return amplitude * x / np.max(np.abs(x)), lines


def zoh_response(freq_hz, fs_hz=None) -> np.ndarray:
    """Return the DAC hold's response e^{-j w T/2} sinc(w T/2) at ``freq_hz`` [Hz] (T = 1/fs_hz).

    Parameters
    ----------
    freq_hz : array_like
        Frequencies [Hz].
    fs_hz : float
        Sample rate [Hz] of the hold.

    Returns
    -------
    ndarray
        Complex response [-] at each frequency.
    """
    x = np.asarray(freq_hz, dtype=float) / _rate(fs_hz)
    return np.exp(-1j * np.pi * x) * np.sinc(x)


def _check(stage, seconds, amplitude, band, excite, signal, zoh):
    fs_hz = stage.fs_hz
    if not np.isfinite(seconds) or seconds <= 0 or seconds > 3600:
        raise ConfigError(f"seconds must be in (0, 3600]; got {seconds}")
    if not np.isfinite(amplitude) or amplitude <= 0 or amplitude > stage.converters.range_v:
        raise ConfigError(f"amplitude must be in (0, {stage.converters.range_v:g}] V (the DAC range); got {amplitude}")
    lo, hi = (float(b) for b in band)
    if not (0 < lo < hi <= fs_hz / 2):
        raise ConfigError(f"band must satisfy 0 < low < high <= {fs_hz / 2:g} Hz (Nyquist); got ({lo:g}, {hi:g})")
    if excite not in EXCITE:
        raise ConfigError(f"excite must be one of {', '.join(EXCITE)}; got {excite!r}")
    if signal not in SIGNALS:
        raise ConfigError(f"signal must be one of {', '.join(SIGNALS)}; got {signal!r}")
    if zoh not in ("compensate", "keep"):
        raise ConfigError(f"zoh must be 'compensate' or 'keep'; got {zoh!r}")
    return fs_hz, lo, hi


def _random_runs(n_total, fs_hz, band, amplitude, excite, rng):
    """Return the input records [V] of the random-noise experiment (one run, or one per input)."""
    if excite == "both":
        return [np.column_stack([band_limited_noise(n_total, fs_hz, band, amplitude, rng) for _ in range(2)])]
    runs = []
    n = n_total // 2
    for b in range(2):
        u = np.zeros((n, 2))
        u[:, b] = band_limited_noise(n, fs_hz, band, amplitude, rng)
        runs.append(u)
    return runs


def _multisine_runs(n_total, fs_hz, band, amplitude, excite, rng, seg, seconds):
    """Return (input records [V], excited lines, periods per run) of the multisine experiment."""
    periods = (n_total // 2) // seg
    if periods < 3:
        raise ConfigError(f"seconds={seconds} gives {periods} multisine periods of {seg} samples per run; "
                          "need at least 3 (one is dropped as transient)")
    sx, lines = multisine(seg, fs_hz, band, amplitude, rng)
    sy, _ = multisine(seg, fs_hz, band, amplitude, rng)
    pairs = [(sx, sy), (sx, -sy)] if excite == "both" else [(sx, 0 * sy), (0 * sx, sy)]
    return [np.column_stack([np.tile(a, periods), np.tile(b, periods)]) for a, b in pairs], lines, periods


def _simulate(stage, runs, seed, effects, drop):
    """Return (u, v) [V]: the DAC and sensor records of all runs, the first ``drop`` samples of each dropped."""
    us, vs = [], []
    for i, u in enumerate(runs):
        sim = simulate_drive(stage, u, seed=int(seed) * 7919 + i, effects=effects)
        us.append(sim.control[drop:])
        vs.append(sim.measured_v[drop:])
    return np.concatenate(us), np.concatenate(vs)


def _multisine_estimate(fs_hz, u, v, seg, lines, mode, periods):
    """Return (f, G, coh, meta): one rectangular-window segment per period, the excited lines only."""
    fgrid, U, V = segment_spectra(fs_hz, u, v, nperseg=seg, noverlap=0, window="boxcar")
    code = classify_segments(U)
    U, V = U[:, lines - 1], V[:, lines - 1]    # segment_spectra drops the DC bin
    G, coh, navg = h1_mimo(U, V) if mode == "mimo" else h1_siso(U, V, code)
    meta = {"estimator": "H1", "mode": mode, "nperseg": seg, "fs_hz": fs_hz, "window": "boxcar",
            "noverlap": 0, "averages": navg, "periods_per_run": periods - 1}
    return fgrid[lines - 1], G, coh, meta


def _random_estimate(fs_hz, u, v, seg, mode, lo, hi):
    """Return (f, G, coh, meta): the Welch H1 estimate of the random-noise records, on the band."""
    frf = estimate_frf(fs_hz, u, v, nperseg=seg, mode=mode)
    keep = (frf.freq_hz >= lo) & (frf.freq_hz <= hi)
    return frf.freq_hz[keep], frf.G[keep], frf.coherence[keep], dict(frf.meta)


def frf_experiment(stage, *, seconds=20.0, amplitude=0.03, band=(10.0, 10000.0), excite="one-at-a-time",
                   signal="random", seed=0, nperseg=None, effects=None, zoh="compensate") -> FRF:
    """Return the FRF (with coherence) measured on the simulated ``stage``, points in ``band``.

    Parameters
    ----------
    stage : Stage
        The stage to measure (its converters set the sample rate).
    seconds : float
        Total measurement time [s], in (0, 3600]; one-at-a-time gives each input half of it.
    amplitude : float
        Peak excitation [V] at the amplifier inputs (paper: 0.03), within the DAC range.
    band : (float, float)
        Excited band [Hz] (paper: 10 Hz - 10 kHz), below Nyquist; the FRF is returned on it.
    excite : {"one-at-a-time", "both"}
        One input at a time (two runs) or both at once (independent signals).
    signal : {"random", "multisine"}
        Band-limited random noise (Welch, Hann) or a periodic random-phase multisine.
    seed : int
        Seeds the excitation and the simulator's noise, drift and creep.
    nperseg : int, optional
        Welch segment / multisine period [samples] (default: largest power of 2 <= N/32
        for random noise over the record of N samples; 16384 for the multisine, 2.44 Hz lines).
    effects : dict, optional
        Simulator effect switches (``nanoscan.sim.EFFECTS``); None = all on.
    zoh : {"compensate", "keep"}
        Divide out the DAC's zero-order hold (see the module docstring), or keep it.

    Returns
    -------
    FRF
        G [V/V] and coherence at the band's frequencies [Hz]; ``meta`` records the estimator
        and the experiment (stage, seconds, amplitude_v, band_hz, excite, signal, seed, zoh, effects).

    Raises
    ------
    ConfigError
        An argument out of range (one line naming it and the range), or too few multisine periods.
    """
    fs_hz, lo, hi = _check(stage, seconds, amplitude, band, excite, signal, zoh)
    rng = np.random.default_rng(seed)
    n_total = int(round(seconds * fs_hz))
    mode = "mimo" if excite == "both" else "siso"
    if signal == "random":
        runs = _random_runs(n_total, fs_hz, (lo, hi), amplitude, excite, rng)
        seg = nperseg if nperseg is not None else default_nperseg(sum(r.shape[0] for r in runs))
        f, G, coh, meta = _random_estimate(fs_hz, *_simulate(stage, runs, seed, effects, 0), int(seg), mode, lo, hi)
    else:
        seg = int(nperseg) if nperseg is not None else MULTISINE_PERIOD
        runs, lines, periods = _multisine_runs(n_total, fs_hz, (lo, hi), amplitude, excite, rng, seg, seconds)
        u, v = _simulate(stage, runs, seed, effects, seg)      # drop the first period: transient
        f, G, coh, meta = _multisine_estimate(fs_hz, u, v, seg, lines, mode, periods)
    if zoh == "compensate":
        G = G / zoh_response(f, fs_hz)[:, None, None]
    meta.update({"experiment": "simulated", "stage": stage.name, "seconds": float(seconds),
                 "amplitude_v": float(amplitude), "band_hz": [lo, hi], "excite": excite, "signal": signal,
                 "seed": int(seed), "zoh": zoh, "effects": effects if effects is not None else "all"})
    return FRF(freq_hz=f, G=G, coherence=coh, meta=meta)
