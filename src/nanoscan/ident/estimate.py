"""The H1 FRF estimator (Welch averaging) for 2-input 2-output time records.

With segments k (Hann window, 50 % overlap by default, mean removed), DFTs U_k (2,) and V_k (2,)
per frequency, and averages over segments written <.>:

    one input excited at a time ("siso"):  G_ab = <V_a conj(U_b)> / <|U_b|^2>,
        ordinary coherence g2_ab = |<V_a conj(U_b)>|^2 / (<|U_b|^2> <|V_a|^2>),
        over the segments in which only input b is excited;
    both inputs excited ("mimo"):  G = S_vu S_uu^-1 with S_vu = <V U^H>, S_uu = <U U^H>,
        multiple coherence of output a: g2_a = S_vu[a] S_uu^-1 S_vu[a]^H / <|V_a|^2>,
        stored in both columns of row a.

Note: ``scipy.signal.csd(x, y)`` is <conj(X) Y>, so S_vu[a, b] = csd(u_b, v_a) and
S_uu[b, c] = csd(u_c, u_b); taken naively the matrices come out transposed. Here the
spectra are formed directly from the segment DFTs, which also lets "auto" classify the
segments of a log where the inputs were excited one after the other.
"""
from __future__ import annotations

import numpy as np
from scipy.signal import get_window

from nanoscan.errors import ConfigError
from nanoscan.formats import FRF

#: An input counts as excited in a segment if its power is above this fraction of its
#: largest segment power (-40 dB).
ACTIVE_FRACTION = 1e-4
#: Fewest samples of a record: two segments of the shortest default segment (32 samples, 16 lines).
MIN_SAMPLES = 64
#: Largest magnitude [V] of a recorded value: far above any real record, and low enough that the
#: squared segment spectra (|x|^2 n^2 with n up to 1e50 samples) stay finite in float64.
MAX_ABS_V = 1e100


def _fs_from(t_or_fs, n: int) -> float:
    """Return the sample rate [Hz] from a rate or from uniformly spaced sample times [s]."""
    try:
        arr = np.asarray(t_or_fs, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"fs_hz must be a number or t an array of times; got {type(t_or_fs).__name__}") from None
    if arr.ndim == 0:
        fs_hz = float(arr)
        if not np.isfinite(fs_hz) or fs_hz <= 0:
            raise ConfigError(f"fs must be a finite sample rate > 0 Hz; got {t_or_fs!r}")
        return fs_hz
    if arr.shape != (n,):
        raise ConfigError(f"t must have one time per sample, shape ({n},); got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError("t must be finite (no NaN or inf)")
    d = np.diff(arr)
    dt_s = float(np.median(d))
    if not dt_s > 0:
        raise ConfigError(f"t must increase; median step is {dt_s}")
    dev = float(np.max(np.abs(d - dt_s)))
    if dev > 1e-3 * dt_s:
        k = int(np.argmax(np.abs(d - dt_s)))
        raise ConfigError(f"t must be uniformly sampled (step {dt_s:g} s); step {k} is {d[k]:g} s")
    fs_hz = 1.0 / dt_s
    if not np.isfinite(fs_hz):
        raise ConfigError(f"t must have a step that gives a finite sample rate; step {dt_s:g} s")
    return fs_hz


def default_nperseg(n: int) -> int:
    """Return the default segment length for a record of ``n`` samples.

    The largest power of 2 <= n / 32, within [256, 65536], and at most the largest power of 2
    <= n / 2 (so that short records still give three half-overlapping segments); 32 below
    :data:`MIN_SAMPLES`.
    """
    if n < MIN_SAMPLES:
        return 32
    p = int(min(max(2 ** int(np.floor(np.log2(n / 32))), 256), 65536))
    return min(p, 2 ** int(np.floor(np.log2(n / 2))))


def _segments(x: np.ndarray, nperseg: int, step: int) -> np.ndarray:
    nseg = 1 + (x.shape[0] - nperseg) // step
    idx = np.arange(nperseg)[None, :] + step * np.arange(nseg)[:, None]
    return x[idx]  # (nseg, nperseg, 2)


def segment_spectra(fs_hz, u, v, *, nperseg, noverlap=None, window="hann"):
    """Return (freq_hz, U, V): windowed segment DFTs, U, V of shape (nseg, F, 2), F bins > 0 Hz.

    Parameters
    ----------
    fs_hz : float
        Sample rate [Hz].
    u, v : ndarray, shape (N, 2)
        Inputs and outputs [V].
    nperseg : int
        Segment length [samples].
    noverlap : int, optional
        Overlap [samples] (default nperseg // 2).
    window : str
        A ``scipy.signal.get_window`` name.

    Returns
    -------
    freq_hz : ndarray, shape (F,)
        Bin frequencies [Hz] above 0.
    U, V : ndarray, shape (nseg, F, 2)
        Segment DFTs of the mean-removed, windowed inputs and outputs [V].

    Raises
    ------
    ConfigError
        ``noverlap`` outside [0, nperseg - 1].
    """
    if noverlap is None:
        noverlap = nperseg // 2
    if not 0 <= noverlap < nperseg:
        raise ConfigError(f"noverlap must be in [0, {nperseg - 1}]; got {noverlap}")
    step = nperseg - noverlap
    win = get_window(window, nperseg)[None, :, None]
    us = _segments(u, nperseg, step)
    vs = _segments(v, nperseg, step)
    us = (us - us.mean(axis=1, keepdims=True)) * win
    vs = (vs - vs.mean(axis=1, keepdims=True)) * win
    U = np.fft.rfft(us, axis=1)[:, 1:, :]
    V = np.fft.rfft(vs, axis=1)[:, 1:, :]
    f = np.fft.rfftfreq(nperseg, 1.0 / fs_hz)[1:]
    return f, U, V


def classify_segments(U: np.ndarray) -> np.ndarray:
    """Return (nseg,) int codes: 0 = only u_x excited, 1 = only u_y, 2 = both, -1 = neither.

    Parameters
    ----------
    U : ndarray, shape (nseg, F, 2)
        Segment DFTs of the inputs [V].

    Returns
    -------
    ndarray of int, shape (nseg,)
        An input counts as excited where its power is above :data:`ACTIVE_FRACTION` of its
        largest segment power.
    """
    P = np.sum(np.abs(U) ** 2, axis=1)  # (nseg, 2)
    top = P.max(axis=0)
    act = P > ACTIVE_FRACTION * np.where(top > 0, top, np.inf)
    code = np.full(P.shape[0], -1)
    code[act[:, 0] & ~act[:, 1]] = 0
    code[~act[:, 0] & act[:, 1]] = 1
    code[act[:, 0] & act[:, 1]] = 2
    return code


def h1_siso(U, V, code):
    """Return (G, coh, averages): column b from the segments where only input b is excited.

    Parameters
    ----------
    U, V : ndarray, shape (nseg, F, 2)
        Segment DFTs of the inputs and outputs [V].
    code : ndarray of int, shape (nseg,)
        :func:`classify_segments` of ``U``.

    Returns
    -------
    G : ndarray, shape (F, 2, 2)
        H1 estimate [V/V].
    coh : ndarray, shape (F, 2, 2)
        Ordinary coherence [-] of each channel.
    averages : list of int
        Segments averaged per input.

    Raises
    ------
    ConfigError
        No segment excites one of the inputs alone.
    """
    nseg, F, _ = U.shape
    G = np.zeros((F, 2, 2), complex)
    coh = np.zeros((F, 2, 2))
    navg = []
    for b in range(2):
        sel = code == b
        if sel.sum() < 1:
            raise ConfigError(f"no segment excites u_{'xy'[b]} alone; one-at-a-time estimation needs at least one "
                             "(use mode='mimo' for simultaneous excitation)")
        Ub = U[sel, :, b]
        Suu = np.mean(np.abs(Ub) ** 2, axis=0)
        for a in range(2):
            Va = V[sel, :, a]
            Svu = np.mean(Va * np.conj(Ub), axis=0)
            Svv = np.mean(np.abs(Va) ** 2, axis=0)
            with np.errstate(invalid="ignore", divide="ignore"):
                G[:, a, b] = np.where(Suu > 0, Svu / np.where(Suu > 0, Suu, 1.0), 0.0)
                c = np.abs(Svu) ** 2 / (Suu * Svv)
            coh[:, a, b] = np.nan_to_num(c, nan=0.0)
        navg.append(int(sel.sum()))
    return G, np.clip(coh, 0.0, 1.0), navg


def h1_mimo(U, V):
    """Return (G, coh, averages) of the matrix H1 estimate G = S_vu S_uu^-1 over all segments.

    Parameters
    ----------
    U, V : ndarray, shape (nseg, F, 2)
        Segment DFTs of the inputs and outputs [V].

    Returns
    -------
    G : ndarray, shape (F, 2, 2)
        H1 estimate [V/V].
    coh : ndarray, shape (F, 2, 2)
        Multiple coherence [-] of output a, in both columns of row a.
    averages : list of int
        Segments averaged, per input.

    Raises
    ------
    ConfigError
        The input cross-spectral matrix is singular (condition > 1e8) at some frequency.
    """
    nseg = U.shape[0]
    Suu = np.einsum("kfb,kfc->fbc", U, np.conj(U)) / nseg      # <U U^H>
    Svu = np.einsum("kfa,kfb->fab", V, np.conj(U)) / nseg      # <V U^H>
    Svv = np.mean(np.abs(V) ** 2, axis=0)                      # (F, 2)
    cond = np.linalg.cond(Suu)
    bad = ~(cond < 1e8)
    if np.any(bad):
        raise ConfigError(f"the inputs are not jointly excited: the input cross-spectral matrix is singular at "
                         f"{int(bad.sum())} of {bad.size} frequencies (condition > 1e8); excite both inputs with "
                         "uncorrelated signals, or use mode='siso' for one input at a time")
    G = np.linalg.solve(np.transpose(Suu, (0, 2, 1)), np.transpose(Svu, (0, 2, 1)))
    G = np.transpose(G, (0, 2, 1))                             # G Suu = Svu
    # Multiple coherence of output a: G[a] Suu G[a]^H / Svv[a] (= Svu[a] Suu^-1 Svu[a]^H / Svv[a]).
    num = np.real(np.einsum("fab,fbc,fac->fa", G, Suu, np.conj(G)))
    with np.errstate(invalid="ignore", divide="ignore"):
        g2 = np.nan_to_num(num / Svv, nan=0.0)
    coh = np.repeat(np.clip(g2, 0.0, 1.0)[:, :, None], 2, axis=2)
    return G, coh, [nseg, nseg]


def _check_records(u, v, mode):
    """Return u, v as float arrays after the shape, finiteness and mode checks."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    if u.ndim != 2 or u.shape[1] != 2:
        raise ConfigError(f"u must have shape (N, 2) (columns u_x, u_y); got {u.shape}")
    if v.shape != u.shape:
        raise ConfigError(f"v must have the shape of u {u.shape}; got {v.shape}")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
        raise ConfigError("u and v must be finite (no NaN or inf)")
    big = max(float(np.max(np.abs(u), initial=0.0)), float(np.max(np.abs(v), initial=0.0)))
    if big > MAX_ABS_V:
        raise ConfigError(f"u and v must lie within +-{MAX_ABS_V:g} V (their spectra would overflow); got {big:.3g}")
    if mode not in ("auto", "siso", "mimo"):
        raise ConfigError(f"mode must be 'auto', 'siso' or 'mimo'; got {mode!r}")
    if u.shape[0] < MIN_SAMPLES:
        raise ConfigError(f"the record has {u.shape[0]} samples; the FRF estimate needs at least {MIN_SAMPLES} "
                          "(two segments of 32 samples)")
    return u, v


def _check_outputs_move(v):
    """Refuse an output that never moves: its FRF row would be zero (no response recorded)."""
    for a, name in enumerate(("v_x", "v_y")):
        col = v[:, a]
        if not np.any(col != col[0]):
            raise ConfigError(f"output {name} is constant ({col[0]:g} V) in all {col.size} samples: the record "
                              "holds no response on it, and its FRF would be zero")


def estimate_frf(t_or_fs=None, u=None, v=None, *, nperseg=None, mode="auto", noverlap=None, window="hann",
                 fs_hz=None) -> FRF:
    """Return the H1 estimate of the 2x2 FRF (with coherence) from time records u, v.

    Parameters
    ----------
    t_or_fs : float or array (N,)
        The sample rate [Hz], or the sample times [s] (uniform). Give this or ``fs_hz``.
    u, v : array (N, 2)
        Inputs u_x, u_y [V] and outputs v_x, v_y [V], N >= :data:`MIN_SAMPLES`.
    nperseg : int, optional
        Segment length [samples] (default :func:`default_nperseg`: largest power of 2 <= N / 32).
    mode : {"auto", "siso", "mimo"}
        "siso": inputs excited one at a time (segments where only input b is excited give
        column b); "mimo": both at once, matrix form; "auto": "siso" when each input has
        segments of its own and they outnumber the segments with both, else "mimo".
    noverlap : int, optional
        Overlap [samples] (default nperseg // 2).
    window : str
        Any ``scipy.signal.get_window`` name (default "hann"; "boxcar" for periodic signals
        with one period per segment).
    fs_hz : float, optional
        The sample rate [Hz] (the keyword form of ``t_or_fs``).

    Returns
    -------
    FRF
        At the positive bin frequencies [Hz], G [V/V] and coherence; ``meta`` holds
        estimator, mode, nperseg, fs_hz, window, noverlap, averages and the segment counts.

    Raises
    ------
    ConfigError
        Bad shapes, NaN/inf, fewer than 64 samples, non-uniform or decreasing times, a bad
        ``nperseg`` / ``noverlap`` / ``mode``, an output that never moves, or inputs that do
        not excite what the mode needs. One line naming the value.
    """
    if (t_or_fs is None) == (fs_hz is None):
        raise ConfigError("give the sample rate (fs_hz) or the sample times (t), exactly one")
    u, v = _check_records(u, v, mode)
    n = u.shape[0]
    fs_hz = _fs_from(t_or_fs if fs_hz is None else fs_hz, n)
    if nperseg is None:
        nperseg = default_nperseg(n)
    if isinstance(nperseg, bool) or not isinstance(nperseg, (int, np.integer)) or not 16 <= nperseg <= n:
        raise ConfigError(f"nperseg must be an integer in [16, {n}] (the record length); got {nperseg!r}")
    f, U, V = segment_spectra(fs_hz, u, v, nperseg=int(nperseg), noverlap=noverlap, window=window)
    code = classify_segments(U)
    counts = {k: int(np.sum(code == c)) for k, c in (("x", 0), ("y", 1), ("both", 2), ("none", -1))}
    if mode == "auto":
        single = counts["x"] > 0 and counts["y"] > 0 and counts["x"] + counts["y"] > counts["both"]
        mode = "siso" if single else "mimo"
    G, coh, navg = h1_siso(U, V, code) if mode == "siso" else h1_mimo(U, V)
    _check_outputs_move(v)
    meta = {"estimator": "H1", "mode": mode, "nperseg": int(nperseg), "fs_hz": fs_hz, "window": window,
            "noverlap": int(nperseg // 2 if noverlap is None else noverlap), "averages": navg,
            "segments": counts}
    return FRF(freq_hz=f, G=G, coherence=coh, meta=meta)
