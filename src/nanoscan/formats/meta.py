"""Values read from the ``meta`` record of a user's file: a null is a missing key, and a default says so.

A model written by another tool, or by ``nanoscan identify`` on an FRF without a ``# fs_hz``
line, holds ``"fs_hz": null``. ``dict.get("fs_hz", default)`` returns that None, not the
default (issue 26 item 1). Every read of a value from a user file's ``meta`` goes through
:func:`meta_value`: a missing key and a null both take the documented default, with one
warning (``DefaultUsedWarning``) that names the key, the file and the default.
"""
from __future__ import annotations

import math
import warnings

from nanoscan.errors import FormatError
from nanoscan.formats.frf_csv import SAMPLE_RATE_RANGE_TEXT, is_sample_rate


class DefaultUsedWarning(UserWarning):
    """A value was missing (or null) in a user's file and its documented default was used."""


def meta_value(meta, key: str, default, *, where: str = "file", why: str = "", kind=None,
               warn: bool = True, record: list | None = None, stacklevel: int = 2):
    """Return ``meta[key]``, or ``default`` when the key is missing or null (warning once, naming the default).

    Parameters
    ----------
    meta : dict or None
        The ``meta`` record of a user's file (None: no record at all).
    key : str
        The key to read.
    default : object
        The documented default; returned when ``key`` is missing or null.
    where : str
        The file (or record) named in the warning and in errors.
    why : str
        Where the default comes from (``"the paper's loop rate"``), for the warning.
    kind : {None, "positive", "sample_rate", "integer>=0"}
        Check of a present value: a finite number > 0, a sample rate in ``SAMPLE_RATE_RANGE_HZ``
        (``formats.frf_csv``), or an integer >= 0 (None: no check).
    warn : bool
        Warn when the default is used.
    record : list, optional
        When the default is used, its one-line message is appended here too (for a run's report).
    stacklevel : int
        Of the warning (2: the caller of ``meta_value``).

    Returns
    -------
    object
        The value, or ``default``.

    Raises
    ------
    FormatError
        A present value fails ``kind`` (one line naming the file, the key and the value).
    """
    value = meta.get(key) if isinstance(meta, dict) else None
    if value is None:
        line = (f"{where}: meta.{key} is {'null' if isinstance(meta, dict) and key in meta else 'missing'}; "
                f"using the default {default!r}" + (f" ({why})" if why else ""))
        if warn:
            warnings.warn(line, DefaultUsedWarning, stacklevel=stacklevel)
        if record is not None:
            record.append(line)
        return default
    if kind == "positive":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
        if not ok:
            raise FormatError(f"{where}: meta.{key} must be a finite number > 0 (or null for the default "
                              f"{default!r}); got {value!r}"[:300])
    elif kind == "sample_rate":
        if not is_sample_rate(value):
            raise FormatError(f"{where}: meta.{key} must be a number in {SAMPLE_RATE_RANGE_TEXT} (or null for the "
                              f"default {default!r}); got {value!r}"[:300])
    elif kind == "integer>=0":
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise FormatError(f"{where}: meta.{key} must be an integer >= 0 (or null for the default "
                              f"{default!r}); got {value!r}"[:300])
    return value


__all__ = ["DefaultUsedWarning", "meta_value"]
