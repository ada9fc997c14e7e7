"""C identifiers: the one check of a prefix for generated C (controllers, stage headers, Q-format code)."""
from __future__ import annotations

import re

from nanoscan.errors import ConfigError

#: C keywords and standard names a prefix must not collide with.
_C_RESERVED = frozenset({
    "auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else",
    "enum", "extern", "float", "for", "goto", "if", "inline", "int", "long", "register",
    "restrict", "return", "short", "signed", "sizeof", "static", "struct", "switch",
    "typedef", "union", "unsigned", "void", "volatile", "while", "_Bool", "_Complex",
    "_Imaginary", "main", "errno", "assert", "isfinite",
})
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def check_c_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is a usable C identifier prefix.

    Parameters
    ----------
    prefix : str
        The prefix of every exported C name.

    Returns
    -------
    str
        ``prefix``.

    Raises
    ------
    ConfigError
        Not a C identifier, a C keyword or standard name, reserved (``__``, ``_X``), or over 40 characters.
    """
    if not isinstance(prefix, str) or not _IDENT.match(prefix):
        raise ConfigError(f"prefix must be a C identifier ([A-Za-z_][A-Za-z0-9_]*); got {prefix!r}")
    if prefix in _C_RESERVED:
        raise ConfigError(f"prefix must not be a C keyword or standard name; got {prefix!r}")
    if prefix.startswith("__") or (prefix.startswith("_") and prefix[1:2].isupper()):
        raise ConfigError(f"prefix must not start with '__' or '_' + capital (reserved in C); got {prefix!r}")
    if len(prefix) > 40:
        raise ConfigError(f"prefix must be at most 40 characters; got {len(prefix)}")
    return prefix
