"""The top-level command line: its command table, its fast start and its pipe handling."""
import argparse
import subprocess
import sys

import pytest

from nanoscan.cli import entry as cli


def _registered(module: str) -> set:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    __import__(module, fromlist=["register"]).register(sub)
    return set(sub.choices)


def test_command_table_names_exactly_what_the_parts_register():
    built, missing = cli.available_parts()
    assert missing == []
    registered = {name: module for module in built for name in _registered(module)}
    assert registered == cli._COMMANDS


def test_a_command_imports_its_own_part_only():
    code = ("import sys; from nanoscan.cli import entry; entry.build_parser(['stage', 'show', 'yong2009']); "
            "print(sorted(m for m in sys.modules if m.startswith('nanoscan.cli.') and m != 'nanoscan.cli.entry'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['nanoscan.cli.stage']"


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_help_lists_every_command():
    out = subprocess.run([sys.executable, "-m", "nanoscan", "--help"], capture_output=True, text=True).stdout
    for name in cli._COMMANDS:
        assert name in out


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_a_closed_pipe_is_not_an_error_message():
    p = subprocess.run(f"{sys.executable} -m nanoscan stage dump yong2009 | head -1", shell=True,
                       capture_output=True, text=True)
    assert p.stdout.strip() != "" and "Broken pipe" not in p.stderr and "Traceback" not in p.stderr
