"""The ``nanoscan`` command line.

Each part of the toolkit registers its own subcommands from a ``cli`` module
(``nanoscan.<part>.cli.register(subparsers)``), so parts are developed and tested
separately. Bad input exits with code 2 and a one-line message, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from nanoscan.errors import NanoscanError

# Modules providing subcommands; a part not built yet is listed by `nanoscan --help`.
_PARTS = [
    "nanoscan.stage.cli",
    "nanoscan.ident.cli",
    "nanoscan.design.cli",
    "nanoscan.scan.cli",
    "nanoscan.noise.cli",
    "nanoscan.export.cli",
    "nanoscan.experiments.cli",
    "nanoscan.image.cli",
    "nanoscan.robust.cli",
    "nanoscan.sweep.cli",
]


def available_parts() -> tuple[list[str], list[str]]:
    """Return (built, missing) lists of the CLI part modules."""
    built, missing = [], []
    for name in _PARTS:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:
            found = False
        (built if found else missing).append(name)
    return built, missing


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level argument parser with every built part registered."""
    parser = argparse.ArgumentParser(
        prog="nanoscan",
        description="High-speed nanopositioning control toolkit (after Yong, Liu & Moheimani).",
    )
    parser.add_argument("--version", action="version", version="nanoscan 0.1.0")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    built, _ = available_parts()
    for name in built:
        importlib.import_module(name).register(sub)
    return parser


def _os_error_line(exc: OSError) -> str:
    """Return one line for an OSError: its reason and the file it names."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    names = [f for f in (exc.filename, exc.filename2) if f is not None]
    return reason + (": " + " -> ".join(repr(str(f)) for f in names) if names else "")


#: OSErrors that say the user named a path that cannot be used: bad input, exit 2.
_PATH_ERRORS = (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError, PermissionError)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return the process exit code.

    Exit codes (``docs/errors.md``): 0 success; 2 bad input (ConfigError, FormatError,
    OutputError and other ValueErrors; a path that does not exist, exists already, is a
    directory or cannot be read or written; input nested too deep to read); 1 work that could
    not be done (DesignError, SimulationError, another OSError such as a full disk); 130
    interrupted. Every error is one line on stderr, never a traceback.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except ValueError as exc:
        # ConfigError / FormatError / OutputError subclass ValueError: one line, exit code 2.
        return _fail(args, f"error: {_one_line(exc)}", 2)
    except _PATH_ERRORS as exc:
        return _fail(args, f"error: {_os_error_line(exc)}", 2)
    except RecursionError:
        return _fail(args, "error: input nested too deeply to read (RecursionError); "
                           "nanoscan files are at most a few levels deep", 2)
    except NanoscanError as exc:
        # DesignError / SimulationError: the work could not be done; say why in one line.
        return _fail(args, f"{type(exc).__name__}: {_one_line(exc)}", 1)
    except OSError as exc:
        return _fail(args, f"error: {_os_error_line(exc)}", 1)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


def _one_line(exc: BaseException) -> str:
    """Return the message of ``exc`` on one line."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _fail(args, text: str, code: int) -> int:
    print(f"nanoscan {args.command}: {text}", file=sys.stderr)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
