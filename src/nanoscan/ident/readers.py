"""The measured inputs of identification, CSV or MATLAB, chosen by the file's suffix.

``.mat`` (any case): :mod:`nanoscan.ident.matfiles`; anything else: the FRF CSV
(:func:`nanoscan.formats.read_frf_csv`) or the log CSV (:func:`nanoscan.ident.logs.read_log_csv`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from nanoscan.errors import ArgumentError
from nanoscan.formats import FRF, read_frf_csv
from nanoscan.ident.logs import read_log_csv
from nanoscan.ident.matfiles import FRF_MAT_NAMES, LOG_MAT_NAMES, read_frf_mat, read_log_mat


def is_mat(path) -> bool:
    """Return whether ``path`` names a MATLAB file (suffix ``.mat``, any case)."""
    return Path(path).suffix.lower() == ".mat"


def _mat_names_only_for_mat(path, mat_names: dict | None) -> None:
    """Refuse variable names (not None) given for a file that is not ``.mat``: they would be ignored."""
    given = sorted(k for k, v in (mat_names or {}).items() if v is not None)
    if given and not is_mat(path):
        raise ArgumentError(f"mat_names: variable names apply to .mat files only; got {given} for {path}"[:300])


def read_frf(path, *, mat_names: dict | None = None) -> FRF:
    """Return the FRF in ``path``: FRF CSV, or a MATLAB file for a ``.mat`` suffix.

    Parameters
    ----------
    path : str or os.PathLike
        The FRF file.
    mat_names : dict, optional
        Variable names of a ``.mat`` file, keys ``freq``, ``frf``, ``coherence`` (defaults
        :data:`~nanoscan.ident.matfiles.FRF_MAT_NAMES`; a ``coherence`` given here must exist).
        Only for a ``.mat`` file: a name (not None) given with another file is refused.

    Returns
    -------
    FRF
        The 2x2 response [V/V] at its frequencies [Hz], with coherence if the file has one.

    Raises
    ------
    FileNotFoundError, FormatError
        As :func:`~nanoscan.formats.read_frf_csv` / :func:`~nanoscan.ident.matfiles.read_frf_mat`.
    ArgumentError
        ``mat_names`` names a variable and ``path`` is not a ``.mat`` file.
    """
    _mat_names_only_for_mat(path, mat_names)
    if is_mat(path):
        names = {**FRF_MAT_NAMES, **{k: v for k, v in (mat_names or {}).items() if v is not None}}
        required = bool(mat_names and mat_names.get("coherence"))
        return read_frf_mat(path, **names, coherence_required=required)
    return read_frf_csv(path)


def read_log(path, *, mat_names: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (t [s], u [V], v [V]) from a log CSV or, for a ``.mat`` suffix, a MATLAB file.

    Parameters
    ----------
    path : str or os.PathLike
        The log file.
    mat_names : dict, optional
        Variable names of a ``.mat`` log, keys ``t``, ``u``, ``v`` (defaults
        :data:`~nanoscan.ident.matfiles.LOG_MAT_NAMES`). Only for a ``.mat`` file, as in :func:`read_frf`.

    Returns
    -------
    tuple
        As :func:`~nanoscan.ident.logs.read_log_csv`: t (N,), u (N, 2), v (N, 2).

    Raises
    ------
    FileNotFoundError, FormatError
        As :func:`~nanoscan.ident.logs.read_log_csv` / :func:`~nanoscan.ident.matfiles.read_log_mat`.
    ArgumentError
        ``mat_names`` names a variable and ``path`` is not a ``.mat`` file.
    """
    _mat_names_only_for_mat(path, mat_names)
    if is_mat(path):
        return read_log_mat(path, **{**LOG_MAT_NAMES, **{k: v for k, v in (mat_names or {}).items() if v is not None}})
    return read_log_csv(path)
