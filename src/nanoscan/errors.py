"""Exceptions of nanoscan. All subclass the builtins, so ``except ValueError`` works.

Which error means what, and the exit code the CLI gives it, is in ``docs/errors.md``:
ConfigError, FormatError and OutputError are bad input (exit 2); DesignError and
SimulationError are work that could not be done (exit 1).
"""


class NanoscanError(Exception):
    """Base class of nanoscan's own errors."""


class ConfigError(NanoscanError, ValueError):
    """A stage description, model or controller file is invalid.

    The message is one line naming the key, the allowed range and the bad value.
    """


class FormatError(NanoscanError, ValueError):
    """A data file (FRF CSV, log CSV, JSON) cannot be read; names the file and the line or key."""


class OutputError(NanoscanError, ValueError):
    """An output path cannot be written as asked; names the path and the reason.

    Raised before any work starts (``nanoscan.formats.check_outputs``) and by the atomic
    writers: the path is a symbolic link, a FIFO or another special file, a directory where
    a file is expected (or a file where a directory is), one of the command's inputs, or its
    directory cannot be created or written.
    """


class DesignError(NanoscanError, RuntimeError):
    """A controller design failed a check; says which check and by how much."""


class SimulationError(NanoscanError, RuntimeError):
    """A simulation diverged or could not run; names the sample."""
