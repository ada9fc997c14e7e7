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


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except (ValueError, FileNotFoundError, IsADirectoryError) as exc:
        # ConfigError / FormatError subclass ValueError: one line, exit code 2.
        print(f"nanoscan {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except NanoscanError as exc:
        # DesignError / SimulationError: the work could not be done; say why in one line.
        print(f"nanoscan {args.command}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
