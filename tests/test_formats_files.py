"""formats.files: atomic writes that respect what they replace, output checks, run sets, readers."""
import json
import os
import stat

import pytest

from nanoscan.errors import FormatError, OutputError
from nanoscan.formats import files
from nanoscan.formats.files import (
    RUN_MANIFEST, atomic_path, check_outputs, read_json, read_text, run_set, write_json_atomic, write_text_atomic,
)


def _one_line(exc_info):
    msg = str(exc_info.value)
    assert msg and "\n" not in msg
    return msg


# -- atomic writes: issue 15 item 5 ---------------------------------------------------------

def test_replacing_a_file_keeps_its_mode(tmp_path):
    p = tmp_path / "secret.json"
    p.write_text("{}")
    os.chmod(p, 0o600)
    write_json_atomic(p, {"a": 1})
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
    assert json.loads(p.read_text()) == {"a": 1}


def test_new_file_gets_the_umask_mode(tmp_path):
    old = os.umask(0o027)
    try:
        write_text_atomic(tmp_path / "n.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "n.txt").st_mode) == 0o640


def test_symlink_output_is_refused_and_left_alone(tmp_path):
    target = tmp_path / "target.txt"
    target.write_text("keep")
    link = tmp_path / "link.txt"
    link.symlink_to(target)
    with pytest.raises(OutputError, match=r"link\.txt is a symbolic link") as e:
        write_text_atomic(link, "new", what="--out")
    assert _one_line(e).startswith("--out:")
    assert link.is_symlink() and target.read_text() == "keep"


def test_fifo_output_is_refused(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match=r"pipe is a FIFO"):
        write_text_atomic(fifo, "x")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert sorted(os.listdir(tmp_path)) == ["pipe"]


def test_directory_as_output_file_is_refused(tmp_path):
    with pytest.raises(OutputError, match=r"is a directory"):
        write_text_atomic(tmp_path, "x")


def test_empty_output_path_is_one_line():
    with pytest.raises(OutputError, match=r"--out: the output path is empty") as e:
        write_text_atomic("", "x", what="--out")
    _one_line(e)


def test_interrupted_write_leaves_the_old_file(tmp_path):
    p = tmp_path / "f.txt"
    p.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(p) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert p.read_text() == "old" and os.listdir(tmp_path) == ["f.txt"]


def test_json_writer_never_writes_nan(tmp_path):
    write_json_atomic(tmp_path / "m.json", {"a": float("inf"), "b": [float("nan"), 1.0]})
    assert json.loads((tmp_path / "m.json").read_text(), parse_constant=lambda c: pytest.fail(c)) == \
        {"a": None, "b": [None, 1.0]}


def test_unwritable_directory_is_one_line(tmp_path, monkeypatch):
    # root ignores permission bits, so make mkstemp fail as a read-only directory does
    def deny(*a, **k):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(files.tempfile, "mkstemp", deny)
    with pytest.raises(OutputError, match=r"cannot write .*Permission denied") as e:
        write_text_atomic(tmp_path / "x.txt", "x")
    _one_line(e)


# -- check_outputs: issue 15 items 3 and 5 --------------------------------------------------

def test_output_that_is_an_input_is_refused(tmp_path):
    f = tmp_path / "f.csv"
    f.write_text("data")
    with pytest.raises(OutputError, match=r"--out: .*f\.csv is also an input") as e:
        check_outputs({"--out": f}, inputs=[f])
    _one_line(e)
    # another spelling of the same file, and a hard link
    with pytest.raises(OutputError, match="also an input"):
        check_outputs(tmp_path / "." / "f.csv", inputs=[str(f)])
    os.link(f, tmp_path / "g.csv")
    with pytest.raises(OutputError, match="also an input"):
        check_outputs(tmp_path / "g.csv", inputs=[f])
    assert f.read_text() == "data"


def test_check_outputs_accepts_new_and_regular_paths(tmp_path):
    (tmp_path / "old.json").write_text("{}")
    check_outputs({"--out": tmp_path / "old.json", "--plot": tmp_path / "new" / "deeper" / "p.png", "--x": None},
                  inputs=["yong2009", tmp_path / "absent.csv"])
    assert not (tmp_path / "new").exists()  # nothing created by the check


@pytest.mark.parametrize("make,match", [
    (lambda p: p.mkdir(), "is a directory"),
    (lambda p: os.mkfifo(p), "is a FIFO"),
    (lambda p: p.symlink_to("/etc/passwd"), "is a symbolic link"),
])
def test_check_outputs_refuses_non_files(tmp_path, make, match):
    p = tmp_path / "out"
    make(p)
    with pytest.raises(OutputError, match=match):
        check_outputs({"--out": p})


def test_check_outputs_refuses_a_file_in_the_directory_path(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(OutputError, match=r"afile is a regular file, not a directory"):
        check_outputs(tmp_path / "afile" / "out.json")


def test_check_outputs_refuses_two_outputs_on_one_path(tmp_path):
    with pytest.raises(OutputError, match=r"--plot: .* is also given as --out"):
        check_outputs({"--out": tmp_path / "a", "--plot": tmp_path / "a"})


def test_check_outputs_refuses_unwritable_directory(tmp_path, monkeypatch):
    def deny(*a, **k):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(files.tempfile, "mkstemp", deny)
    with pytest.raises(OutputError, match=r"cannot write in .*Permission denied"):
        check_outputs(tmp_path / "x.json")


def test_check_outputs_directory_rules(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match=r"is a regular file; the output must be a directory"):
        check_outputs((), dirs={"--out": tmp_path / "file"})
    run = tmp_path / "run"
    run.mkdir()
    (run / "frf.csv").write_text("x")
    with pytest.raises(OutputError, match=r"input .*frf\.csv lies inside the output directory"):
        check_outputs((), inputs=[run / "frf.csv"], dirs=run)


# -- run_set: issue 15 item 4 ---------------------------------------------------------------

def test_run_set_swaps_in_a_complete_set(tmp_path):
    out = tmp_path / "report"
    with run_set(out) as tmp:
        (tmp / "a.txt").write_text("1")
        (tmp / "b.txt").write_text("1")
    assert sorted(os.listdir(out)) == sorted([RUN_MANIFEST, "a.txt", "b.txt"])
    doc = json.loads((out / RUN_MANIFEST).read_text())
    assert doc["files"] == ["a.txt", "b.txt"] and len(doc["run_id"]) == 32
    # the second run writes only a.txt: b.txt of the old run goes, a user's note stays
    (out / "notes.md").write_text("mine")
    with run_set(out) as tmp:
        (tmp / "a.txt").write_text("2")
    assert sorted(os.listdir(out)) == sorted([RUN_MANIFEST, "a.txt", "notes.md"])
    assert (out / "a.txt").read_text() == "2" and (out / "notes.md").read_text() == "mine"
    assert sorted(os.listdir(tmp_path)) == ["report"]  # no staging or old directory left


def test_interrupted_run_leaves_the_old_set(tmp_path):
    out = tmp_path / "report"
    with run_set(out) as tmp:
        (tmp / "index.html").write_text("old report")
        (tmp / "model.json").write_text("old model")
    with pytest.raises(KeyboardInterrupt):
        with run_set(out) as tmp:
            (tmp / "model.json").write_text("new model")
            raise KeyboardInterrupt
    assert (out / "model.json").read_text() == "old model" and (out / "index.html").read_text() == "old report"
    assert sorted(os.listdir(tmp_path)) == ["report"]


def test_run_set_owned_patterns_drop_stale_files_of_a_legacy_directory(tmp_path):
    out = tmp_path / "c"
    out.mkdir()
    (out / "ctrl.c").write_text("old")
    (out / "vectors.csv").write_text("stale")
    (out / "README").write_text("user")
    with run_set(out, owned=("*.c", "*.h", "vectors.csv")) as tmp:
        (tmp / "ctrl.c").write_text("new")
    assert sorted(os.listdir(out)) == sorted([RUN_MANIFEST, "README", "ctrl.c"])


def test_run_set_on_an_existing_file_is_one_line(tmp_path):
    f = tmp_path / "report.html"
    f.write_text("x")
    with pytest.raises(OutputError, match=r"--out: .*report\.html is a regular file; the output must be a directory") as e:
        run_set(f)
    _one_line(e)
    assert f.read_text() == "x"


# -- readers: issue 15 items 3 and 7 --------------------------------------------------------

def test_read_text_accepts_a_byte_order_mark(tmp_path):
    p = tmp_path / "bom.txt"
    p.write_bytes(b"\xef\xbb\xbfhello")
    assert read_text(p) == "hello"


def test_non_utf8_file_names_the_file(tmp_path):
    p = tmp_path / "latin1.csv"
    p.write_bytes("freq_hz,\xe9\n".encode("latin-1"))
    with pytest.raises(FormatError, match=r"latin1\.csv: not UTF-8 text \(byte 0xe9 at offset 8\)") as e:
        read_text(p, "FRF file")
    _one_line(e)


def test_unreadable_input_names_the_file(tmp_path, monkeypatch):
    p = tmp_path / "locked.json"
    p.write_text("{}")
    real = type(p).read_bytes

    def deny(self):
        if self.name == "locked.json":
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)
    monkeypatch.setattr(type(p), "read_bytes", deny)
    with pytest.raises(FormatError, match=r"model file .*locked\.json: permission denied") as e:
        read_json(p, "model file")
    _one_line(e)


def test_deeply_nested_json_is_one_line(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(FormatError, match=r"deep\.json: not valid JSON here: nested too deeply") as e:
        read_json(p)
    _one_line(e)


def test_directory_as_input_is_one_line(tmp_path):
    with pytest.raises(FormatError, match="is a directory, not a file"):
        read_json(tmp_path, "model file")


def test_missing_input_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"model file not found: .*nope\.json"):
        read_json(tmp_path / "nope.json", "model file")


# -- one set of output rules for run directories: issue 21 item 4 ----------------------------

@pytest.mark.parametrize("folder, words", [("/", "file system root"), (".", "the current folder"),
                                           ("..", "a parent of the current folder")])
def test_run_directory_that_cannot_be_replaced_is_refused(tmp_path, monkeypatch, folder, words):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    with pytest.raises(OutputError, match=words) as e:
        check_outputs((), dirs={"--out": folder})
    _one_line(e)
    assert sorted(os.listdir(work)) == []          # nothing written


def test_run_directory_holding_an_input_is_refused_even_when_new_inside(tmp_path):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "s.toml").write_text("x")
    with pytest.raises(OutputError, match=r"input .*s\.toml lies inside the output directory"):
        check_outputs((), inputs=[tmp_path / "o" / "s.toml"], dirs={"--out": tmp_path / "o"})
    # a parent of the input, two levels up, is refused as well
    with pytest.raises(OutputError, match="lies inside the output directory"):
        check_outputs((), inputs=[tmp_path / "o" / "s.toml"], dirs={"--out": tmp_path})


def _dead_pid() -> int:
    import subprocess
    import sys
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_leftovers_of_a_killed_run_are_removed_by_the_next_run(tmp_path):
    out = tmp_path / "report"
    rs = run_set(out)
    host = files._host_tag()
    dead, live = _dead_pid(), os.getppid()
    stale = tmp_path / f".report.staging-{host}-{dead}-abc"
    alive = tmp_path / f".report.staging-{host}-{live}-def"
    other_host = tmp_path / f".report.staging-elsewhere-{dead}-ghi"
    for d in (stale, alive, other_host):
        d.mkdir()
        (d / "half.json").write_text("{")
    with rs as tmp:
        write_text_atomic(tmp / "index.html", "<html>")
    assert not stale.exists()                      # its process is gone: removed
    assert alive.exists() and other_host.exists()  # a live run's, or another host's: kept
    assert (out / "index.html").read_text() == "<html>"


def test_a_run_killed_during_its_swap_keeps_the_old_set_and_the_users_files(tmp_path):
    # Killed between "old run away" and "new run in": the old set (and a file the user put in
    # it) sits in the old directory, and --out is gone. The next run puts it back first.
    out = tmp_path / "report"
    with run_set(out) as tmp:
        write_text_atomic(tmp / "index.html", "v1")
    (out / "my_notes.txt").write_text("mine")
    old = tmp_path / f".report.old-{files._host_tag()}-{_dead_pid()}-xyz"
    os.rename(out, old)
    with run_set(out) as tmp:
        write_text_atomic(tmp / "index.html", "v2")
    assert not old.exists()
    assert (out / "my_notes.txt").read_text() == "mine"
    assert (out / "index.html").read_text() == "v2"


def test_a_run_killed_after_its_swap_carries_the_users_files(tmp_path):
    # Killed after "new run in" but before the user's files were carried over.
    out = tmp_path / "report"
    with run_set(out) as tmp:
        write_text_atomic(tmp / "index.html", "v1")
    old = tmp_path / f".report.old-{files._host_tag()}-{_dead_pid()}-xyz"
    os.rename(out, old)
    (old / "my_notes.txt").write_text("mine")
    out.mkdir()
    (out / "index.html").write_text("v2")
    with run_set(out) as tmp:
        write_text_atomic(tmp / "index.html", "v3")
    assert not old.exists()
    assert (out / "my_notes.txt").read_text() == "mine"
    assert (out / "index.html").read_text() == "v3"
