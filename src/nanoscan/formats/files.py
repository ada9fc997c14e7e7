"""Reading and writing files safely: atomic writes, run sets, output checks, text and JSON input.

The promise of every nanoscan writer (``docs/errors.md``):

- a file is written to a temporary name beside it and renamed onto its path, so a reader
  never sees half a file and an interrupted write leaves the old file (or none);
- a file that is replaced keeps its permission bits (a 0600 file stays 0600);
- a symbolic link, FIFO, socket or device given as an output is refused, never replaced;
- an output that is one of the command's inputs is refused before any work starts
  (:func:`check_outputs`);
- a run that writes several files writes them into a staging directory and swaps it in at
  the end (:class:`run_set`), so an interrupted run never leaves a mixed set.

Readers (:func:`read_text`, :func:`read_json`) turn every failure to open or decode a file
into one line naming the file: ``FileNotFoundError`` when it is absent, ``FormatError``
otherwise (unreadable, a directory, not UTF-8, JSON nested too deep). A UTF-8 byte-order
mark is accepted.

Examples
--------
>>> from nanoscan.formats import files
>>> files.check_outputs({"--out": "run/model.json"}, inputs=["f.csv"])   # before the work
>>> files.write_json_atomic("run/model.json", {"a": 1})                  # doctest: +SKIP
>>> with files.run_set("report") as tmp:                                 # doctest: +SKIP
...     files.write_text_atomic(tmp / "index.html", "<html>...")
"""
from __future__ import annotations

import json
import os
import shutil
import stat
import tempfile
import time
import uuid
from contextlib import contextmanager
from fnmatch import fnmatch
from pathlib import Path
from typing import Iterable, Iterator, Mapping

from nanoscan.errors import FormatError, InputNotFoundError, OutputError
from nanoscan.formats.jsonvalue import jsonable

#: Name of the manifest that :class:`run_set` writes into every run directory.
RUN_MANIFEST = ".nanoscan-run.json"
RUN_FORMAT = "nanoscan.run/1"


def display(text) -> str:
    """Return ``text`` (a path or key) as it should appear in a one-line message.

    Printable text is returned as it is; anything with a newline, tab or other control
    character is shown as its Python ``repr`` (escaped), so that no message spans two lines.
    """
    s = str(text)
    return s if s.isprintable() else repr(s)


# -- output checks ---------------------------------------------------------------------------

def _kind(st_mode: int) -> str:
    """Return a word for the file type of ``st_mode``."""
    for test, word in ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISDIR, "a directory"),
                       (stat.S_ISREG, "a regular file")):
        if test(st_mode):
            return word
    return "a special file"


def _lstat(path: Path):
    try:
        return os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):  # the directory check then names the culprit
        return None
    except OSError as exc:
        raise OutputError(f"{path}: cannot inspect the output path ({exc.strerror or exc})") from None


def _labelled(outputs, default: str) -> list[tuple[str, Path]]:
    """Return [(label, Path)] from a path, an iterable of paths or a {label: path} mapping."""
    if outputs is None:
        return []
    if isinstance(outputs, (str, os.PathLike)):
        outputs = [outputs]
    items = outputs.items() if isinstance(outputs, Mapping) else ((default, p) for p in outputs)
    out = []
    for label, p in items:
        if p is None:
            continue
        if str(p) == "":
            raise OutputError(f"{label}: the output path is empty; give a path")
        out.append((label, Path(p)))
    return out


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def _check_parent_writable(label: str, path: Path) -> None:
    """Raise OutputError unless the directory of ``path`` exists (or can be made) and is writable."""
    parent = path.parent if str(path.parent) else Path(".")
    probe = parent
    while not os.path.lexists(probe) and probe != probe.parent:
        probe = probe.parent
    if probe.is_symlink() and not probe.exists():
        raise OutputError(f"{label}: cannot create {path}: {probe} is a broken symbolic link")
    if not probe.is_dir():
        raise OutputError(f"{label}: cannot create {path}: {probe} is {_kind(os.stat(probe).st_mode)}, not a directory")
    try:  # a real attempt: os.access says yes to root on a read-only mount
        fd, tmp = tempfile.mkstemp(prefix=".nanoscan-probe.", dir=probe)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"{label}: cannot write in {probe} ({exc.strerror or exc})") from None


def check_outputs(outputs, inputs: Iterable = (), *, dirs=(), what: str = "--out") -> None:
    """Check that the outputs of a command can be written, before its work starts.

    Parameters
    ----------
    outputs : path, iterable of paths or mapping {label: path}
        Files the command will write. A mapping names the option of each in messages
        (``{"--out": args.out, "--plot": args.plot}``); ``None`` entries are skipped.
    inputs : iterable of paths, optional
        Files the command reads. An output that is one of them (same file, also through a
        link or another spelling of the path) is refused. Entries that are not existing
        paths (a preset name such as ``"yong2009"``, ``None``) are ignored.
    dirs : path, iterable of paths or mapping {label: path}, optional
        Directories the command will write (e.g. a :class:`run_set`). They may exist (as a
        directory) or not; an input inside one of them is refused.
    what : str, optional
        Label used for unlabelled paths in messages (default ``"--out"``).

    Raises
    ------
    OutputError
        One line naming the option, the path and the reason: an empty path; a symbolic link,
        FIFO, socket or device; a directory given as a file or a file given as a directory;
        an output that is an input; two outputs naming the same path; a directory that cannot
        be created or written.

    Examples
    --------
    >>> check_outputs({"--out": "model.json"}, inputs=["frf.csv"])      # doctest: +SKIP
    >>> check_outputs("f.csv", inputs=["f.csv"])                        # doctest: +SKIP
    Traceback (most recent call last):
    OutputError: --out: f.csv is also an input; write the result to another file
    """
    files = _labelled(outputs, what)
    folders = _labelled(dirs, what)
    ins = [Path(p) for p in (inputs or ()) if p is not None and str(p) != "" and os.path.lexists(p)]
    for label, folder in folders:
        _check_run_dir(label, folder, ins)
    seen: list[tuple[str, Path]] = []
    for (label, path), is_dir in [(f, False) for f in files] + [(d, True) for d in folders]:
        st = _lstat(path)
        if st is not None:
            kind = _kind(st.st_mode)
            want = stat.S_ISDIR if is_dir else stat.S_ISREG
            if not want(st.st_mode):
                expected = "a directory" if is_dir else "a regular file"
                raise OutputError(f"{label}: {path} is {kind}; the output must be {expected} or a new path")
        for inp in ins:
            if _same_file(path, inp):
                raise OutputError(f"{label}: {path} is also an input; write the result to another file")
        for other_label, other in seen:
            if os.path.abspath(other) == os.path.abspath(path):
                raise OutputError(f"{label}: {path} is also given as {other_label}; each output needs its own path")
        seen.append((label, path))
        _check_parent_writable(label, path if not is_dir or st is None else path / "x")


def _check_run_dir(label: str, folder: Path, inputs: list[Path]) -> None:
    """Refuse a run directory that a run cannot replace as a whole.

    A run directory is renamed away and replaced at the end of a run (:class:`run_set`), or
    filled and resumed (a sweep's results), so it must not be the file system root, the current
    folder or one of its parents, nor hold one of the run's inputs (a parent of an input).
    """
    real = Path(os.path.realpath(folder))
    if real == Path(real.anchor):
        raise OutputError(f"{label}: {display(folder)} is the file system root; give a directory of its own")
    cwd = Path(os.path.realpath(os.getcwd()))
    if cwd == real or real in cwd.parents:
        what = "the current folder" if cwd == real else "a parent of the current folder"
        raise OutputError(f"{label}: {display(folder)} is {what}; give a directory of its own, "
                          f"such as {display(folder)}/run")
    for inp in inputs:
        if _inside(inp, folder):
            raise OutputError(f"{label}: the input {display(inp)} lies inside the output directory "
                              f"{display(folder)}, which a run replaces; move it or choose another directory")


def _inside(p: Path, folder: Path) -> bool:
    try:
        Path(os.path.realpath(p)).relative_to(os.path.realpath(folder))
        return True
    except ValueError:
        return False


# -- atomic writes ---------------------------------------------------------------------------

def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _target_mode(path: Path, label: str) -> int:
    """Return the permission bits the new file gets; refuse a non-regular existing path."""
    st = _lstat(path)
    if st is None:
        return 0o666 & ~_umask()
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(f"{label}: {path} is {_kind(st.st_mode)}; nanoscan replaces only regular files")
    return stat.S_IMODE(st.st_mode)


@contextmanager
def atomic_path(path: str | os.PathLike, *, what: str = "output") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    Nothing half-written is ever left at ``path``: on an exception (or an interrupt) the
    temporary file is removed and ``path`` keeps its previous content (or stays absent).
    A file that is replaced keeps its permission bits; a new one gets ``0666 & ~umask``.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write. Its directory is created if needed.
    what : str, optional
        Name of the output in messages (e.g. ``"--out"``).

    Yields
    ------
    pathlib.Path
        The temporary file to write (it exists, empty).

    Raises
    ------
    OutputError
        ``path`` is empty, a symbolic link, FIFO, directory or other non-regular file, or its
        directory cannot be created or written.

    Examples
    --------
    >>> with atomic_path("fig.png") as tmp:                  # doctest: +SKIP
    ...     fig.savefig(tmp, format="png")
    """
    if str(path) == "":
        raise OutputError(f"{what}: the output path is empty; give a file name")
    path = Path(path)
    mode = _target_mode(path, what)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    except OSError as exc:
        raise OutputError(f"{what}: cannot write {path} ({exc.strerror or exc})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        os.chmod(tmp_path, mode)
        yield tmp_path
        _target_mode(path, what)  # still not a link or FIFO created meanwhile
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_text_atomic(path: str | os.PathLike, text: str, *, what: str = "output") -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically; see :func:`atomic_path` for the rules.

    Raises
    ------
    OutputError
        ``path`` cannot be written (see :func:`atomic_path`).
    """
    with atomic_path(path, what=what) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes_atomic(path: str | os.PathLike, data: bytes, *, what: str = "output") -> None:
    """Write ``data`` to ``path`` atomically; see :func:`atomic_path` for the rules."""
    with atomic_path(path, what=what) as tmp:
        tmp.write_bytes(data)


def write_json_atomic(path: str | os.PathLike, obj, *, what: str = "output") -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically.

    The object goes through :func:`nanoscan.formats.jsonvalue.jsonable` first: numpy values
    become plain numbers and NaN or infinities become ``null`` (JSON has neither), so the
    file is always valid JSON.

    Raises
    ------
    TypeError
        ``obj`` holds a value JSON cannot represent (an object of another class).
    OutputError
        ``path`` cannot be written (see :func:`atomic_path`).
    """
    text = json.dumps(jsonable(obj), indent=2, sort_keys=False, allow_nan=False)
    write_text_atomic(path, text + "\n", what=what)


def save_figure(fig, path, *, dpi: int = 110) -> Path:
    """Write a matplotlib figure to ``path`` atomically (format from the suffix) and close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or os.PathLike
        Output file; ``.png``, ``.svg``, ``.pdf`` choose the format (png when none).
    dpi : int, optional
        Resolution of raster formats.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    import matplotlib.pyplot as plt  # lazily: only where figures are drawn

    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path


# -- run sets --------------------------------------------------------------------------------

class run_set:
    """Write a multi-file run into a staging directory and swap it in as a whole at the end.

    ``with run_set(out_dir) as tmp:`` yields a fresh directory beside ``out_dir``; write every
    file of the run into it. On success the old ``out_dir`` (if any) is renamed away, the
    staging directory renamed onto ``out_dir``, and the old one removed; on an exception or
    an interrupt the staging directory is removed and ``out_dir`` is left as it was. A reader
    thus sees either the whole old run or the whole new one, never a mix.

    Every run directory gets a manifest ``.nanoscan-run.json`` (``run_id``, ``created_utc``,
    ``files``). Entries of an old ``out_dir`` that its manifest does not list and that match
    none of ``owned`` (files the user put there) are carried over into the new directory;
    files of the old run that the new run does not write are dropped (no stale vectors file
    beside new code).

    Parameters
    ----------
    out_dir : str or os.PathLike
        The run directory. It must be a directory or absent (a file there is refused).
    owned : iterable of str, optional
        Glob patterns of names the run owns even in an old directory without a manifest
        (e.g. ``("*.c", "*.h", "vectors.csv")``): these are dropped if not written again.
    what : str, optional
        The option naming ``out_dir`` in messages (default ``"--out"``).

    Attributes
    ----------
    run_id : str
        A fresh identity of this run (uuid4 hex), also written to the manifest.
    path : pathlib.Path
        The staging directory while the block runs.

    Raises
    ------
    OutputError
        ``out_dir`` exists and is not a directory, or its parent cannot be written.

    Examples
    --------
    >>> with run_set("out") as tmp:                                     # doctest: +SKIP
    ...     write_json_atomic(tmp / "metrics.json", metrics)
    ...     save_figure(fig, tmp / "fig.png")
    >>> # out/ now holds metrics.json, fig.png and .nanoscan-run.json, or (after an error) its old files
    """

    def __init__(self, out_dir, *, owned: Iterable[str] = (), what: str = "--out"):
        if str(out_dir) == "":
            raise OutputError(f"{what}: the output directory is empty; give a directory name")
        self.out_dir = Path(out_dir)
        self.owned = tuple(owned)
        self.what = what
        self.run_id = uuid.uuid4().hex
        self.path: Path | None = None
        check_outputs((), dirs={what: self.out_dir})

    def __enter__(self) -> Path:
        parent = self.out_dir.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self._remove_stale()
            self.path = Path(tempfile.mkdtemp(prefix=self._prefix("staging"), dir=parent))
        except OSError as exc:
            raise OutputError(f"{self.what}: cannot create a staging directory in {parent} ({exc.strerror or exc})") from None
        os.chmod(self.path, 0o777 & ~_umask())
        return self.path

    def __exit__(self, exc_type, exc, tb) -> bool:
        staging = self.path
        if exc_type is not None:
            shutil.rmtree(staging, ignore_errors=True)
            return False
        try:
            self._commit(staging)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        return False

    def _old_entries(self) -> tuple[set, bool]:
        """Return (names of the old run, whether it had a manifest)."""
        return self._manifest_files(self.out_dir), (self.out_dir / RUN_MANIFEST).is_file()

    def _commit(self, staging: Path) -> None:
        written = sorted(str(p.relative_to(staging)) for p in staging.rglob("*") if p.is_file())
        manifest = {"format": RUN_FORMAT, "run_id": self.run_id,
                    "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "files": written}
        (staging / RUN_MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
        st = _lstat(self.out_dir)
        if st is None:
            os.rename(staging, self.out_dir)
            return
        if not stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{self.what}: {self.out_dir} is {_kind(st.st_mode)}; the output must be a directory")
        old_run, _ = self._old_entries()
        old = Path(tempfile.mkdtemp(prefix=self._prefix("old"), dir=self.out_dir.parent))
        os.rmdir(old)
        os.rename(self.out_dir, old)           # 1. old run away
        os.rename(staging, self.out_dir)       # 2. new run in: from here on the set is the new one
        self._carry_user_files(old, old_run)   # 3. the user's own files come along
        shutil.rmtree(old, ignore_errors=True)  # 4. the rest of the old run

    def _carry_user_files(self, old: Path, old_run: set) -> None:
        """Move the entries of ``old`` that no run wrote (the user's own files) into ``out_dir``."""
        ours = {n.split("/")[0] for n in old_run} | {RUN_MANIFEST}
        for entry in os.listdir(old):
            if entry in ours or os.path.lexists(self.out_dir / entry):
                continue
            if not any(fnmatch(entry, pat) for pat in self.owned):
                os.rename(old / entry, self.out_dir / entry)

    # Staging and old directories carry the host and PID of the run that made them, so that a
    # later run can tell the leftovers of a killed run (its process gone) from a live one's.
    def _prefix(self, kind: str) -> str:
        return f".{self.out_dir.name}.{kind}-{_host_tag()}-{os.getpid()}-"

    def _remove_stale(self) -> None:
        """Remove the staging / old directories of earlier runs into ``out_dir`` whose process is gone."""
        parent, name = self.out_dir.parent, self.out_dir.name
        for kind in ("staging", "old"):
            for entry in parent.glob(f".{glob_escape(name)}.{kind}-{_host_tag()}-*"):
                pid = _pid_of(entry.name, f".{name}.{kind}-{_host_tag()}-")
                if pid is None or _pid_alive(pid) or not entry.is_dir() or entry.is_symlink():
                    continue
                if kind == "old" and not os.path.lexists(self.out_dir):
                    os.rename(entry, self.out_dir)   # killed between "old run away" and "new run in"
                    continue
                if kind == "old" and self.out_dir.is_dir():
                    # killed between "new run in" and carrying the user's files over
                    self._carry_user_files(entry, self._manifest_files(entry))
                shutil.rmtree(entry, ignore_errors=True)

    @staticmethod
    def _manifest_files(folder: Path) -> set:
        try:
            return set(json.loads((folder / RUN_MANIFEST).read_text(encoding="utf-8")).get("files", []))
        except (OSError, ValueError, AttributeError):
            return set()


def _host_tag() -> str:
    """Return this host's name as it may appear in a file name."""
    return "".join(c if c.isalnum() else "_" for c in os.uname().nodename)[:32] or "host"


def glob_escape(text: str) -> str:
    """Return ``text`` with glob metacharacters escaped."""
    return "".join(f"[{c}]" if c in "*?[" else c for c in text)


def _pid_of(entry: str, prefix: str) -> int | None:
    rest = entry[len(prefix):] if entry.startswith(prefix) else ""
    head = rest.split("-", 1)[0]
    return int(head) if head.isdigit() else None


def _pid_alive(pid: int) -> bool:
    """True if a process ``pid`` exists (on this host)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True            # it exists, owned by another user
    return True


# -- reading ---------------------------------------------------------------------------------

def read_text(path, what: str = "file") -> str:
    """Return the text of the UTF-8 file at ``path`` (a byte-order mark is accepted and dropped).

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    what : str, optional
        What the file is, for messages (``"FRF file"``, ``"stage file"``).

    Returns
    -------
    str
        The decoded text.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist (one line naming it).
    FormatError
        ``path`` is a directory, cannot be read (permissions, I/O error), or is not UTF-8
        (the message gives the byte offset).
    """
    path = Path(path)
    shown = display(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputNotFoundError(f"{what} not found: {shown}") from None
    except IsADirectoryError:
        raise FormatError(f"{what} {shown}: is a directory, not a file") from None
    except PermissionError:
        raise FormatError(f"{what} {shown}: permission denied (cannot read it)") from None
    except OSError as exc:
        raise FormatError(f"{what} {shown}: cannot be read ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FormatError(f"{what} {shown}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                          f"save it as UTF-8") from None


def parse_json(text: str, where: str):
    """Return the parsed JSON ``text``; raise a one-line ``FormatError`` naming ``where``.

    Documents nested too deeply for the parser (``RecursionError``) are refused the same way.
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(f"{where}: not valid JSON: {exc}") from None
    except RecursionError:
        raise FormatError(f"{where}: not valid JSON here: nested too deeply") from None


def read_json(path, what: str = "file"):
    """Return the parsed JSON at ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        The file (UTF-8, a byte-order mark accepted).
    what : str, optional
        What the file is, for messages.

    Returns
    -------
    object
        The parsed document.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    FormatError
        ``path`` cannot be read or decoded, or is not JSON (one line naming the file).
    """
    return parse_json(read_text(path, what), display(path))


__all__ = ["RUN_MANIFEST", "atomic_path", "check_outputs", "display", "parse_json", "read_json", "read_text", "run_set",
           "save_figure", "write_bytes_atomic", "write_json_atomic", "write_text_atomic"]


#: Largest total size of the arrays an NPZ input may unpack to (bytes): far above any scan or
#: learned signal nanoscan writes (a 256-line scan at 40 kHz is ~100 MB), far below a machine's memory.
MAX_NPZ_BYTES = 4 * 2**30


def read_npz(path, what: str = "file", *, max_bytes: int = MAX_NPZ_BYTES) -> dict:
    """Return {name: array} of the NPZ archive at ``path``, refusing anything but a sound one in one line.

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the file is, for messages ("learned-signal file").
    max_bytes : int
        Largest total uncompressed size accepted, checked from the archive's directory before
        anything is unpacked.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    FormatError
        Empty, not a ZIP archive (garbage, a CSV), truncated or corrupt, holding pickled objects,
        or unpacking to more than ``max_bytes``: one line naming the file.
    """
    import zipfile      # imported lazily: only NPZ readers need it
    import zlib         # imported lazily: as above

    import numpy as np  # imported lazily: formats.files is imported by light commands too
    path = Path(path)
    if not path.exists():
        raise InputNotFoundError(f"{what} not found: {display(path)}")
    if path.is_dir():
        raise FormatError(f"{display(path)}: is a directory, not a {what}")
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise FormatError(f"{display(path)}: cannot read the {what} ({exc.strerror or exc})") from None
    if not head:
        raise FormatError(f"{display(path)}: the {what} is empty")
    if head[:2] != b"PK":
        raise FormatError(f"{display(path)}: not a {what} (an NPZ archive starts with 'PK'; got {head!r})")
    try:
        with zipfile.ZipFile(path) as zf:
            total = sum(i.file_size for i in zf.infolist())
        if total > max_bytes:
            raise FormatError(f"{display(path)}: the {what} unpacks to {total / 2**30:.3g} GiB; "
                              f"at most {max_bytes / 2**30:.3g} GiB")
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FormatError:
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as exc:
        reason = "holds pickled objects, which nanoscan never reads" if "pickle" in str(exc) else \
            f"truncated or corrupt ({' '.join(str(exc).split()) or type(exc).__name__})"
        raise FormatError(f"{display(path)}: not a readable {what}: {reason}") from None

