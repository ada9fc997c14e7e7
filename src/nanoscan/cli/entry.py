"""The ``nanoscan`` command line.

Each part of the toolkit registers its own subcommands from a module of ``nanoscan.cli``
(``nanoscan.cli.<part>.register(subparsers)``), so parts are developed and tested separately.
Bad input exits with code 2 and a one-line message, never a traceback.

Before any command loads numpy, the CLI limits the BLAS/OpenMP threads of its own process to one
(on a small machine a thread per core oversubscribes: ``identify`` ran 4x slower). The
environment decides otherwise: ``NANOSCAN_THREADS=N`` (N threads; 0: the libraries' own default,
a thread per core), or an ``OPENBLAS_NUM_THREADS``/``OMP_NUM_THREADS``/... the user set, which is
then left as it is. Progress is shown on stderr when it is a terminal, unless ``--quiet``.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import os
import signal
import sys
import warnings

from nanoscan import progress
from nanoscan.errors import ConfigError, NanoscanError

# Modules providing subcommands; a part not built yet is listed by `nanoscan --help`.
_PARTS = [
    "nanoscan.cli.stage",
    "nanoscan.cli.ident",
    "nanoscan.cli.design",
    "nanoscan.cli.scan",
    "nanoscan.cli.noise",
    "nanoscan.cli.export_c",
    "nanoscan.cli.export_hdl",
    "nanoscan.cli.experiments",
    "nanoscan.cli.image",
    "nanoscan.cli.robust",
    "nanoscan.cli.sweep",
    "nanoscan.cli.check",
]


# The commands of each part, so that a command imports its own part only: registering every
# part loads scipy, python-control and matplotlib (~2 s), which `nanoscan identify` and the
# other commands must not pay for the ones they do not run. tests/test_cli_main.py checks that
# this table names exactly the commands the parts register.
_COMMANDS = {
    "stage": "nanoscan.cli.stage",
    "measure-frf": "nanoscan.cli.ident",
    "frf-from-logs": "nanoscan.cli.ident",
    "identify": "nanoscan.cli.ident",
    "design": "nanoscan.cli.design",
    "scan": "nanoscan.cli.scan",
    "noise": "nanoscan.cli.noise",
    "export-c": "nanoscan.cli.export_c",
    "export-hdl": "nanoscan.cli.export_hdl",
    "reproduce": "nanoscan.cli.experiments",
    "pipeline": "nanoscan.cli.experiments",
    "image": "nanoscan.cli.image",
    "robust": "nanoscan.cli.robust",
    "sweep": "nanoscan.cli.sweep",
    "check": "nanoscan.cli.check",
}

#: The variable that sets the CLI's BLAS/OpenMP threads (docs/performance.md, "Threads").
THREADS_VAR = "NANOSCAN_THREADS"
#: The variables BLAS and OpenMP runtimes read for their thread count when they load.
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


def thread_settings(environ) -> dict:
    """Return the thread variables the CLI sets in ``environ``: {} where the user chose already.

    ``NANOSCAN_THREADS=N`` sets every variable to N (0: none, the libraries' default of a thread
    per core); else a thread variable the user set leaves the environment as it is; else one
    thread each.

    Raises
    ------
    ConfigError
        ``NANOSCAN_THREADS`` is not a whole number in [0, 1024].
    """
    raw = environ.get(THREADS_VAR, "").strip()
    if raw:
        n = int(raw) if raw.isdigit() else -1
        if not 0 <= n <= 1024:
            raise ConfigError(f"{THREADS_VAR} must be a whole number of threads in [0, 1024] "
                              f"(0: one per core); got {raw!r}")
        return {} if n == 0 else {v: str(n) for v in THREAD_VARS}
    if any(environ.get(v, "").strip() for v in THREAD_VARS):
        return {}
    return {v: "1" for v in THREAD_VARS}


def limit_threads(environ=None) -> int | None:
    """Limit this process's BLAS/OpenMP threads (``thread_settings``); return the limit, or None.

    The variables are read by the libraries as they load: set here before numpy is imported.
    """
    environ = os.environ if environ is None else environ
    settings = thread_settings(environ)
    if "numpy" not in sys.modules:
        environ.update(settings)
    return int(next(iter(settings.values()))) if settings else None


def _thread_pools(limit: int | None):
    """Return a context limiting the thread pools of libraries loaded already (numpy imported
    before ``main``, as in a test), through threadpoolctl where it is installed; else a null one."""
    if limit is None or "numpy" not in sys.modules:
        return contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits   # optional, and only where numpy is loaded already
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=limit)


def _is_built(name: str) -> bool:
    """True if the CLI part module ``name`` exists (finding it imports its package's __init__)."""
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def available_parts() -> tuple[list[str], list[str]]:
    """Return (built, missing) lists of the CLI part modules."""
    built, missing = [], []
    for name in _PARTS:
        (built if _is_built(name) else missing).append(name)
    return built, missing


def _command_of(argv) -> str | None:
    """Return the subcommand named in ``argv`` (its first word that is one), or None."""
    for word in argv:
        if word in _COMMANDS:
            return word
        if not word.startswith("-"):
            return None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """Return the top-level argument parser.

    Parameters
    ----------
    argv : list of str, optional
        The command line. Where it names a command, only that command's part is registered
        (fast start); otherwise (``--help``, no command, an unknown word) every built part is.
    """
    parser = argparse.ArgumentParser(
        prog="nanoscan",
        description="High-speed nanopositioning control toolkit (after Yong, Liu & Moheimani).",
    )
    parser.add_argument("--version", action="version", version="nanoscan 0.1.0")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress display on stderr (progress is shown only on a terminal anyway)")
    parser.add_argument("--max-memory", metavar="SIZE", default=None,
                        help="refuse a request whose memory estimate exceeds SIZE (e.g. 8G, 512M; default: "
                             "half of the available memory, or NANOSCAN_MAX_MEMORY)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    command = _command_of(argv or [])
    # Only the named command's part is looked for: find_spec imports each part's package
    # (nanoscan.sweep brings dask.distributed, ~0.5 s), which `identify` must not pay for.
    if command and _is_built(_COMMANDS[command]):
        names = [_COMMANDS[command]]
    else:
        names, _ = available_parts()
    for name in names:
        importlib.import_module(name).register(sub)
    _accept_quiet_after_the_command(sub)
    return parser


def _accept_quiet_after_the_command(sub) -> None:
    """Give every (sub)command ``-q/--quiet`` and ``--max-memory`` too, so they may follow the command's words."""
    for parser in sub.choices.values():
        if "--quiet" not in parser._option_string_actions:
            flags = ["--quiet"] + (["-q"] if "-q" not in parser._option_string_actions else [])
            # SUPPRESS: not given after the command keeps what was given before it
            parser.add_argument(*flags, action="store_true", default=argparse.SUPPRESS,
                                help="no progress display")
        if "--max-memory" not in parser._option_string_actions:
            parser.add_argument("--max-memory", metavar="SIZE", default=argparse.SUPPRESS,
                                help="memory limit of the request (e.g. 8G)")
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                _accept_quiet_after_the_command(action)


def _option_actions(parser) -> dict:
    """Return {option string: action} of ``parser`` and of every subcommand parser below it."""
    out = dict(parser._option_string_actions)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out.update(_option_actions(sub))
    return out


def _repeated_option(parser, argv) -> str | None:
    """Return the first option that ``argv`` gives twice where a second value would replace the first
    (store actions; repeatable ones such as ``--disable`` append and are fine), else None."""
    actions = _option_actions(parser)
    seen = {}
    for word in argv:
        if word == "--":
            break
        name = word.split("=", 1)[0]
        action = actions.get(name) if name.startswith("-") else None
        if action is None or isinstance(action, (argparse._AppendAction, argparse._CountAction,
                                                 argparse._HelpAction, argparse._VersionAction)):
            continue
        if action.dest in seen and seen[action.dest] != "-q":
            return f"{seen[action.dest]} / {name}" if seen[action.dest] != name else name
        seen[action.dest] = name
    return None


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
    interrupted (SIGINT), 143 terminated (SIGTERM), at any moment from start-up on: the command's
    ``with`` blocks unwind, so no staging directory is left and an old output stays whole.
    Every error and warning is one line on stderr, never a traceback.
    """
    as_program = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    old_term = _catch_sigterm()
    try:
        rc = _main(argv)
    except (KeyboardInterrupt, Terminated) as exc:   # while the parser and the command's modules load
        rc = _interrupted(_command_of(argv) or "", exc)
    except ImportError as exc:
        # an interrupt inside a C extension's initialization surfaces as that module's ImportError
        if not isinstance(exc.__context__, (KeyboardInterrupt, Terminated)):
            raise
        rc = _interrupted(_command_of(argv) or "", exc.__context__)
    finally:
        _restore_sigterm(old_term)
    if as_program and rc in (130, 143):
        # The with blocks have unwound (nothing half-written is left). An interrupt caught inside a
        # C extension's initialization can leave the interpreter set to die of SIGINT at exit (seen:
        # exit -2 after the one line was printed); end the process now with the code we said.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


class Terminated(BaseException):
    """SIGTERM, raised where the process is (as SIGINT raises KeyboardInterrupt), so that every
    ``with`` block unwinds: staging directories are removed and the old output stays whole."""


def _on_sigterm(signum, frame):
    raise Terminated()


def _catch_sigterm():
    """Make SIGTERM raise :class:`Terminated` (main thread only); return the old handler."""
    try:
        return signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:            # not the main thread (an in-process caller's worker thread)
        return None


def _restore_sigterm(old) -> None:
    if old is not None:
        signal.signal(signal.SIGTERM, old)


def _interrupted(command: str, exc: BaseException) -> int:
    """Say in one line that the run was interrupted; return 130 (SIGINT) or 143 (SIGTERM)."""
    name, code = ("SIGTERM", 143) if isinstance(exc, Terminated) else ("SIGINT", 130)
    print(f"nanoscan{' ' + command if command else ''}: interrupted ({name}); nothing was written "
          f"beyond what was complete before", file=sys.stderr)
    return code


def _one_line_warnings(command: str):
    """Return a ``warnings.showwarning`` that prints ``nanoscan CMD: warning: ...`` on one line."""
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"nanoscan {command}: warning: {' '.join(str(message).split())}", file=file or sys.stderr)
    return show


def _main(argv: list[str]) -> int:
    try:
        threads = limit_threads()     # before any command module loads numpy
    except ConfigError as exc:
        print(f"nanoscan: error: {exc}", file=sys.stderr)
        return 2
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    twice = _repeated_option(parser, argv)
    if twice and getattr(args, "func", None):
        return _fail(args, f"error: {twice} is given twice; give each option once (the last would win silently)", 2)
    if not getattr(args, "func", None):
        parser.print_help()
        print("nanoscan: error: give a COMMAND (listed above)", file=sys.stderr)
        return 2
    if args.max_memory is not None:
        from nanoscan.formats import memory   # imported lazily: only with --max-memory
        try:
            memory.set_limit(memory.parse_size(args.max_memory, "--max-memory"))
        except ValueError as exc:
            return _fail(args, f"error: {_one_line(exc)}", 2)
    progress.configure(enabled=False if args.quiet else None)
    shown = warnings.showwarning
    warnings.showwarning = _one_line_warnings(args.command)
    try:
        with _thread_pools(threads):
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
    except (KeyboardInterrupt, Terminated) as exc:
        return _interrupted(args.command, exc)
    except BrokenPipeError:
        # `nanoscan ... | head`: the reader left; say nothing more (Python's documented remedy:
        # point stdout at devnull so the interpreter's final flush does not fail again)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    finally:
        progress.configure(enabled=False)   # a caller of main() in-process is left as it was
        warnings.showwarning = shown
        if args.max_memory is not None:
            from nanoscan.formats import memory   # imported lazily: as above
            memory.set_limit(None)
    return int(rc or 0)


def _one_line(exc: BaseException) -> str:
    """Return the message of ``exc`` on one line."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _fail(args, text: str, code: int) -> int:
    print(f"nanoscan {args.command}: {text}", file=sys.stderr)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
