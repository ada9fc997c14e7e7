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


class DivergenceError(SimulationError):
    """A supervised closed loop ran away and the simulator stopped it (``nanoscan.sim.simulate``).

    Attributes
    ----------
    axis : str
        "x" or "y": the axis that ran away first.
    time_s : float
        Time of the sample where the run was stopped [s].
    cause : str
        "saturated" (the DAC output held at its limit) or "envelope" (the error beyond its bound).
    result : object
        The run up to and including that sample (a ``SimResult``), for a study of the runaway.
    """

    def __init__(self, message: str, *, axis: str, time_s: float, cause: str, result=None):
        super().__init__(message)
        self.axis, self.time_s, self.cause, self.result = axis, time_s, cause, result


class MemoryLimitError(ConfigError):
    """A request would need more memory than the limit (``nanoscan.formats.memory``); bad input, exit 2.

    Raised before anything is allocated; the message gives the estimate and the limit.
    """


class UnstableLoopError(SimulationError):
    """A controller's discrete closed loop on the stage as given is unstable (``nanoscan.sim.guard``).

    Raised before anything is simulated; ``--allow-unstable`` (``allow_unstable=True``) runs it anyway.

    Attributes
    ----------
    check : object
        The ``nanoscan.sim.guard.LoopCheck`` behind the message (spectral radius, growth per line).
    """

    def __init__(self, message: str, *, check=None):
        super().__init__(message)
        self.check = check


class ArgumentError(NanoscanError, ValueError):
    """A public function's argument is out of its allowed range; names the argument, the range and the value."""


class ArgumentTypeError(NanoscanError, TypeError):
    """A public function's argument is of the wrong type; names the argument and the type given."""


class InputNotFoundError(NanoscanError, FileNotFoundError):
    """An input file does not exist; names the file and what it was for (bad input, exit 2)."""


class LookupNameError(NanoscanError, KeyError):
    """A name looked up in a nanoscan record (a node of a fixed-point realization, ...) is not there."""


class ToolchainError(NanoscanError, RuntimeError):
    """A C compiler needed to build and run generated code is missing or fails; the message has its output."""


class StepError(NanoscanError, RuntimeError):
    """A pipeline step failed; the message names the step and the cause."""
