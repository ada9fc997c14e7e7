"""The top-level CLI's error contract and `reproduce`'s outputs (issue 15, items 3 and 4).

Oracle: the promise of docs/errors.md — one line on stderr, exit 2 for bad input, 1 for work
that could not be done, and a run directory that holds one whole run, old or new.
"""
import errno
import re
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from nanoscan import cli
from nanoscan.cli import experiments as ecli
from nanoscan.experiments import reproduce as rp
from _cli import run_nanoscan


@pytest.mark.parametrize("exc,code,words", [
    (PermissionError(errno.EACCES, "Permission denied", "/ro/model.json"), 2, "Permission denied: '/ro/model.json'"),
    (FileExistsError(errno.EEXIST, "File exists", "out/paper"), 2, "File exists: 'out/paper'"),
    (IsADirectoryError(errno.EISDIR, "Is a directory", "figs"), 2, "Is a directory: 'figs'"),
    (RecursionError("maximum recursion depth exceeded"), 2, "nested too deeply"),
    (OSError(errno.ENOSPC, "No space left on device", "out/frf.csv"), 1, "No space left on device: 'out/frf.csv'"),
    (OSError(errno.EINVAL, "Invalid argument", ""), 1, "Invalid argument: ''"),
])
def test_os_errors_become_one_line_with_their_exit_code(monkeypatch, capsys, exc, code, words):
    def raiser(args):
        raise exc
    monkeypatch.setattr(ecli, "_reproduce", raiser)
    assert cli.main(["reproduce", "--out", "x"]) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("nanoscan reproduce: ") and words in err, err
    assert "Traceback" not in err


def _run(*args, timeout=300):
    return run_nanoscan(*args, timeout=timeout)


def test_reproduce_out_naming_a_file_is_one_line_exit_2_before_any_work(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("mine")
    t0 = time.perf_counter()
    p = _run("reproduce", "--out", f, "--fast")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "must be a directory" in p.stderr, p.stderr
    assert "[1/" not in p.stderr and time.perf_counter() - t0 < 30 and f.read_text() == "mine"


def test_stage_frf_with_an_empty_out_is_one_line_exit_2(tmp_path):
    p = _run("stage", "frf", "yong2009", "--out", "")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "--out" in p.stderr, p.stderr


@pytest.fixture
def unwritable_dir(tmp_path):
    """A directory this process cannot create files in (root ignores mode 0555: use sysfs then)."""
    d = tmp_path / "ro"
    d.mkdir()
    os.chmod(d, 0o555)
    try:
        fd, probe = tempfile.mkstemp(dir=d)
        os.close(fd)
        os.unlink(probe)
    except OSError:
        yield d
    else:
        sysfs = Path("/sys/kernel")
        try:
            fd, probe = tempfile.mkstemp(dir=sysfs)
            os.close(fd)
            os.unlink(probe)
            pytest.skip("no unwritable directory available to this user")
        except OSError:
            yield sysfs
    os.chmod(d, 0o755)


def test_reproduce_into_an_unwritable_directory_fails_before_the_work(unwritable_dir):
    t0 = time.perf_counter()
    p = _run("reproduce", "--out", unwritable_dir / "run", "--fast")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "cannot" in p.stderr, p.stderr
    assert "[1/" not in p.stderr and time.perf_counter() - t0 < 30


def test_export_c_into_an_unwritable_directory_is_one_line_exit_2(unwritable_dir, tmp_path):
    from nanoscan.formats import controller_json as ctl
    from nanoscan.export import examples

    cf = tmp_path / "k.json"
    ctl.save(examples.notch_integral(), cf)
    p = _run("export-c", cf, "--out", unwritable_dir / "gen", "--vectors", "100")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "cannot" in p.stderr, p.stderr


def test_noise_plot_into_an_unwritable_directory_fails_before_the_analysis(unwritable_dir, tmp_path):
    from nanoscan.formats import controller_json as ctl
    from nanoscan.export import examples

    cf = tmp_path / "k.json"
    ctl.save(examples.notch_integral(), cf)
    p = _run("noise", "yong2009", "--controller", cf, "--seconds", "60", "--plot", unwritable_dir / "n.png")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "--plot" in p.stderr, p.stderr


def _fake_steps(tmp_marker):
    """Two cheap steps: the first writes the run's model, the second is interrupted."""
    def write_model(st):
        (st.dir / "model.json").write_text('{"new": true}')
        return "model"

    def interrupted(st):
        tmp_marker.write_text("reached")
        raise KeyboardInterrupt
    return (("identify", write_model), ("design", interrupted))


def test_interrupted_reproduce_leaves_the_previous_run_whole(tmp_path, monkeypatch):
    # issue 15.4: an interrupted run left its new model.json beside the old, complete-looking report
    out = tmp_path / "paper"
    out.mkdir()
    old = {"report.html": "<html>old run</html>", "metrics.json": '{"old": true}', "model.json": '{"old": true}'}
    for name, text in old.items():
        (out / name).write_text(text)
    marker = tmp_path / "marker"
    monkeypatch.setattr(rp, "STEPS", _fake_steps(marker))
    with pytest.raises(KeyboardInterrupt):
        rp.reproduce(out, fast=True, progress=False)
    assert marker.read_text() == "reached"
    assert {p.name: p.read_text() for p in out.iterdir() if p.is_file()} == old
    assert not [p for p in tmp_path.iterdir() if "staging" in p.name]     # no staging directory left


def test_a_failed_step_replaces_the_old_run_with_the_new_partial_one(tmp_path, monkeypatch):
    out = tmp_path / "paper"
    out.mkdir()
    (out / "report.html").write_text("<html>old run</html>")
    (out / "controller.json").write_text('{"old": true}')
    (out / "notes.txt").write_text("the user's own file")

    def boom(st):
        raise RuntimeError("synthetic failure")
    monkeypatch.setattr(rp, "STEPS", (_fake_steps(tmp_path / "m")[0], ("design", boom)))
    with pytest.raises(rp.StepError, match="design.*synthetic failure"):
        rp.reproduce(out, fast=True, progress=False)
    assert json.loads((out / "model.json").read_text()) == {"new": True}
    assert json.loads((out / "metrics.json").read_text())["failed_step"] == "design"
    assert "old run" not in (out / "report.html").read_text()
    assert not (out / "controller.json").exists()          # the old run's controller is not mixed in
    assert (out / "notes.txt").read_text() == "the user's own file"


class _Terminal(__import__("io").StringIO):
    def isatty(self):
        return True


def test_the_steps_are_numbered_and_timed_on_a_terminal_and_silent_elsewhere(tmp_path, monkeypatch):
    from nanoscan import progress

    def write_model(st):
        (st.dir / "model.json").write_text('{"new": true}')
        return "model written"
    monkeypatch.setattr(rp, "STEPS", (("identify", write_model), ("design", lambda st: None)))
    monkeypatch.setattr(rp, "BEYOND", ())
    term, pipe = _Terminal(), __import__("io").StringIO()
    try:
        progress.configure(enabled=None, stream=term)
        rp.reproduce(tmp_path / "on-a-terminal", fast=True)
        progress.configure(enabled=None, stream=pipe)       # not a terminal: nothing
        rp.reproduce(tmp_path / "piped", fast=True)
    finally:
        progress.configure(enabled=False)
    assert pipe.getvalue() == ""
    kept = [line.split("\r")[-1] for line in term.getvalue().split("\n") if line.strip()]
    assert re.fullmatch(r"\[1/2\] identify: done in \d+\.\d s: model written", kept[0]), kept
    assert re.fullmatch(r"\[2/2\] design: done in \d+\.\d s", kept[1]), kept
    assert kept[2].startswith(f"wrote {tmp_path / 'on-a-terminal' / 'report.html'} and ")
    assert "[1/2] identify" in term.getvalue().split("\n")[0]       # drawn while the step ran
