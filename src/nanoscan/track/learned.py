"""The learned-signal file ``nanoscan.learned/1`` (NPZ): a feedforward learned by ILC, and its scan.

Arrays: ``signal`` (k0 + N, 2) — the feedforward over lead-in and raster (volts at the plant
input for ``injection = "plant"``, metres of loop reference for ``"reference"``); ``coef_re``,
``coef_im`` (K, 2) and ``k`` (K,) — the learned correction's line-rate harmonics; ``meta`` —
JSON with the format, the scan it belongs to (rate, range, lines, sample rate, shape, lead-in
samples), the SHA-256 of the controller, the injection and the learning history. A file is
refused (one line) for a scan that differs in any of these.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nanoscan.formats.files import atomic_path
from nanoscan.errors import ConfigError, FormatError
from nanoscan.formats.files import read_npz

FORMAT = "nanoscan.learned/1"
SCAN_KEYS = ("rate_hz", "range_m", "lines", "fs_hz", "shape", "lead_in_samples", "injection", "controller_sha256")


@dataclass(frozen=True)
class LearnedSignal:
    """A learned feedforward and the scan it was learned on.

    Attributes
    ----------
    signal : (k0 + N, 2) ndarray
        The feedforward (V at the plant input, or m of loop reference; see ``injection``).
    coef : (K, 2) complex ndarray
        The learned correction's harmonics (on top of the model inverse).
    k : (K,) int ndarray
        Their harmonic numbers.
    scan : dict
        ``rate_hz, range_m, lines, fs_hz, shape, lead_in_samples, injection, controller_sha256``.
    history : dict
        The learning record (iterations, error history, stop reason, convergence check).
    """

    signal: np.ndarray
    coef: np.ndarray
    k: np.ndarray
    scan: dict
    history: dict = field(default_factory=dict)

    def check_matches(self, scan: dict, *, source: str = "learned signal") -> None:
        """Raise a one-line ConfigError if ``scan`` is not the scan this signal was learned on.

        Parameters
        ----------
        scan : dict
            The same keys as ``self.scan``, for the scan about to run.
        source : str
            Name of the file, for the message.

        Raises
        ------
        ConfigError
            Naming the first key that differs, both values.
        """
        for key in SCAN_KEYS:
            mine, theirs = self.scan.get(key), scan.get(key)
            same = (math.isclose(float(mine), float(theirs), rel_tol=1e-9)
                    if isinstance(mine, (int, float)) and isinstance(theirs, (int, float)) else mine == theirs)
            if not same:
                what = "controller" if key == "controller_sha256" else key
                raise ConfigError(f"{source}: learned for {what} = {_short(mine)}, this scan has {what} = "
                                  f"{_short(theirs)}; learn it again for this scan (nanoscan scan ... --feedforward ilc)")


def _short(v):
    return f"{v[:12]}..." if isinstance(v, str) and len(v) == 64 else repr(v)


def save_learned(learned: LearnedSignal, path) -> Path:
    """Write ``learned`` to ``path`` (NPZ, atomically); return the path.

    Parameters
    ----------
    learned : LearnedSignal
        The signal.
    path : str or Path
        Destination (``.npz``).

    Returns
    -------
    Path
    """
    meta = {"format": FORMAT, "scan": learned.scan, "history": learned.history}
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, signal=learned.signal, coef_re=learned.coef.real, coef_im=learned.coef.imag,
                                k=learned.k, meta=np.array(json.dumps(meta)))
    return path


def load_learned(path) -> LearnedSignal:
    """Return the :class:`LearnedSignal` stored at ``path``.

    Parameters
    ----------
    path : str or Path
        A ``nanoscan.learned/1`` NPZ file.

    Returns
    -------
    LearnedSignal

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    FormatError
        If it is not a learned-signal file (one line naming the file and the problem).
    """
    path = Path(path)
    data = read_npz(path, "learned-signal file")
    try:
        meta = json.loads(str(data["meta"]))
        signal = np.asarray(data["signal"], dtype=float)
        coef = np.asarray(data["coef_re"], dtype=float) + 1j * np.asarray(data["coef_im"], dtype=float)
        k = np.asarray(data["k"], dtype=np.int64)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise FormatError(f"{path}: not a nanoscan learned-signal file: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else None
        raise FormatError(f"{path}: format must be {FORMAT!r}; got {got!r}")
    if signal.ndim != 2 or signal.shape[1] != 2 or not np.all(np.isfinite(signal)):
        raise FormatError(f"{path}: signal must be a finite (N, 2) array; got shape {signal.shape}")
    if coef.shape != (k.size, 2):
        raise FormatError(f"{path}: coef must have shape ({k.size}, 2); got {coef.shape}")
    scan = meta.get("scan")
    if not isinstance(scan, dict) or any(key not in scan for key in SCAN_KEYS):
        raise FormatError(f"{path}: meta.scan must have the keys {', '.join(SCAN_KEYS)}")
    return LearnedSignal(signal=signal, coef=coef, k=k, scan=scan, history=meta.get("history", {}))
