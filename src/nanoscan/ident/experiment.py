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

from nanoscan.ident.estimate import classify_segments, default_nperseg, estimate_frf, h1_mimo, h1_siso, segment_spectra
from nanoscan.ident.frf_io import FRF

EXCITE = ("one-at-a-time", "both")
SIGNALS = ("random", "multisine")


def band_limited_noise(n: int, fs: float, band, amplitude: float, rng) -> np.ndarray:
    """Return n samples of Gaussian noise band-limited to ``band`` [Hz] (FFT mask), scaled to peak ``amplitude``."""
    x = rng.normal(size=n)
    X = np.fft.rfft(x)
    f = np.fft.rfftfreq(n, 1.0 / fs)
    X[(f < band[0]) | (f > band[1])] = 0.0
    y = np.fft.irfft(X, n)
    return amplitude * y / np.max(np.abs(y))


def multisine(period: int, fs: float, band, amplitude: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Return (one period of a random-phase multisine scaled to peak ``amplitude``, excited line indices)."""
    f = np.fft.rfftfreq(period, 1.0 / fs)
    lines = np.nonzero((f >= band[0]) & (f <= band[1]) & (f > 0) & (f < fs / 2))[0]
    X = np.zeros(f.size, complex)
    X[lines] = np.exp(2j * np.pi * rng.uniform(size=lines.size))
    x = np.fft.irfft(X, period)
    return amplitude * x / np.max(np.abs(x)), lines


def zoh_response(freq_hz, fs: float) -> np.ndarray:
    """Return the DAC hold's response e^{-j w T/2} sinc(w T/2) at ``freq_hz`` (T = 1/fs)."""
    x = np.asarray(freq_hz, dtype=float) / fs
    return np.exp(-1j * np.pi * x) * np.sinc(x)


def _check(stage, seconds, amplitude, band, excite, signal, nperseg):
    fs = stage.fs
    if not np.isfinite(seconds) or seconds <= 0 or seconds > 3600:
        raise ValueError(f"seconds must be in (0, 3600]; got {seconds}")
    if not np.isfinite(amplitude) or amplitude <= 0 or amplitude > stage.converters.range_v:
        raise ValueError(f"amplitude must be in (0, {stage.converters.range_v:g}] V (the DAC range); got {amplitude}")
    lo, hi = (float(b) for b in band)
    if not (0 < lo < hi <= fs / 2):
        raise ValueError(f"band must satisfy 0 < low < high <= {fs / 2:g} Hz (Nyquist); got ({lo:g}, {hi:g})")
    if excite not in EXCITE:
        raise ValueError(f"excite must be one of {', '.join(EXCITE)}; got {excite!r}")
    if signal not in SIGNALS:
        raise ValueError(f"signal must be one of {', '.join(SIGNALS)}; got {signal!r}")
    return fs, lo, hi


def frf_experiment(stage, *, seconds=20.0, amplitude=0.03, band=(10.0, 10000.0), excite="one-at-a-time",
                   signal="random", seed=0, nperseg=None, effects=None, zoh="compensate") -> FRF:
    """Return the FRF (with coherence) measured on the simulated ``stage``, points in ``band``.

    Parameters
    ----------
    stage : Stage
    seconds : float
        Total measurement time [s]; one-at-a-time gives each input half of it.
    amplitude : float
        Peak excitation [V] at the amplifier inputs (paper: 0.03).
    band : (float, float)
        Excited band [Hz] (paper: 10 Hz - 10 kHz); the FRF is returned on it.
    excite : {"one-at-a-time", "both"}
    signal : {"random", "multisine"}
    seed : int
        Seeds the excitation and the simulator's noise, drift and creep.
    nperseg : int, optional
        Welch segment / multisine period in samples (default: largest power of 2 <= N/32
        for random noise over the record of N samples; 16384 for the multisine, 2.44 Hz lines).
    effects : dict, optional
        Simulator effect switches (``nanoscan.sim.EFFECTS``); None = all on.
    zoh : {"compensate", "keep"}
        Divide out the DAC's zero-order hold (see the module docstring), or keep it.
    """
    from nanoscan.sim import simulate_drive

    fs, lo, hi = _check(stage, seconds, amplitude, band, excite, signal, nperseg)
    if zoh not in ("compensate", "keep"):
        raise ValueError(f"zoh must be 'compensate' or 'keep'; got {zoh!r}")
    rng = np.random.default_rng(seed)
    n_total = int(round(seconds * fs))
    runs = []
    if signal == "random":
        if excite == "both":
            u = np.column_stack([band_limited_noise(n_total, fs, (lo, hi), amplitude, rng) for _ in range(2)])
            runs.append(u)
        else:
            n = n_total // 2
            for b in range(2):
                u = np.zeros((n, 2))
                u[:, b] = band_limited_noise(n, fs, (lo, hi), amplitude, rng)
                runs.append(u)
        seg = nperseg if nperseg is not None else default_nperseg(sum(r.shape[0] for r in runs))
    else:
        seg = int(nperseg) if nperseg is not None else 16384
        per_run = n_total // 2
        periods = per_run // seg
        if periods < 3:
            raise ValueError(f"seconds={seconds} gives {periods} multisine periods of {seg} samples per run; "
                             "need at least 3 (one is dropped as transient)")
        sx, lines = multisine(seg, fs, (lo, hi), amplitude, rng)
        sy, _ = multisine(seg, fs, (lo, hi), amplitude, rng)
        if excite == "both":
            pairs = [(sx, sy), (sx, -sy)]
        else:
            pairs = [(sx, 0 * sy), (0 * sx, sy)]
        for a, b in pairs:
            runs.append(np.column_stack([np.tile(a, periods), np.tile(b, periods)]))
    us, vs = [], []
    for i, u in enumerate(runs):
        sim = simulate_drive(stage, u, seed=int(seed) * 7919 + i, effects=effects)
        uu, vv = sim.control, sim.measured_v
        if signal == "multisine":
            uu, vv = uu[seg:], vv[seg:]   # drop the first period: transient
        us.append(uu)
        vs.append(vv)
    u_all, v_all = np.concatenate(us), np.concatenate(vs)
    mode = "mimo" if excite == "both" else "siso"
    if signal == "random":
        frf = estimate_frf(fs, u_all, v_all, nperseg=int(seg), mode=mode)
        keep = (frf.freq_hz >= lo) & (frf.freq_hz <= hi)
        G = frf.G[keep]
        f = frf.freq_hz[keep]
        coh = frf.coherence[keep]
        meta = dict(frf.meta)
    else:
        # One rectangular-window segment per period; only the excited lines are estimated.
        fgrid, U, V = segment_spectra(fs, u_all, v_all, nperseg=seg, noverlap=0, window="boxcar")
        code = classify_segments(U)
        U, V = U[:, lines - 1], V[:, lines - 1]    # segment_spectra drops the DC bin
        G, coh, navg = h1_mimo(U, V) if mode == "mimo" else h1_siso(U, V, code)
        f = fgrid[lines - 1]
        meta = {"estimator": "H1", "mode": mode, "nperseg": seg, "fs_hz": fs, "window": "boxcar",
                "noverlap": 0, "averages": navg, "periods_per_run": periods - 1}
    if zoh == "compensate":
        G = G / zoh_response(f, fs)[:, None, None]
    meta.update({"experiment": "simulated", "stage": stage.name, "seconds": float(seconds),
                 "amplitude_v": float(amplitude), "band_hz": [lo, hi], "excite": excite, "signal": signal,
                 "seed": int(seed), "zoh": zoh, "effects": effects if effects is not None else "all"})
    return FRF(freq_hz=f, G=G, coherence=coh, meta=meta)
