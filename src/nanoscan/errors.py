"""Exceptions of nanoscan. All subclass the builtins, so ``except ValueError`` works."""


class NanoscanError(Exception):
    """Base class of nanoscan's own errors."""


class ConfigError(NanoscanError, ValueError):
    """A stage description, model or controller file is invalid.

    The message is one line naming the key, the allowed range and the bad value.
    """


class FormatError(NanoscanError, ValueError):
    """A data file (FRF CSV, log CSV, JSON) cannot be read; names the line or key."""


class DesignError(NanoscanError, RuntimeError):
    """A controller design failed a check; says which check and by how much."""


class SimulationError(NanoscanError, RuntimeError):
    """A simulation diverged or could not run; names the sample."""
