"""The ``nanoscan`` command line: one module per command family, above every library package.

``nanoscan.cli.main`` is the entry point (``pyproject.toml``); ``nanoscan.cli.entry.build_parser``
registers the commands of ``nanoscan.cli.<module>``.
"""
from nanoscan.cli.entry import main

__all__ = ["main"]
