"""FRFs and time-domain logs in MATLAB ``.mat`` files (``scipy.io.loadmat``; docs/frf-format.md).

An FRF file holds a frequency vector [Hz] (K values), the complex response as K x 2 x 2 or
2 x 2 x K (MATLAB's ``frd`` ResponseData layout; when K = 2 the first is taken) with
G(k, a, b) = v_a / u_b, and optionally the coherence in the same layout. A log file holds
the sample times [s] (N values) and the inputs and outputs [V] as N x 2 (or 2 x N) arrays.
The variable names are arguments (``--mat-freq``, ``--mat-frf``, ``--mat-coherence`` on
``identify``; ``--mat-t``, ``--mat-u``, ``--mat-v`` on ``frf-from-logs``). MATLAB v4, v6 and v7
files are read; v7.3 (HDF5) files are refused with a message (save with ``-v7``).
"""
from __future__ import annotations

import faulthandler
import io
import os
import pickle
import select
import signal
from pathlib import Path

import numpy as np

from nanoscan.errors import FormatError, InputNotFoundError
from nanoscan.formats import FRF
from nanoscan.formats.frf_csv import SAMPLE_RATE_RANGE_TEXT, is_sample_rate

#: Default variable names of an FRF .mat file.
FRF_MAT_NAMES = {"freq": "freq_hz", "frf": "G", "coherence": "coherence"}
#: Default variable names of a log .mat file.
LOG_MAT_NAMES = {"t": "t", "u": "u", "v": "v"}
#: Longest a .mat file may take to parse [s] before it is refused (a damaged file can loop).
PARSE_TIMEOUT_S = 60.0


def _parse(data: bytes) -> dict:
    # scipy.io is imported lazily (about 0.4 s): `identify` on a CSV FRF needs none of it.
    # _parse_isolated imports it before forking, so a child finds it loaded.
    import scipy.io

    return scipy.io.loadmat(io.BytesIO(data), squeeze_me=False, mat_dtype=False, struct_as_record=True)


def _parse_isolated(data: bytes) -> tuple[str, object]:
    """Return ("ok", variables) or ("error", reason): ``loadmat`` run in a forked child process.

    scipy's compiled MAT-file reader can crash the interpreter (a segmentation fault, found by
    tests/test_ident_readers_property.py on files with flipped bytes) or loop on a damaged file;
    in a child the crash or the hang becomes a one-line refusal. Without ``os.fork`` (Windows)
    the file is parsed in this process.
    """
    if not hasattr(os, "fork"):
        try:
            return "ok", _parse(data)
        except Exception as exc:  # noqa: BLE001 - scipy's parser raises many types on a damaged file
            return "error", " ".join(str(exc).split())[:120] or type(exc).__name__
    import scipy.io  # noqa: F401  (imported lazily, see _parse; here before the fork, once per process)

    rd, wr = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: parse, send the result, leave without running any exit handlers
        try:
            os.close(rd)
            faulthandler.disable()          # a crash here is expected and reported by the parent
            try:
                out = ("ok", _parse(data))
            except Exception as exc:  # noqa: BLE001 - as above
                out = ("error", " ".join(str(exc).split())[:120] or type(exc).__name__)
            with os.fdopen(wr, "wb") as fh:
                fh.write(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))
        finally:
            os._exit(0)
    os.close(wr)
    chunks, timed_out = [], False
    with os.fdopen(rd, "rb") as fh:
        while True:
            if not select.select([fh], [], [], PARSE_TIMEOUT_S)[0]:
                timed_out = True
                os.kill(pid, signal.SIGKILL)
                break
            chunk = fh.read1(1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
    _, status = os.waitpid(pid, 0)
    if timed_out:
        return "error", f"parsing took more than {PARSE_TIMEOUT_S:g} s"
    if os.WIFSIGNALED(status) or not chunks:
        sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else 0
        return "error", f"scipy's reader crashed on it (signal {sig})"
    return pickle.loads(b"".join(chunks))  # our own child's result


def _load(path, what: str) -> dict:
    """Return the variables of the .mat file at ``path``; every failure is one FormatError line."""
    path = Path(path)
    if not path.exists():
        raise InputNotFoundError(f"{what} not found: {path}")
    if path.is_dir():
        raise FormatError(f"{what} {path}: is a directory, not a file")
    try:
        data = path.read_bytes()
    except PermissionError:
        raise FormatError(f"{what} {path}: permission denied (cannot read it)") from None
    except OSError as exc:
        raise FormatError(f"{what} {path}: cannot be read ({exc.strerror or exc})") from None
    if b"MATLAB 7.3" in data[:128]:
        raise FormatError(f"{what} {path}: a MATLAB v7.3 (HDF5) file; save it with -v7 "
                          "(scipy.io.loadmat reads v4, v6 and v7)")
    kind, out = _parse_isolated(data)
    if kind != "ok":
        raise FormatError(f"{what} {path}: not a readable MATLAB .mat file ({out})")
    return out


def _numeric(path, mats: dict, name: str, *, complex_ok: bool, what: str) -> np.ndarray:
    """Return variable ``name`` as a finite float (or complex) array; FormatError naming it otherwise."""
    if name not in mats:
        have = sorted(k for k in mats if not k.startswith("__"))
        raise FormatError(f"{what} {path}: no variable {name!r} (has: {', '.join(have) or 'none'}); "
                          "name it with the --mat-* options")
    x = mats[name]
    if not isinstance(x, np.ndarray) or x.dtype.kind not in "biufc":
        kind = getattr(getattr(x, "dtype", None), "kind", type(x).__name__)
        raise FormatError(f"{what} {path}: variable {name!r} must be a numeric array; got {kind!r} "
                          "(a cell, struct, string or object)")
    if x.dtype.kind == "c" and not complex_ok:
        raise FormatError(f"{what} {path}: variable {name!r} must be real; it is complex")
    x = x.astype(complex if x.dtype.kind == "c" else float)
    if not np.all(np.isfinite(x)):
        raise FormatError(f"{what} {path}: variable {name!r} holds NaN or inf")
    return x


def _vector(path, x, name: str, what: str) -> np.ndarray:
    if x.ndim > 2 or (x.ndim == 2 and min(x.shape) > 1) or x.size < 1:
        raise FormatError(f"{what} {path}: variable {name!r} must be a vector; got shape {x.shape}")
    return x.ravel()


def _frf_array(path, x, name: str, K: int, what: str) -> np.ndarray:
    if x.shape == (K, 2, 2):
        return x
    if x.shape == (2, 2, K):
        return np.transpose(x, (2, 0, 1))
    raise FormatError(f"{what} {path}: variable {name!r} must be {K} x 2 x 2 or 2 x 2 x {K} "
                      f"(K = the length of the frequency vector); got {' x '.join(map(str, x.shape))}")


def read_frf_mat(path, *, freq: str = "freq_hz", frf: str = "G", coherence: str | None = "coherence",
                 coherence_required: bool = False) -> FRF:
    """Return the FRF stored in the MATLAB file at ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        A MATLAB v4/v6/v7 ``.mat`` file.
    freq : str
        Name of the frequency vector [Hz] (K values, > 0, increasing).
    frf : str
        Name of the complex response [V/V], K x 2 x 2 or 2 x 2 x K.
    coherence : str or None
        Name of the coherence [-] (same layout, values in [0, 1]); absent: no coherence
        (unless ``coherence_required``). None: do not read one. A scalar variable ``fs_hz``
        (the sample rate [Hz]), if present, goes into ``meta``.
    coherence_required : bool
        Refuse a file without the ``coherence`` variable (the name was given explicitly).

    Returns
    -------
    FRF
        With ``meta`` {"source": path, "format": "mat", "variables": {...}}.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    FormatError
        The file is not a readable .mat file, a variable is missing, not numeric, of the
        wrong shape or not finite, or the FRF check fails (one line naming file and variable).
    """
    what = "FRF file"
    mats = _load(path, what)
    f = _vector(path, _numeric(path, mats, freq, complex_ok=False, what=what), freq, what)
    G = _frf_array(path, _numeric(path, mats, frf, complex_ok=True, what=what), frf, f.size, what)
    coh = None
    if coherence is not None and (coherence in mats or coherence_required):
        coh = _frf_array(path, _numeric(path, mats, coherence, complex_ok=False, what=what), coherence, f.size, what)
    meta = {"source": str(path), "format": "mat", "variables": {"freq": freq, "frf": frf,
                                                                   "coherence": coherence if coh is not None else None}}
    if "fs_hz" in mats:                        # the sample rate, if the file records one: checked as a CSV's header
        fs_hz = mats["fs_hz"]
        ok = isinstance(fs_hz, np.ndarray) and fs_hz.size == 1 and fs_hz.dtype.kind in "iuf"
        if not ok or not is_sample_rate(float(fs_hz.ravel()[0])):
            shown = fs_hz.ravel()[:3].tolist() if isinstance(fs_hz, np.ndarray) and fs_hz.dtype.kind in "iufb" else type(fs_hz).__name__
            raise FormatError(f"{what} {path}: variable 'fs_hz' must be one finite number > 0 in {SAMPLE_RATE_RANGE_TEXT} "
                              f"(the sample rate, the stage loader's range); got {shown!r}"[:300])
        meta["fs_hz"] = float(fs_hz.ravel()[0])
        meta["header"] = {"fs_hz": meta["fs_hz"]}
    try:
        return FRF(freq_hz=f, G=G, coherence=coh, meta=meta)
    except FormatError as exc:
        raise FormatError(f"{what} {path}: {exc}") from None


def _columns2(path, x, name: str, n: int, what: str) -> np.ndarray:
    if x.shape == (n, 2):
        return x
    if x.shape == (2, n):
        return x.T
    raise FormatError(f"{what} {path}: variable {name!r} must be {n} x 2 or 2 x {n} "
                      f"(n = the length of the time vector); got {' x '.join(map(str, x.shape))}")


def read_log_mat(path, *, t: str = "t", u: str = "u", v: str = "v") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (t, u, v) of a time-domain log stored in the MATLAB file at ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        A MATLAB v4/v6/v7 ``.mat`` file.
    t : str
        Name of the sample times [s] (N values).
    u : str
        Name of the inputs u_x, u_y [V], N x 2 (or 2 x N).
    v : str
        Name of the outputs v_x, v_y [V], N x 2 (or 2 x N).

    Returns
    -------
    t : ndarray, shape (N,)
        Sample times [s].
    u, v : ndarray, shape (N, 2)
        Inputs and outputs [V].

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    FormatError
        The file is not a readable .mat file, or a variable is missing, not real and
        numeric, of the wrong shape or not finite (one line naming file and variable).
    """
    what = "log file"
    mats = _load(path, what)
    tt = _vector(path, _numeric(path, mats, t, complex_ok=False, what=what), t, what)
    uu = _columns2(path, _numeric(path, mats, u, complex_ok=False, what=what), u, tt.size, what)
    vv = _columns2(path, _numeric(path, mats, v, complex_ok=False, what=what), v, tt.size, what)
    return tt, uu, vv
