#!/usr/bin/env python3
"""Run a generated battery of hostile inputs through every ``nanoscan`` command (issue 21 item 7).

Each case runs ``python -m nanoscan ARGS`` in a subprocess, in a fresh directory of its own,
with a timeout, and is classified against the promises of ``docs/errors.md``:

handled
    the exit code is one of the case's promised codes (2 bad input, 1 work not done, 130 SIGINT,
    143 SIGTERM; 0 only where a warning naming the option is an accepted answer), no
    ``Traceback`` on stderr, a failing run's last stderr line is one ``nanoscan CMD: ...`` line
    (``interrupted`` after a signal), and nothing is half-written: a failing run leaves its
    directory byte-identical (no new file, no changed or removed file) and no staging, old-set or
    temporary entry anywhere (its directory, its parent, ``/``).
mishandled
    anything else; the reason is printed.

The message words a case expects (``words``) are checked too and reported apart (a handled case
whose line lacks them), since the tests assert them.

Usage::

    PYTHONPATH=src .venv/bin/python scripts/probe_bad_inputs.py            # the whole battery
    PYTHONPATH=src .venv/bin/python scripts/probe_bad_inputs.py --quick    # a small subset
    ... --json out.json   ... --only identify,design   ... --jobs 2   ... --list

The case definitions (:func:`battery`) and the checks (:func:`snapshot`, :func:`judge`) are
imported by ``tests/test_bad_inputs_*.py``, which run the cases that matter in-process.
"""
from __future__ import annotations

import argparse
import concurrent.futures as futures
import fnmatch
import hashlib
import json
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[1]
PYTHON = os.environ.get("PROBE_PYTHON", str(REPO / ".venv" / "bin" / "python"))
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0

#: The last stderr line of a failing run: ``nanoscan CMD [SUB]: error|XxxError: message``.
LINE_RE = re.compile(r"^nanoscan(?: [a-z][a-z0-9-]*)*: (?:error|[A-Z][A-Za-z]*Error|warning)?:? ?\S.*$")
#: The last stderr line after SIGINT/SIGTERM.
SIGNAL_RE = re.compile(r"^(?:nanoscan(?: [a-z][a-z0-9-]*)*: )?(?:error: )?(?:interrupted|terminated)\b.*$", re.I)
#: Names of the leftovers of an interrupted or failed write (formats.files).
LEFTOVER_RE = re.compile(r"\.staging-|\.old-|\.tmp(\.|$)|^\.nanoscan-probe\.|\.img\.staging|\.pl\.staging")


@dataclass
class Case:
    """One hostile command line, the files it needs and what ``docs/errors.md`` promises for it.

    ``files`` maps a path relative to the case directory to: bytes or str (the content), a
    callable ``f(fixture_dir) -> bytes|str``, ``("copy", fixture_name)``, ``("copytree", name)``,
    ``("dir",)``, ``("rodir",)`` (a folder nothing can be written into, even as root),
    ``("link", target)`` or ``("fifo",)``. ``{F}`` in ``argv`` is the fixture directory.
    """
    cid: str
    argv: list
    files: dict = field(default_factory=dict)
    expect: tuple = (2,)
    words: tuple = ()
    warn: tuple | None = None       # exit 0 is handled if stderr has a warning naming these words
    sig: tuple | None = None        # (signal number, seconds after the start)
    timeout: float = 120.0
    cwd: str = "."
    allow_new: tuple = ()           # glob patterns of new files a failed run may leave (resumable state)
    must_write: tuple = ()          # files a successful run must write (e.g. a manifest)
    quick: bool = False
    needs: tuple = ()               # fixtures beyond the quick set

    @property
    def cmd(self) -> str:
        return str(self.argv[0]) if self.argv else "(none)"


# -- fixtures --------------------------------------------------------------------------------

QUICK_FIXTURES = ("ctrl.json", "frf.csv", "model.json", "stage.toml", "settings.toml", "measured.csv",
                  "log.csv", "sweep.toml", "frf.mat", "log.mat", "L.npz", "cdir", "img")
SLOW_FIXTURES = ("old_pipeline", "big_frf.csv", "old_sweep")


def nanoscan_env(src: Path | None = None) -> dict:
    """Return the environment of a probed run: SRC (default: the nanoscan this interpreter imports,
    the installed package under make test; the source tree has no compiled _core) first on the
    path, one BLAS thread, Agg."""
    import nanoscan

    env = dict(os.environ)
    env["PYTHONPATH"] = str(src or Path(nanoscan.__file__).resolve().parents[1])
    env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", MPLBACKEND="Agg",
               PYTHONDONTWRITEBYTECODE="1", NANOSCAN_TEST_SUBPROCESS="1")
    env.pop("CI", None)
    return env


def _run_ok(argv, cwd, env, timeout=300):
    t0 = time.monotonic()
    proc = subprocess.run([PYTHON, "-m", "nanoscan", *argv], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise RuntimeError(f"fixture: nanoscan {' '.join(argv)} failed ({proc.returncode}): {proc.stderr[-500:]}")
    print(f"  fixture {argv[0]} {argv[1]}: {time.monotonic() - t0:.1f} s", file=sys.stderr)


def _csv_table(path: Path):
    """Return (header names, float rows) of a CSV with '#' comment lines."""
    import numpy as np
    rows = [s for s in path.read_text().splitlines() if s.strip() and not s.startswith("#")]
    return [h.strip() for h in rows[0].split(",")], np.array([[float(x) for x in r.split(",")] for r in rows[1:]])


def _mat_files(F: Path) -> None:
    """Write frf.mat (freq_hz, G K x 2 x 2, coherence, fs_hz) and log.mat (t, u, v) from the CSVs."""
    import numpy as np
    from scipy.io import savemat
    head, vals = _csv_table(F / "measured.csv")
    col = {h: i for i, h in enumerate(head)}
    G = np.zeros((len(vals), 2, 2), complex)
    for i, o in enumerate("xy"):
        for j, n in enumerate("xy"):
            G[:, i, j] = vals[:, col[f"G_{o}{n}_re"]] + 1j * vals[:, col[f"G_{o}{n}_im"]]
    savemat(F / "frf.mat", {"freq_hz": vals[:, 0], "G": G, "fs_hz": 73100.0})
    _, log = _csv_table(F / "log.csv")
    savemat(F / "log.mat", {"t": log[:, 0], "u": log[:, 1:3], "v": log[:, 3:5]})


def _big_frf(F: Path, rows: int = 1_000_000) -> None:
    """A 1,000,000-row FRF CSV (a flat response): the size the memory check must refuse."""
    import numpy as np
    f = np.linspace(10.0, 10000.0, rows)
    body = "\n".join(f"{x:.9g},1,-0.01,0.01,0.001,0.01,0.001,1,-0.01" for x in f)
    (F / "big_frf.csv").write_text("freq_hz,G_xx_re,G_xx_im,G_xy_re,G_xy_im,G_yx_re,G_yx_im,G_yy_re,G_yy_im\n"
                                   + body + "\n")


SWEEP_SPEC = """format = "nanoscan.sweep/1"
name = "probe"
stage = "yong2009"
mode = "grid"
[design]
weights = "paper"
[scan]
lines = 8
range_m = 10e-6
seed = 0
[parameters.f1_scale]
values = [1.0, 0.98]
"""


def fixture_steps(slow: bool) -> list[list[list[str]]]:
    """The nanoscan command lines that make the fixtures, in batches (a batch needs the ones before)."""
    first = [["design", "yong2009", "--out", "ctrl.json", "-q"],
             ["stage", "frf", "yong2009", "--points", "200", "--out", "frf.csv", "-q"],
             ["stage", "dump", "yong2009", "--plain", "--out", "stage.toml", "-q"]]
    model = [["identify", "frf.csv", "--no-plots", "--out", "model.json", "-q"]]
    later = [["scan", "yong2009", "--controller", "ctrl.json", "--lines", "8", "--no-plots", "--out", "s.npz",
              "--feedforward", "ilc", "--iterations", "1", "--learned", "L.npz", "--model", "model.json", "-q"],
             ["export-c", "ctrl.json", "--out", "cdir", "-q"],
             ["image", "yong2009", "--controller", "ctrl.json", "--pixels", "16", "--no-plots", "--out", "img", "-q"]]
    if slow:
        later += [["pipeline", "yong2009", "--fast", "--out", "old_pipeline", "-q"],
                  ["sweep", "sweep.toml", "--serial", "--no-plots", "--out", "old_sweep", "-q"]]
    return [first, model, later]


def build_fixtures(F: Path, *, slow: bool, jobs: int = 2, env: dict | None = None, runner=None) -> None:
    """Build the valid inputs the cases start from (a controller, model, FRF, stage, ...) in F.

    ``runner(argv, cwd)`` runs one nanoscan command line (default: a subprocess, ``jobs`` at once).
    """
    env = env or nanoscan_env()
    F.mkdir(parents=True, exist_ok=True)
    for name in ("measured.csv", "log.csv"):
        shutil.copy(REPO / "examples" / "lab" / name, F / name)
    shutil.copy(REPO / "examples" / "lab" / "lab.toml", F / "settings.toml")
    (F / "sweep.toml").write_text(SWEEP_SPEC)
    _mat_files(F)
    if slow:
        _big_frf(F)
    for batch in fixture_steps(slow):
        if runner is None:
            _parallel(batch, F, env, jobs)
        else:
            for argv in batch:
                runner(argv, F)


def _parallel(steps, cwd, env, jobs):
    with futures.ThreadPoolExecutor(max_workers=jobs) as pool:
        for fut in [pool.submit(_run_ok, s, cwd, env) for s in steps]:
            fut.result()


# -- file builders -----------------------------------------------------------------------------

def text_of(name: str, fn: Callable[[str], str]) -> Callable:
    """A builder: the fixture ``name`` as text, changed by ``fn``."""
    return lambda F: fn((F / name).read_text())


def json_of(name: str, fn: Callable[[dict], None]) -> Callable:
    """A builder: the fixture JSON ``name`` changed in place by ``fn`` (NaN and Infinity kept as tokens)."""
    def build(F):
        d = json.loads((F / name).read_text())
        fn(d)
        return json.dumps(d)
    return build


def half_of(name: str) -> Callable:
    """A builder: the first half of the fixture's bytes (a truncated file)."""
    return lambda F: (F / name).read_bytes()[: len((F / name).read_bytes()) // 2]


def _set(path: str, value):
    """Return fn(d) setting d[a][b]... = value (``path`` dotted)."""
    def fn(d):
        keys = path.split(".")
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value
    return fn


def _unstable(d):
    n = len(d["x"]["A"])
    d["x"]["A"] = [[1.5 if i == j else 0.0 for j in range(n)] for i in range(n)]


def _mat(F, name, **vars_):
    import numpy as np
    from scipy.io import loadmat, savemat
    d = {k: v for k, v in loadmat(F / name).items() if not k.startswith("__")}
    d.update({k: np.asarray(v) for k, v in vars_.items() if v is not None})
    for k in [k for k, v in vars_.items() if v is None]:
        d.pop(k, None)
    p = F / f".tmp-mat-{os.getpid()}-{time.monotonic_ns()}.mat"
    savemat(p, d)
    data = p.read_bytes()
    p.unlink()
    return data


def mat_of(name: str, **vars_) -> Callable:
    """A builder: the fixture .mat with variables replaced (None: removed)."""
    return lambda F: _mat(F, name, **vars_)


GARBAGE = bytes(range(256)) * 8
NOT_UTF8 = "freq_hz,G\n".encode() + "\xe9\xff\xfe".encode("latin-1") + b"\n"
DEEP_JSON = "[" * 100000 + "]" * 100000

#: Files that are wrong whatever the reader: (kind, content).
BAD_FILES = [("empty", b""), ("garbage", GARBAGE), ("not-utf8", NOT_UTF8)]
#: The same for the JSON readers (models, controllers).
BAD_JSON = BAD_FILES + [("deep-json", DEEP_JSON), ("text", "hello\nworld\n")]


# -- case generators ---------------------------------------------------------------------------

def file_cases(group: str, make_argv: Callable[[str], list], name: str, *, bad=BAD_FILES, extra=(),
               quick=("empty", "garbage", "missing"), expect=(2,), fifo=False, **kw) -> list[Case]:
    """Cases of a bad input file ``name`` (bad contents, missing, a directory, a FIFO)."""
    entries = [e if len(e) == 3 else (*e, (name,)) for e in list(bad) + list(extra)]
    cases = [Case(f"{group}/{Path(name).stem}-{kind}", make_argv(name), files={name: content}, words=words,
                  quick=kind in quick, expect=expect, **kw) for kind, content, words in entries]
    cases.append(Case(f"{group}/{Path(name).stem}-missing", make_argv("missing" + Path(name).suffix),
                      words=("missing" + Path(name).suffix,), quick="missing" in quick, **kw))
    cases.append(Case(f"{group}/{Path(name).stem}-is-a-dir", make_argv(name), files={name: ("dir",)},
                      words=(name,), **kw))
    if fifo:   # a device that reads as empty (a FIFO would block, as for any Unix reader)
        cases.append(Case(f"{group}/{Path(name).stem}-dev-null", make_argv("/dev/null"), words=("/dev/null",), **kw))
    return cases


def value_cases(group: str, base: list, option: str, values, *, words=None, quick=(), **kw) -> list[Case]:
    """Cases of ``base + [option, value]`` for each bad value; the message must name the option."""
    w = (option.lstrip("-"),) if words is None else words
    out = []
    for v in values:
        vals = v if isinstance(v, (list, tuple)) else [v]
        tag = "_".join(str(x) for x in vals).replace("/", "%") or "empty"
        out.append(Case(f"{group}/{option.lstrip('-')}={tag}", base + [option, *vals], words=w,
                        quick=v in quick, **kw))
    return out


def out_cases(group: str, make_argv: Callable[[str, str], list], *, kind: str, ext: str = "",
              inp: tuple | None = None, quick=("empty", "symlink"), timeout=120.0, short=False, **kw) -> list[Case]:
    """Cases of bad output paths. ``make_argv(out, input)``; ``inp`` = (fixture, local name) of the input.

    ``short``: only an empty path, a symlink, a read-only folder and the input (the older commands).
    """
    keep = ("empty", "symlink", "in-readonly-dir", "is-input", "contains-input", "is-a-dir", "is-a-file")
    src, local = inp if inp else (None, None)
    files = {local: ("copy", src)} if inp else {}
    F = "{F}/" + src if src else None
    c = []
    def add(tag, out, more=None, words=(), inpath=F, cwd=".", expect=(2,)):
        if short and tag not in keep:
            return
        c.append(Case(f"{group}/out-{tag}", make_argv(out, inpath), files={**files, **(more or {})}, words=words,
                      cwd=cwd, quick=tag in quick, timeout=timeout, expect=expect, **kw))
    add("empty", "", cwd="w", more={"w": ("dir",)})
    add("root", "/", cwd="w", more={"w": ("dir",)})
    add("symlink", "link" + ext, more={"target": ("dir",), "link" + ext: ("link", "target")}, words=("link" + ext,))
    add("in-readonly-dir", "ro/o" + ext, more={"ro": ("rodir",)}, words=("ro",))
    add("dangling-symlink", "dl" + ext, more={"dl" + ext: ("link", "nowhere")}, words=("dl" + ext,))
    if kind == "dir":
        add("cwd", ".", cwd="w", more={"w": ("dir",)})
        add("parent-of-cwd", "..", cwd="w/v", more={"w/v": ("dir",)})
        add("is-a-file", "o", more={"o": "I am a file\n"}, words=("o",))
        if inp:
            add("contains-input", "o", more={"o/" + local: ("copy", src)}, inpath="o/" + local, words=("o",))
            add("is-input", local, inpath=local, words=(local,))
    else:
        add("is-a-dir", "o" + ext, more={"o" + ext: ("dir",)}, words=("o" + ext,))
        add("fifo", "p" + ext, more={"p" + ext: ("fifo",)}, words=("p" + ext,))
        if inp:
            add("is-input", local, inpath=local, words=(local,))
            add("is-input-other-spelling", "./sub/../" + local, inpath=local, more={"sub": ("dir",)}, words=(local,))
    return c


def signal_cases(group: str, argv: list, *, files=None, delays=(0.2, 1.0, 3.0), allow_new=(), quick=()) -> list[Case]:
    """SIGINT and SIGTERM at each delay into a long command: 130 / 143, one line, old output untouched."""
    out = []
    for signame, code in (("SIGINT", 130), ("SIGTERM", 143)):
        for d in delays:
            out.append(Case(f"{group}/{signame}-at-{d:g}s", argv, files=dict(files or {}), expect=(code,),
                            sig=(getattr(signal, signame), d), timeout=90, allow_new=allow_new,
                            quick=(signame, d) in quick))
    return out


def repeat_case(group: str, argv: list, option: str, **kw) -> Case:
    """A repeated option: refused (2) or a warning naming it (exit 0), never silent."""
    return Case(f"{group}/repeated-{option.lstrip('-')}", argv, words=(option.lstrip("-"),),
                warn=(option.lstrip("-"),), **kw)


NUM = ["nan", "inf", "-1", "0", "1e9", "abc", "1e-300"]
CTRL = "{F}/ctrl.json"
MODEL = "{F}/model.json"


def stage_cases() -> list[Case]:
    """stage show / frf / dump / from-model."""
    c = []
    sub = lambda old, new: text_of("stage.toml", lambda t: t.replace(old, new, 1))  # noqa: E731
    rate = "sample_rate_hz = 40000.0"
    # a bad value inside a stage file: the message names the key (docs/errors.md's example)
    toml_bad = [("nan-gain", sub("gain = 20.0", "gain = nan"), ("gain",)),
                ("inf-rate", sub(rate, "sample_rate_hz = inf"), ("sample_rate_hz",)),
                ("negative-rate", sub(rate, "sample_rate_hz = -40000.0"), ("sample_rate_hz",)),
                ("zero-rate", sub(rate, "sample_rate_hz = 0.0"), ("sample_rate_hz",)),
                ("string-number", sub("bits = 16", 'bits = "16"'), ("bits",)),
                ("huge-operators", sub("operators = 10", "operators = 1000000000"), ("operators",)),
                ("bits-0", sub("bits = 16", "bits = 0"), ("bits",)),
                ("unknown-key", text_of("stage.toml", lambda t: t + "\nbogus_key = 1\n"), ("bogus_key",)),
                ("truncated", half_of("stage.toml")),
                ("json-not-toml", lambda F: (F / "ctrl.json").read_bytes())]
    c += file_cases("stage show", lambda p: ["stage", "show", p], "s.toml", extra=toml_bad,
                    quick=("empty", "garbage", "missing", "nan-gain", "string-number"))
    c.append(Case("stage show/unknown-preset", ["stage", "show", "yong2010"], words=("yong2010",), quick=True))
    base = ["stage", "frf", "yong2009", "--out", "f.csv"]
    c += value_cases("stage frf", base, "--points", ["0", "-5", "1e9", "abc", "nan", "1"], quick=("0",))
    c += value_cases("stage frf", base, "--fmin", ["nan", "-1", "20000"])
    c += value_cases("stage frf", base, "--fmax", ["inf", "5"])
    c.append(repeat_case("stage frf", base + ["--points", "50", "--points", "60"], "--points"))
    c += out_cases("stage frf", lambda o, i: ["stage", "frf", i or "yong2009", "--points", "50", "--out", o],
                   short=True, kind="file", ext=".csv", inp=("stage.toml", "st.csv"))
    c += out_cases("stage dump", lambda o, i: ["stage", "dump", i or "yong2009", "--out", o], short=True, kind="file",
                   ext=".toml", inp=("stage.toml", "st.toml"), quick=())
    c += stage_from_model_cases()
    return c


def stage_from_model_cases() -> list[Case]:
    c = []
    fm = lambda p: ["stage", "from-model", p, "--out", "st.toml"]
    c += file_cases("stage from-model", fm, "m.json", extra=[
        ("nan-A", json_of("model.json", lambda d: d["A"][0].__setitem__(0, float("nan")))),
        ("fs-zero", json_of("model.json", _set("meta.fs_hz", 0))),
        ("fs-negative", json_of("model.json", _set("meta.fs_hz", -5.0))),
        ("controller-not-model", lambda F: (F / "ctrl.json").read_bytes()),
        ("truncated", half_of("model.json")),
        ("wrong-shape-B", json_of("model.json", lambda d: d.__setitem__("B", d["B"][:-1])))],
        quick=("empty", "garbage", "missing", "fs-zero", "controller-not-model"))
    fs = lambda p: ["stage", "from-model", MODEL, "--settings", p, "--out", "st.toml"]
    c += file_cases("stage from-model", fs, "set.toml", bad=BAD_FILES[1:3], extra=[
        ("nan-gain", "[sensor]\ngain_m_per_v = nan\n"),
        ("negative-bits", "[converters]\nbits = -16\n"),
        ("unknown-key", "[converters]\nbitz = 16\n"),
        ("string-number", '[converters]\nbits = "16"\n'),
        ("zero-rate", "[converters]\nsample_rate_hz = 0.0\n"),
        ("huge-rate", "[converters]\nsample_rate_hz = 1e300\n"),
        ("travel-negative", "[axes.x]\ntravel_m = -1e-6\n")], quick=("nan-gain", "unknown-key"))
    c += out_cases("stage from-model", lambda o, i: ["stage", "from-model", i or MODEL, "--out", o], kind="file",
                   ext=".toml", inp=("model.json", "m.json"), quick=("is-input", "symlink"))
    return c


def _frf_lines(fn):
    return text_of("frf.csv", lambda t: "\n".join(fn(t.splitlines())) + "\n")


def _cell(lines, row, col, value):
    """Replace cell (row of data, column) of CSV lines (data rows after the header row)."""
    head = next(i for i, s in enumerate(lines) if s.startswith("freq_hz"))
    cells = lines[head + 1 + row].split(",")
    cells[col] = value
    lines[head + 1 + row] = ",".join(cells)
    return lines


FRF_BAD = [("nan-cell", _frf_lines(lambda L: _cell(L, 5, 1, "nan"))),
           ("inf-cell", _frf_lines(lambda L: _cell(L, 5, 2, "inf"))),
           ("text-cell", _frf_lines(lambda L: _cell(L, 5, 2, "x"))),
           ("negative-freq", _frf_lines(lambda L: _cell(L, 0, 0, "-10"))),
           ("zero-freq", _frf_lines(lambda L: _cell(L, 0, 0, "0"))),
           ("unsorted-freq", _frf_lines(lambda L: _cell(L, 10, 0, "5"))),
           ("duplicate-freq", _frf_lines(lambda L: _cell(L, 1, 0, L[3].split(",")[0]))),
           ("header-only", _frf_lines(lambda L: L[:3])),
           ("one-row", _frf_lines(lambda L: L[:4])),
           ("missing-column", _frf_lines(lambda L: [",".join(s.split(",")[:-1]) if not s.startswith("#") else s
                                                    for s in L])),
           ("extra-cells", _frf_lines(lambda L: L[:10] + [L[10] + ",1,2"] + L[11:])),
           ("fs-nan", _frf_lines(lambda L: L[:2] + ["# fs_hz: nan"] + L[2:])),
           ("fs-negative", _frf_lines(lambda L: L[:2] + ["# fs_hz: -1"] + L[2:])),
           ("fs-zero", _frf_lines(lambda L: L[:2] + ["# fs_hz: 0"] + L[2:])),
           ("fs-text", _frf_lines(lambda L: L[:2] + ["# fs_hz: fast"] + L[2:])),
           ("fs-huge", _frf_lines(lambda L: L[:2] + ["# fs_hz: 1e300"] + L[2:])),
           ("fs-twice", _frf_lines(lambda L: L[:2] + ["# fs_hz: 40000", "# fs_hz: 80000"] + L[2:])),
           ("bad-json-header", _frf_lines(lambda L: L[:2] + ['# units: {"V/V'] + L[2:])),
           ("truncated", half_of("frf.csv")),
           ("json-not-csv", lambda F: (F / "model.json").read_bytes())]
FRF_QUICK = ("empty", "garbage", "missing", "nan-cell", "fs-nan", "fs-negative", "bad-json-header", "unsorted-freq")

MAT_BAD = [("mat-garbage", GARBAGE), ("mat-is-csv", lambda F: (F / "frf.csv").read_bytes()),
           ("mat-fs-nan", mat_of("frf.mat", fs_hz=float("nan"))), ("mat-fs-negative", mat_of("frf.mat", fs_hz=-5.0)),
           ("mat-fs-vector", mat_of("frf.mat", fs_hz=[1.0, 2.0])), ("mat-no-G", mat_of("frf.mat", G=None)),
           ("mat-freq-nan", lambda F: _mat_nan_freq(F)), ("mat-G-3x3", lambda F: _mat_g33(F)),
           ("mat-truncated", half_of("frf.mat"))]


def _mat_nan_freq(F):
    from scipy.io import loadmat
    f = loadmat(F / "frf.mat")["freq_hz"].ravel().copy()
    f[3] = float("nan")
    return _mat(F, "frf.mat", freq_hz=f)


def _mat_g33(F):
    import numpy as np
    return _mat(F, "frf.mat", G=np.zeros((560, 3, 3), complex))


def identify_cases() -> list[Case]:
    c = []
    idf = lambda p: ["identify", p, "--no-plots", "--out", "m.json"]
    c += file_cases("identify", idf, "f.csv", extra=FRF_BAD, quick=FRF_QUICK, fifo=True)
    c += [Case(f"identify/{k}", idf("f.mat"), files={"f.mat": v}, words=("f.mat",),
               quick=k in ("mat-fs-nan", "mat-is-csv", "mat-fs-vector")) for k, v in MAT_BAD]
    c.append(Case("identify/mat-frf-given-a-csv", ["identify", "{F}/frf.csv", "--mat-frf", "G", "--no-plots",
                                                   "--out", "m.json"], words=("mat-frf",), warn=("mat-frf",)))
    c.append(Case("identify/mat-unknown-variable", ["identify", "{F}/frf.mat", "--mat-frf", "nope", "--no-plots",
                                                    "--out", "m.json"], words=("nope",)))
    c.append(Case("identify/huge-frf", ["identify", "{F}/big_frf.csv", "--no-plots", "--out", "m.json"],
                  words=("memory",), needs=("big_frf.csv",), timeout=120))
    base = ["identify", "{F}/frf.csv", "--no-plots", "--out", "m.json"]
    c += value_cases("identify", base, "--order", ["0", "-1", "abc", "1000000"], quick=("1000000",))
    c += value_cases("identify", base, "--max-order", ["0", "-3", "1000000"])
    c += value_cases("identify", base, "--block-rows", ["0", "-1", "100000000"], quick=("100000000",))
    c += value_cases("identify", base, "--fmin", ["nan", "-5", "1e9"])
    c += value_cases("identify", base, "--fmax", ["nan", "1", "0"])
    c += value_cases("identify", base, "--fs-hz", ["0", "-1", "nan", "inf", "1e300", "abc", "100"], quick=("nan",))
    c.append(Case("identify/fmin-above-fmax", base + ["--fmin", "5000", "--fmax", "100"], words=("fmin",)))
    c.append(repeat_case("identify", base + ["--order", "8", "--order", "10"], "--order"))
    c.append(repeat_case("identify", base + ["--fmin", "10", "--fmin", "20"], "--fmin"))
    c += out_cases("identify", lambda o, i: ["identify", i or "{F}/frf.csv", "--no-plots", "--out", o], short=True, kind="file",
                   ext=".json", inp=("frf.csv", "f.csv"), quick=("is-input", "empty", "symlink", "in-readonly-dir"))
    return c


def frf_cases() -> list[Case]:
    """measure-frf and frf-from-logs."""
    c = []
    base = ["measure-frf", "yong2009", "--seconds", "0.5", "--out", "f.csv"]
    mf = ["measure-frf", "yong2009", "--out", "f.csv"]
    c += value_cases("measure-frf", mf, "--seconds", ["0", "-1", "nan", "inf", "1e9", "abc"], quick=("1e9",))
    c += value_cases("measure-frf", base, "--amplitude", ["nan", "-1", "0", "1e9"])
    c += value_cases("measure-frf", base, "--band", [("100", "10"), ("0", "100"), ("nan", "100"), ("10", "1e9"),
                                                      ("-10", "100")], quick=(("100", "10"),))
    c += value_cases("measure-frf", base, "--nperseg", ["0", "-1", "3", "1000000000"])
    c += value_cases("measure-frf", base, "--seed", ["-1", str(2**70)])
    c += value_cases("measure-frf", base, "--without", ["bogus"], words=("bogus",))
    c += file_cases("measure-frf", lambda p: ["measure-frf", p, "--seconds", "0.5", "--out", "f.csv"], "s.toml",
                    bad=BAD_FILES[:2], quick=())
    c += out_cases("measure-frf", lambda o, i: ["measure-frf", i or "yong2009", "--seconds", "0.5", "--out", o],
                   short=True, kind="file", ext=".csv", inp=("stage.toml", "st.csv"), quick=("root",))
    log_bad = [("nan-row", text_of("log.csv", lambda t: t.replace("\n0,", "\nnan,", 1))),
               ("inf-value", text_of("log.csv", lambda t: "\n".join(t.splitlines()[:5] + ["1e-3,inf,0,0,0"]
                                                                   + t.splitlines()[6:]) + "\n")),
               ("header-only", text_of("log.csv", lambda t: "\n".join(t.splitlines()[:2]) + "\n")),
               ("two-rows", text_of("log.csv", lambda t: "\n".join(t.splitlines()[:4]) + "\n")),
               ("time-backwards", text_of("log.csv", lambda t: "\n".join(t.splitlines()[:5] + ["-1,0,0,0,0"]
                                                                      + t.splitlines()[6:]) + "\n")),
               ("wrong-columns", "a,b,c\n1,2,3\n4,5,6\n"),
               ("truncated", half_of("log.csv"))]
    fl = lambda p: ["frf-from-logs", p, "--nperseg", "256", "--out", "f.csv"]
    c += file_cases("frf-from-logs", fl, "l.csv", extra=log_bad, quick=("empty", "nan-row", "missing"))
    c += [Case(f"frf-from-logs/{k}", fl("l.mat"), files={"l.mat": v}, words=("l.mat",), quick=k == "mat-nan")
          for k, v in [("mat-garbage", GARBAGE), ("mat-no-u", mat_of("log.mat", u=None)),
                       ("mat-u-wrong-shape", mat_of("log.mat", u=[[1.0, 2.0, 3.0]])),
                       ("mat-nan", lambda F: _mat_log_nan(F)), ("mat-is-csv", lambda F: (F / "log.csv").read_bytes())]]
    c.append(Case("frf-from-logs/mat-unknown-variable", ["frf-from-logs", "{F}/log.mat", "--mat-u", "nope", "--out",
                                                         "f.csv"], words=("nope",)))
    c.append(Case("frf-from-logs/mat-option-on-csv", ["frf-from-logs", "{F}/log.csv", "--mat-u", "uu", "--out",
                                                      "f.csv"], words=("mat-u",), warn=("mat-u",)))
    lb = ["frf-from-logs", "{F}/log.csv", "--out", "f.csv"]
    c += value_cases("frf-from-logs", lb, "--nperseg", ["0", "-1", "1e9", "100000000", "2"])
    c += value_cases("frf-from-logs", lb, "--band", [("100", "10"), ("nan", "100"), ("-1", "100")])
    c += out_cases("frf-from-logs", lambda o, i: ["frf-from-logs", i or "{F}/log.csv", "--nperseg", "256", "--out", o],
                   short=True, kind="file", ext=".csv", inp=("log.csv", "l.csv"), quick=("is-input",))
    return c


def _mat_log_nan(F):
    from scipy.io import loadmat
    u = loadmat(F / "log.mat")["u"].copy()
    u[10, 0] = float("nan")
    return _mat(F, "log.mat", u=u)


CTRL_BAD = [("nan-A", json_of("ctrl.json", lambda d: d["x"]["A"][0].__setitem__(0, float("nan")))),
            ("inf-D", json_of("ctrl.json", lambda d: d["x"]["D"][0].__setitem__(0, float("inf")))),
            ("fs-zero", json_of("ctrl.json", _set("fs_hz", 0.0))),
            ("fs-negative", json_of("ctrl.json", _set("fs_hz", -40000.0))),
            ("dt-mismatch", json_of("ctrl.json", _set("x.dt", 1e-3))),
            ("wrong-shape", json_of("ctrl.json", lambda d: d["x"].__setitem__("B", d["x"]["B"][:-1]))),
            ("no-y", json_of("ctrl.json", lambda d: d.pop("y"))),
            ("model-not-controller", lambda F: (F / "model.json").read_bytes()),
            ("truncated", half_of("ctrl.json")),
            ("huge-number", text_of("ctrl.json", lambda t: t.replace('"fs_hz": 40000.0', '"fs_hz": 1e999', 1)))]
CTRL_QUICK = ("empty", "garbage", "missing", "nan-A", "fs-zero", "model-not-controller")


def design_cases() -> list[Case]:
    c = []
    dm = lambda p: ["design", p, "--out", "c.json", "-q"]
    c += file_cases("design", dm, "m.json", bad=BAD_JSON, fifo=True, extra=[
        ("nan-A", json_of("model.json", lambda d: d["A"][0].__setitem__(0, float("nan")))),
        ("fs-zero", json_of("model.json", _set("meta.fs_hz", 0))),
        ("fs-nan", json_of("model.json", _set("meta.fs_hz", float("nan")))),
        ("controller-not-model", lambda F: (F / "ctrl.json").read_bytes()),
        ("truncated", half_of("model.json"))], quick=("empty", "garbage", "missing", "fs-zero", "fs-nan"))
    c += file_cases("design", dm, "s.toml", bad=BAD_FILES[:2], extra=[
        ("stage-nan", text_of("stage.toml", lambda t: t.replace("gain = 20.0", "gain = nan", 1)))], quick=())
    base = ["design", "yong2009", "--out", "c.json", "-q"]
    c += value_cases("design", base, "--wu", ["0", "-1", "nan", "inf", "abc", "1e300"], quick=("0", "nan"))
    auto = ["design", "yong2009", "--weights", "auto", "--out", "c.json", "-q"]
    c += value_cases("design", auto, "--gm-db", ["-1", "nan", "1e9"], quick=("nan",))
    c += value_cases("design", auto, "--pm-deg", ["-10", "200"])
    c += value_cases("design", auto, "--s-peak-db", ["-1", "nan"])
    c += value_cases("design", base, "--order", ["0", "1000000000"])
    c += value_cases("design", base, "--robust", [
        "delay=0:1e9", "f1=1.3:0.7", "f1=nan:1", "bogus=0:1", "f1=", "", "f1", "f1=0.7:1.3,f1=0.8:1.2",
        "gain=-1:1", "f1=0:1e9", "f1=0.7:inf", "damping=0:0", ",,,"], words=(),
        quick=("delay=0:1e9", "f1=0.7:1.3,f1=0.8:1.2", "bogus=0:1"), timeout=180)
    c.append(Case("design/robust-with-method-pi", base + ["--method", "pi", "--robust", "f1=0.9:1.1"],
                  words=("robust",), warn=("robust",), quick=True))
    c.append(Case("design/robust-on-model-without-stage", ["design", MODEL, "--robust", "f1=0.9:1.1", "--out",
                                                           "c.json"], words=("robust",)))
    c.append(Case("design/gm-db-with-paper-weights", base + ["--weights", "paper", "--gm-db", "10"],
                  words=("gm-db",), warn=("gm-db",), quick=True))
    c.append(Case("design/order-with-method-pi", base + ["--method", "pi", "--order", "4"], words=("order",),
                  warn=("order",)))
    c.append(repeat_case("design", base + ["--wu", "1e-3", "--wu", "2e-3"], "--wu"))
    c += file_cases("design", lambda p: auto + ["--frf", p], "f.csv", bad=BAD_FILES[:2],
                    extra=[("fs-nan", FRF_BAD[11][1])], quick=())
    c += file_cases("design", lambda p: base + ["--stage", p], "t.toml", bad=BAD_FILES[:1], quick=())
    c += out_cases("design", lambda o, i: ["design", i or "yong2009", "--out", o, "-q"], short=True, kind="file", ext=".json",
                   inp=("model.json", "m.json"), quick=("is-input", "symlink", "in-readonly-dir"))
    c += out_cases("design --figures", lambda o, i: ["design", i or "yong2009", "--figures", o, "--out", "c.json",
                                                     "-q"], short=True, kind="dir", inp=("model.json", "m.json"), quick=())
    return c


def scan_cases() -> list[Case]:
    c = []
    base = ["scan", "yong2009", "--controller", CTRL, "--lines", "8", "--no-plots", "--out", "s.npz", "-q"]
    c += file_cases("scan", lambda p: ["scan", "yong2009", "--controller", p, "--lines", "8", "--no-plots", "--out",
                                       "s.npz"], "c.json", bad=BAD_JSON, extra=CTRL_BAD + [("unstable", json_of("ctrl.json", _unstable))],
                    quick=CTRL_QUICK + ("unstable",), expect=(2, 1))
    c += value_cases("scan", base, "--rate", ["0", "-1", "nan", "inf", "1e9", "abc", "1e-9"], quick=("0", "1e9"))
    c += value_cases("scan", base[:4] + base[6:], "--lines", ["0", "-1", "1e9", "abc"], quick=("1e9",))
    c += value_cases("scan", base, "--range", ["0", "-1e-6", "nan", "1e3"])
    c += value_cases("scan", base, "--lead-in", ["-1", "nan", "1e9"])
    c += value_cases("scan", base, "--seed", ["-1", str(2**70)])
    c += value_cases("scan", base, "--disable", ["bogus"], words=("disable",))
    ilc = base + ["--feedforward", "ilc", "--iterations", "1", "--model", MODEL]
    c += value_cases("scan", ilc, "--iterations", ["-1", "1e9", "nan", "1000000000"], quick=("1000000000",))
    c += [x for x in file_cases("scan", lambda p: ilc + ["--learned", p], "L.npz", fifo=True, extra=[
        ("truncated", half_of("L.npz")), ("csv", "t,u_x,u_y\n0,1,2\n"),
        ("scan-npz-not-learned", lambda F: (F / "s.npz").read_bytes())],
        quick=("empty", "garbage", "truncated")) if not x.cid.endswith("-missing")]  # absent: written after learning
    c.append(Case("scan/learned-for-another-scan", base[:4] + ["--lines", "16", "--no-plots", "--out", "s.npz",
                  "--feedforward", "ilc", "--iterations", "0", "--learned", "L.npz", "--model", MODEL],
                  files={"L.npz": ("copy", "L.npz")}, words=("L.npz",), quick=True))
    ilc_no_out = [a for i, a in enumerate(ilc) if a != "--out" and (i == 0 or ilc[i - 1] != "--out")]
    c.append(Case("scan/learned-is-out", ilc_no_out + ["--learned", "L.npz", "--out", "L.npz"],
                  files={"L.npz": ("copy", "L.npz")}, words=("L.npz",), quick=True))
    c.append(Case("scan/learned-without-ilc", base + ["--learned", "L.npz"], files={"L.npz": ("copy", "L.npz")},
                  words=("learned",), warn=("learned",), quick=True))
    c.append(Case("scan/iterations-without-ilc", base + ["--iterations", "3"], words=("iterations",),
                  warn=("iterations",)))
    c.append(Case("scan/inversion-open-loop", ["scan", "yong2009", "--lines", "8", "--no-plots", "--out", "s.npz",
                                               "--feedforward", "inversion"], words=("feedforward",)))
    c += file_cases("scan", lambda p: base + ["--feedforward", "inversion", "--model", p], "m.json",
                    bad=BAD_FILES[:2], extra=[("fs-zero", json_of("model.json", _set("meta.fs_hz", 0)))], quick=())
    c += file_cases("scan", lambda p: base + ["--feedforward", "inversion", "--model", MODEL, "--frf", p], "f.csv",
                    bad=BAD_FILES[:1], extra=[FRF_BAD[0]], quick=())
    c.append(repeat_case("scan", base + ["--rate", "40", "--rate", "60"], "--rate", quick=True))
    c += out_cases("scan", lambda o, i: ["scan", "yong2009", "--controller", i or CTRL, "--lines", "8", "--no-plots",
                                         "--out", o], kind="file", ext=".npz", inp=("ctrl.json", "c.json"),
                   quick=("is-input", "symlink", "empty"))
    c.append(Case("scan/default-out-is-a-dir", ["scan", "yong2009", "--lines", "8", "--no-plots"],
                  files={"scan.npz": ("dir",)}, words=("scan.npz",)))
    return c


def noise_cases() -> list[Case]:
    base = ["noise", "yong2009", "--controller", CTRL, "--seconds", "0.1", "-q"]
    c = value_cases("noise", base, "--seconds", ["0", "-1", "nan", "1e9", "abc"], quick=("1e9",))
    c += value_cases("noise", base, "--range", ["0", "2", "nan", "-1e-6"])
    c += value_cases("noise", base, "--seed", ["-1"])
    c += file_cases("noise", lambda p: ["noise", "yong2009", "--controller", p, "--seconds", "0.1"], "c.json",
                    extra=CTRL_BAD[:4] + [("unstable", json_of("ctrl.json", _unstable))], quick=("unstable",),
                    expect=(2, 1))
    c += out_cases("noise --plot", lambda o, i: ["noise", "yong2009", "--controller", i or CTRL, "--seconds", "0.1",
                                                 "--plot", o], short=True, kind="file", ext=".png", inp=("ctrl.json", "c.json"),
                   quick=())
    c.append(Case("noise/missing-controller-option", ["noise", "yong2009"], words=("controller",)))
    return c


def export_cases() -> list[Case]:
    c = []
    ec = lambda p: ["export-c", p, "--out", "o", "-q"]
    c += file_cases("export-c", ec, "c.json", bad=BAD_JSON, extra=CTRL_BAD, quick=CTRL_QUICK, fifo=True)
    c.append(Case("export-c/unstable-controller", ec("c.json"), files={"c.json": json_of("ctrl.json", _unstable)},
                  words=("unstable",), warn=("unstable",), quick=True, expect=(2, 1)))
    base = ["export-c", CTRL, "--out", "o", "-q"]
    c += value_cases("export-c", base, "--prefix", ["1bad", "a b", "", "int", "a-b", "x" * 300], quick=("1bad",))
    c += value_cases("export-c", base, "--antiwindup-hz", ["-1", "nan", "1e9"])
    c += value_cases("export-c", base, "--vectors", ["-1", "1000000000"], quick=("1000000000",))
    c.append(Case("export-c/float32-and-float64", base + ["--float32", "--float64"], words=("float",), quick=True))
    c.append(Case("export-c/float32-and-arith-q31", base + ["--float32", "--arith", "q31"], words=("arith",),
                  warn=("arith",)))
    c.append(repeat_case("export-c", base + ["--prefix", "a", "--prefix", "b"], "--prefix"))
    c += file_cases("export-c", lambda p: base + ["--stage", p], "s.toml", bad=BAD_FILES[:1],
                    extra=[("fs-mismatch", text_of("stage.toml", lambda t: t.replace("40000.0", "20000.0")))], quick=())
    c += out_cases("export-c", lambda o, i: ["export-c", i or CTRL, "--out", o, "-q"], kind="dir",
                   inp=("ctrl.json", "c.json"), quick=("contains-input", "is-input", "root", "cwd"))
    c.append(Case("export-c/writes-a-manifest", base, expect=(0,), must_write=("o/.nanoscan-run.json",), quick=True))
    eh = lambda p: ["export-hdl", p, "--out", "o", "--no-synth", "--vectors", "100", "-q"]
    c += file_cases("export-hdl", eh, "c.json", extra=CTRL_BAD[:4] + [("unstable", json_of("ctrl.json", _unstable))],
                    quick=("empty", "unstable"), expect=(2, 1))
    hb = ["export-hdl", CTRL, "--out", "o", "--no-synth", "--vectors", "100", "-q"]
    c += value_cases("export-hdl", hb, "--clock-hz", ["0", "nan", "1e3", "1e15"], quick=("1e3",))
    c += value_cases("export-hdl", hb, "--prefix", ["1bad", "module", ""])
    c += value_cases("export-hdl", hb[:-3] + ["-q"], "--vectors", ["0", "-1", "1000000000"])
    c += value_cases("export-hdl", hb, "--antiwindup-hz", ["-1", "nan"])
    c += out_cases("export-hdl", lambda o, i: ["export-hdl", i or CTRL, "--out", o, "--no-synth", "--vectors", "100"],
                   kind="dir", inp=("ctrl.json", "c.json"), quick=("contains-input",))
    c.append(Case("export-hdl/writes-a-manifest", hb, expect=(0,), must_write=("o/.nanoscan-run.json",)))
    return c


def experiment_cases() -> list[Case]:
    """reproduce and pipeline."""
    c = []
    c += value_cases("reproduce", ["reproduce", "--fast", "--out", "o", "-q"], "--seed",
                     ["-1", "abc", str(2**70)], quick=("-1",), timeout=150)
    c += out_cases("reproduce", lambda o, i: ["reproduce", "--fast", "--out", o, "-q"], kind="dir",
                   quick=("empty",), timeout=150)
    pl = lambda p: ["pipeline", p, "--fast", "--out", "o", "-q"]
    c += file_cases("pipeline", pl, "s.toml", bad=BAD_FILES[:3], extra=[
        ("nan-gain", text_of("stage.toml", lambda t: t.replace("gain = 20.0", "gain = nan", 1))),
        ("zero-rate", text_of("stage.toml", lambda t: t.replace("sample_rate_hz = 40000.0", "sample_rate_hz = 0.0")))],
        quick=("nan-gain",))
    pf = lambda p: ["pipeline", "--frf", p, "--fast", "--out", "o", "-q"]
    c += file_cases("pipeline", pf, "f.csv", bad=BAD_FILES[:2], extra=[FRF_BAD[0], FRF_BAD[11], FRF_BAD[12],
                                                                     FRF_BAD[17]], quick=("fs-nan",))
    ps = lambda p: ["pipeline", "--frf", "{F}/measured.csv", "--settings", p, "--fast", "--out", "o", "-q"]
    c += file_cases("pipeline", ps, "set.toml", bad=BAD_FILES[1:2], fifo=True, extra=[
        ("nan-gain", "[sensor]\ngain_m_per_v = nan\n"), ("unknown-key", "[converters]\nbitz = 16\n"),
        ("rate-conflict", "[converters]\nsample_rate_hz = 40000.0\n"), ("negative-travel", "[axes.x]\ntravel_m = -1\n")],
        quick=("unknown-key",))
    base = ["pipeline", "yong2009", "--fast", "--out", "o", "-q"]
    c += value_cases("pipeline", base, "--rates", ["", "0", "-1", "nan", "200%", "abc", "1e9", "1%,1%", "1%,,2%",
                                                   "0%", "inf"], quick=("", "200%"), timeout=150)
    c += value_cases("pipeline", base, "--seed", ["-1", "abc"], timeout=150)
    c.append(Case("pipeline/stage-and-frf", ["pipeline", "yong2009", "--frf", "{F}/measured.csv", "--fast", "--out",
                                             "o"], words=("frf",), quick=True))
    c.append(Case("pipeline/neither-stage-nor-frf", ["pipeline", "--fast", "--out", "o"], words=("stage",), quick=True))
    c.append(Case("pipeline/settings-without-frf", base + ["--settings", "{F}/settings.toml"], words=("settings",),
                  warn=("settings",)))
    c += out_cases("pipeline", lambda o, i: ["pipeline", i or "yong2009", "--fast", "--out", o, "-q"], kind="dir",
                   inp=("stage.toml", "s.toml"), quick=("empty", "root", "contains-input"), timeout=150)
    return c


def image_cases() -> list[Case]:
    c = []
    base = ["image", "yong2009", "--controller", CTRL, "--pixels", "16", "--no-plots", "--out", "o", "-q"]
    c += value_cases("image", base, "--sample", [
        "bogus", "grating:pitch=0", "grating:pitch=-1e-6", "grating:pitch=nan", "grating:pitch=1e-300",
        "grating:pitch=1e-6,pitch=2e-6", "grating:duty=2", "grating:bogus=1", "grating:axis=z", "rough:rms=-1",
        "rough:corr=0", "steps:width=0", "steps:height=inf", "grating:pitch", "nofile.gsf"],
        words=("sample",), quick=("grating:pitch=1e-300", "grating:pitch=1e-6,pitch=2e-6", "bogus"))
    for name, content in [("s.gsf", GARBAGE), ("s.npy", b""), ("s.png", b"\x89PNG\r\n\x1a\nxx"), ("e.gsf", b"")]:
        c.append(Case(f"image/sample-file-{name}-bad", base + ["--sample", name], files={name: content},
                      words=(name,), quick=name == "s.gsf"))
    c.append(Case("image/sample-file-pixel-0", base + ["--sample", "z.npy:pixel=0"],
                  files={"z.npy": lambda F: _npy_zeros()}, words=("pixel",)))
    c += value_cases("image", base[:4] + base[6:], "--pixels", ["0", "1", "-1", "1e9", "abc", "100000"],
                     quick=("100000",))
    c += value_cases("image", base, "--rate", ["0", "nan", "1e9"])
    c += value_cases("image", base, "--frame-time", ["0", "-1", "nan", "1e9"], quick=("1e9",))
    c += value_cases("image", base, "--range", ["0", "nan", "1"])
    c += value_cases("image", base, "--z-noise", ["-1", "nan", "inf"])
    c.append(Case("image/rate-and-frame-time", base + ["--rate", "10", "--frame-time", "1"], words=("frame-time",)))
    c.append(Case("image/inversion-without-model", base + ["--feedforward", "inversion"], words=("model",), quick=True))
    c += file_cases("image", lambda p: base + ["--feedforward", "inversion", "--model", p], "m.json",
                    bad=BAD_FILES[:2], quick=())
    c += file_cases("image", lambda p: ["image", "yong2009", "--controller", p, "--pixels", "16", "--no-plots",
                                        "--out", "o"], "c.json", bad=BAD_FILES[:2],
                    extra=[CTRL_BAD[0], ("unstable", json_of("ctrl.json", _unstable))], quick=(), expect=(2, 1))
    c.append(Case("image/spiral-huge", base[:4] + ["--scan", "spiral", "--pixels", "1000000", "--out", "o"],
                  words=("pixels",)))
    c.append(repeat_case("image", base + ["--pixels", "16", "--pixels", "32"], "--pixels"))
    c += out_cases("image", lambda o, i: ["image", "yong2009", "--controller", i or CTRL, "--pixels", "16",
                                          "--no-plots", "--out", o, "-q"], kind="dir", inp=("ctrl.json", "c.json"),
                   quick=("symlink", "contains-input"))
    c.append(Case("image/old-output-kept-on-failure", base[:-3] + ["--out", "o", "--rate", "nan"],
                  files={"o": ("copytree", "img")}, words=("rate",), quick=True))
    return c


def _npy_zeros():
    import io
    import numpy as np
    buf = io.BytesIO()
    np.save(buf, np.zeros((16, 16)))
    return buf.getvalue()


def robust_cases() -> list[Case]:
    c = []
    base = ["robust", CTRL, "--stage", "yong2009", "--no-mu", "--no-pairs", "--no-plots", "--rays", "4", "-q"]
    c += value_cases("robust", base, "--parameters", ["", "bogus", "f1_scale,f1_scale", ","],
                     quick=("", "f1_scale,f1_scale"))
    c += value_cases("robust", base[:-3] + ["-q"], "--rays", ["3", "nan", "1000000"])
    mu = base[:4] + ["--no-pairs", "--no-plots", "--parameters", "f1_scale", "-q"]
    c += value_cases("robust", mu, "--mu-f1", ["-1", "nan", "0", "1e9", "2"], quick=("nan",))
    c += value_cases("robust", mu, "--mu-gain", ["-1", "inf", "1e9"])
    c.append(Case("robust/mu-option-with-no-mu", base + ["--mu-f1", "0.2"], words=("mu-f1",), warn=("mu-f1",)))
    c.append(Case("robust/map-with-no-plots", base + ["--map", "m.png"], words=("map",), warn=("map",)))
    c += file_cases("robust", lambda p: ["robust", p, "--stage", "yong2009", "--no-mu", "--no-pairs", "--no-plots"],
                    "c.json", extra=CTRL_BAD[:3] + [("unstable", json_of("ctrl.json", _unstable))],
                    quick=("garbage",), expect=(2, 1))
    c += file_cases("robust", lambda p: ["robust", CTRL, "--stage", p, "--no-mu", "--no-pairs", "--no-plots"], "s.toml",
                    bad=BAD_FILES[:2], extra=[("nan-gain", text_of("stage.toml",
                                                                   lambda t: t.replace("gain = 20.0", "gain = nan", 1)))],
                    quick=())
    c += out_cases("robust --out", lambda o, i: ["robust", i or CTRL, "--stage", "yong2009", "--no-mu", "--no-pairs",
                                                 "--no-plots", "--parameters", "f1_scale", "--out", o],
                   short=True, kind="file", ext=".json", inp=("ctrl.json", "c.json"), quick=("is-input",))
    c += out_cases("robust --map", lambda o, i: ["robust", i or CTRL, "--stage", "yong2009", "--no-mu", "--no-pairs",
                                                 "--parameters", "f1_scale", "--map", o], short=True, kind="file", ext=".png",
                   inp=("ctrl.json", "c.json"), quick=())
    c.append(Case("robust/default-map-is-a-dir", base[:6] + ["--parameters", "f1_scale"],
                  files={"robust_map.png": ("dir",)}, words=("robust_map.png",)))
    return c


def _spec(**changes) -> Callable:
    """A builder: the probe sweep spec with lines replaced (``key=None`` removes it) or appended."""
    def build(F):
        lines = SWEEP_SPEC.splitlines()
        for key, value in changes.items():
            key = key.replace("__", ".")
            hit = [i for i, s in enumerate(lines) if s.split("=")[0].strip() == key.split(".")[-1]
                   and _table_of(lines, i) == ".".join(key.split(".")[:-1])]
            if hit and value is None:
                del lines[hit[0]]
            elif hit:
                lines[hit[0]] = f"{key.split('.')[-1]} = {value}"
            elif "." in key and f"[{'.'.join(key.split('.')[:-1])}]" in lines:
                lines.insert(lines.index(f"[{'.'.join(key.split('.')[:-1])}]") + 1, f"{key.split('.')[-1]} = {value}")
            else:
                lines.append(f"[{'.'.join(key.split('.')[:-1])}]" if "." in key else "")
                lines.append(f"{key.split('.')[-1]} = {value}")
        return "\n".join(lines) + "\n"
    return build


def _table_of(lines, i):
    for s in reversed(lines[:i]):
        if s.startswith("["):
            return s.strip("[]")
    return ""


def _spec_text(extra: str) -> Callable:
    return lambda F: SWEEP_SPEC + extra


SWEEP_BAD = [
    ("missing-stage-file", _spec(stage='"nowhere.toml"'), ("nowhere.toml",)),
    ("corrupt-controller", lambda F: SWEEP_SPEC.replace('[design]\nweights = "paper"\n', 'controller = "c.json"\n'),
     ("c.json",)),
    ("nan-rate-stage", lambda F: SWEEP_SPEC.replace('"yong2009"', '"st.toml"', 1), ("sample_rate_hz",)),
    ("rate-0", _spec(scan__rate_hz="0.0"), ("rate_hz",)), ("rate-nan", _spec(scan__rate_hz="nan"), ("rate_hz",)),
    ("rate-1e9", _spec(scan__rate_hz="1e9"), ("rate_hz",)), ("lines-0", _spec(scan__lines="0"), ("lines",)),
    ("lines-1e9", _spec(scan__lines="1000000000"), ("lines",)), ("range-negative", _spec(scan__range_m="-1e-6"),
                                                                  ("range_m",)),
    ("weights-bogus", _spec(design__weights='"bogus"'), ("weights",)),
    ("wu-negative", _spec(design__wu="-1.0"), ("wu",)), ("wu-zero", _spec(design__wu="0.0"), ("wu",)),
    ("grid-string-rates", _spec_text('[parameters.rate_hz]\nvalues = ["fast", "slow"]\n'), ("rate_hz",)),
    ("grid-rate-negative", _spec_text("[parameters.rate_hz]\nvalues = [40.0, -10.0]\n"), ("rate_hz",)),
    ("grid-rate-nan", _spec_text("[parameters.rate_hz]\nvalues = [40.0, nan]\n"), ("rate_hz",)),
    ("grid-empty-values", lambda F: SWEEP_SPEC.replace("[1.0, 0.98]", "[]"), ("f1_scale",)),
    ("grid-f1-negative", lambda F: SWEEP_SPEC.replace("[1.0, 0.98]", "[1.0, -0.5]"), ("f1_scale",)),
    ("extra-delay-1e6", _spec_text("[parameters.extra_delay_samples]\nvalues = [1e6]\n"), ("extra_delay_samples",)),
    ("grid-2e9-points", _spec_text("".join(f"[parameters.{p}]\nvalues = [{', '.join(['1.0'] * 1000)}]\n"
                                           for p in ("damping_scale", "gain_x_scale", "gain_y_scale"))), ("points",)),
    ("random-1e12-points", lambda F: SWEEP_SPEC.replace('mode = "grid"', 'mode = "random"\npoints = 1000000000000\nseed = 1')
     , ("points",)),
    ("negative-nominal", lambda F: SWEEP_SPEC.replace('mode = "grid"', 'mode = "random"\npoints = 4\nseed = 1')
     + "[parameters.gain_x_scale]\nnominal = -1.0\nspread = 0.1\nlaw = \"uniform\"\n", ("nominal",)),
    ("negative-spread", lambda F: SWEEP_SPEC.replace('mode = "grid"', 'mode = "random"\npoints = 4\nseed = 1')
     + "[parameters.gain_x_scale]\nnominal = 1.0\nspread = -0.1\nlaw = \"uniform\"\n", ("spread",)),
    ("law-bogus", lambda F: SWEEP_SPEC.replace('mode = "grid"', 'mode = "random"\npoints = 4\nseed = 1')
     + "[parameters.gain_x_scale]\nnominal = 1.0\nspread = 0.1\nlaw = \"bogus\"\n", ("law",)),
    ("unknown-parameter", _spec_text("[parameters.bogus]\nvalues = [1.0]\n"), ("bogus",)),
    ("unknown-key", lambda F: "bogus = 1\n" + SWEEP_SPEC, ("bogus",)),
    ("both-controller-and-design", lambda F: SWEEP_SPEC.replace("[design]", 'controller = "{F}/ctrl.json"\n[design]'
                                                                .replace("{F}", str(F))), ("controller",)),
    ("neither-controller-nor-design", lambda F: SWEEP_SPEC.replace('[design]\nweights = "paper"\n', ""), ("design",)),
    ("wrong-format", lambda F: SWEEP_SPEC.replace("nanoscan.sweep/1", "nanoscan.sweep/9"), ("format",)),
    ("mode-bogus", lambda F: SWEEP_SPEC.replace('mode = "grid"', 'mode = "bogus"'), ("mode",)),
    ("batch-size-negative", lambda F: SWEEP_SPEC.replace('mode = "grid"', 'mode = "grid"\nbatch_size = -3'),
     ("batch_size",)),
    ("design-method-bogus", _spec(design__method='"bogus"'), ("method",)),
    ("lines-string", _spec(scan__lines='"64"'), ("lines",)),
]
SWEEP_QUICK = ("missing-stage-file", "rate-nan", "lines-1e9", "weights-bogus", "grid-2e9-points", "extra-delay-1e6",
               "corrupt-controller")


def sweep_cases() -> list[Case]:
    c = []
    nan_stage = text_of("stage.toml", lambda t: t.replace("sample_rate_hz = 40000.0", "sample_rate_hz = nan"))
    for kind, build, words in SWEEP_BAD:
        files = {"sp.toml": build, "c.json": GARBAGE, "st.toml": nan_stage}
        c.append(Case(f"sweep/spec-{kind}", ["sweep", "sp.toml", "--serial", "--no-plots", "--out", "o", "-q"],
                      files=files, words=words, quick=kind in SWEEP_QUICK, timeout=120))
    c += file_cases("sweep", lambda p: ["sweep", p, "--serial", "--no-plots", "--out", "o", "-q"], "sp.toml", fifo=True,
                    bad=BAD_FILES[:3], extra=[("json", lambda F: (F / "ctrl.json").read_bytes()),
                                              ("truncated", lambda F: SWEEP_SPEC[: len(SWEEP_SPEC) // 2])], quick=())
    base = ["sweep", "{F}/sweep.toml", "--no-plots", "--out", "o", "-q"]
    c += value_cases("sweep", base, "--workers", ["0", "-1", "abc"])
    c.append(Case("sweep/workers=100000", base + ["--workers", "100000"], words=("workers",), warn=("workers",),
                  quick=True))
    c += value_cases("sweep", base + ["--serial"], "--limit", ["-1", "abc"])
    c += value_cases("sweep", base, "--connect-timeout", ["-1", "nan"], words=("connect-timeout",))
    c.append(Case("sweep/unreachable-scheduler", base + ["--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1"],
                  words=("scheduler",), quick=True))
    c.append(Case("sweep/scheduler-bogus-address", base + ["--scheduler", "not an address"], words=("scheduler",)))
    c.append(Case("sweep/serial-and-scheduler", base + ["--serial", "--scheduler", "tcp://127.0.0.1:9"],
                  words=("serial",), warn=("serial",)))
    c.append(Case("sweep/serial-and-workers", base + ["--serial", "--workers", "2"], words=("workers",),
                  warn=("workers",)))
    c.append(Case("sweep/out-of-another-spec", ["sweep", "sp.toml", "--serial", "--no-plots", "--out", "o", "-q"],
                  files={"sp.toml": _spec(scan__lines="16"), "o": ("copytree", "old_sweep")}, words=("changed",),
                  needs=("old_sweep",)))
    for serial in (True, False):
        tag = "serial" if serial else "cluster"
        c += [Case(x.cid.replace("sweep/", f"sweep {tag}/"), x.argv, files=x.files, words=x.words, cwd=x.cwd,
                   quick=x.quick and not serial, timeout=120)
              for x in out_cases("sweep", lambda o, i: ["sweep", i or "{F}/sweep.toml", "--no-plots", "--out", o, "-q"]
                                 + (["--serial"] if serial else ["--workers", "1"]), kind="dir",
                                 inp=("sweep.toml", "sp.toml"), quick=("symlink", "in-readonly-dir", "contains-input"),
                                 short=not serial)]
    return c


def long_signal_cases() -> list[Case]:
    """Signals at 0.2, 1 and 3 s into the long commands, with an old output in place."""
    c = []
    c += signal_cases("pipeline", ["pipeline", "yong2009", "--fast", "--out", "o"],
                      files={"o": ("copytree", "old_pipeline")}, quick=(("SIGINT", 3.0),))
    c += signal_cases("reproduce", ["reproduce", "--fast", "--out", "o"], files={"o": ("copytree", "old_pipeline")})
    c += signal_cases("image", ["image", "yong2009", "--controller", CTRL, "--pixels", "1024", "--rate", "10",
                                "--out", "o"], files={"o": ("copytree", "img")}, delays=(0.2, 1.0, 1.5, 3.0),
                      quick=(("SIGINT", 1.5), ("SIGTERM", 1.0)))
    c += signal_cases("scan", ["scan", "yong2009", "--controller", CTRL, "--lines", "1024", "--rate", "20", "--out",
                               "s.npz"], files={"s.npz": ("copy", "s.npz")}, quick=(("SIGINT", 0.2),))
    c += signal_cases("design", ["design", "yong2009", "--weights", "auto", "--out", "c.json"],
                      files={"c.json": ("copy", "ctrl.json")})
    c += signal_cases("robust", ["robust", CTRL, "--stage", "yong2009", "--out", "r.json"],
                      files={"r.json": '{"old": true}\n', "robust_map.png": b"old png"})
    long_spec = SWEEP_SPEC.replace("[1.0, 0.98]", "[" + ", ".join(f"{0.9 + i * 1e-4:.4f}" for i in range(1000)) + "]")
    resumable = ("o", "o/spec.json", "o/parts", "o/parts/*")
    c += signal_cases("sweep serial", ["sweep", "sp.toml", "--serial", "--no-plots", "--out", "o"],
                      files={"sp.toml": long_spec}, allow_new=resumable)
    c += signal_cases("sweep cluster", ["sweep", "sp.toml", "--workers", "2", "--no-plots", "--out", "o"],
                      files={"sp.toml": long_spec}, allow_new=resumable, delays=(0.2, 1.0, 3.0, 6.0))
    for x in c:
        x.needs = tuple(v[1] for v in x.files.values() if isinstance(v, tuple) and v[0] == "copytree"
                        and v[1] in SLOW_FIXTURES)
    return c


def global_cases(commands: list[str]) -> list[Case]:
    c = [Case("nanoscan/unknown-command", ["bogus"], words=("bogus",), quick=True),
         Case("nanoscan/no-command", [], words=("COMMAND",), expect=(2,)),
         Case("nanoscan/unknown-option", ["identify", "{F}/frf.csv", "--out", "m.json", "--bogus"], words=("bogus",))]
    for cmd in commands:
        c.append(Case(f"{cmd}/unknown-option", [cmd, "--bogus-option"]))
    if "check" in commands:
        c += check_cases()
    c += value_cases("identify", ["identify", "{F}/frf.csv", "--no-plots", "--out", "m.json"], "--max-memory",
                     ["abc", "0", "-5G", "nan", "5X"], quick=("abc",))
    return c


def check_cases() -> list[Case]:
    """check LOG --controller C: the drift monitor (the newest command)."""
    c = file_cases("check", lambda p: ["check", p, "--controller", CTRL], "log.npz", fifo=True, extra=[
        ("truncated", half_of("s.npz")), ("csv-garbage", "t,r_x\n1,2\n"),
        ("learned-not-scan", lambda F: (F / "L.npz").read_bytes())], quick=("garbage", "truncated"))
    c += file_cases("check", lambda p: ["check", p, "--controller", CTRL], "lc.csv", bad=BAD_FILES[:1], extra=[
        ("nan", "t,r_x,r_y,v_x,v_y,u_x,u_y\n" + "".join(f"{i * 2.5e-5},0,0,nan,0,0,0\n" for i in range(100))),
        ("one-row", "t,r_x,r_y,v_x,v_y,u_x,u_y\n0,0,0,0,0,0,0\n")], quick=("nan",))
    base = ["check", "{F}/s.npz", "--controller", CTRL]
    c += file_cases("check", lambda p: ["check", "{F}/s.npz", "--controller", p], "c.json", bad=BAD_FILES[:2],
                    extra=[CTRL_BAD[0], ("unstable", json_of("ctrl.json", _unstable))], quick=("unstable",),
                    expect=(2, 1))
    c += value_cases("check", base, "--min-margin", ["nan", "-1", "1e9", "abc"], quick=("nan",))
    c += value_cases("check", base, "--max-memory", ["abc", "0", "-1G"])
    c += file_cases("check", lambda p: base + ["--stage", p], "s.toml", bad=BAD_FILES[:1], quick=())
    return c


def battery(commands: list[str] | None = None) -> list[Case]:
    """Return every case of the battery (``commands``: the CLI's command list, for ``check``)."""
    commands = commands or ["stage", "measure-frf", "frf-from-logs", "identify", "design", "scan", "noise",
                            "export-c", "export-hdl", "reproduce", "pipeline", "image", "robust", "sweep", "check"]
    cases = (stage_cases() + identify_cases() + frf_cases() + design_cases() + scan_cases() + noise_cases()
             + export_cases() + experiment_cases() + image_cases() + robust_cases() + sweep_cases()
             + long_signal_cases() + global_cases(commands))
    ids = [x.cid for x in cases]
    dup = {i for i in ids if ids.count(i) > 1}
    assert not dup, f"duplicate case ids: {sorted(dup)}"
    return cases


# -- running and judging -----------------------------------------------------------------------

_IMMUTABLE: list[Path] = []
#: Processes running now (killed, with their groups, if the probe itself is stopped).
_LIVE: set = set()


def make_readonly(path: Path) -> None:
    """Make the folder ``path`` unwritable, for root too (chattr +i) or by its mode otherwise."""
    path.mkdir(parents=True, exist_ok=True)
    if IS_ROOT and shutil.which("chattr"):
        subprocess.run(["chattr", "+i", str(path)], check=True)
        _IMMUTABLE.append(path)
    else:
        path.chmod(0o555)


def release(root: Path) -> None:
    """Undo :func:`make_readonly` under ``root`` (before it is removed)."""
    for p in [p for p in _IMMUTABLE if str(p).startswith(str(root))]:
        subprocess.run(["chattr", "-i", str(p)], check=False)
        _IMMUTABLE.remove(p)
    for dirpath, dirnames, _ in os.walk(root):
        for d in dirnames:
            q = Path(dirpath) / d
            if not q.is_symlink():
                q.chmod(q.stat().st_mode | 0o700)


def setup_case(case: Case, D: Path, F: Path) -> None:
    """Create the files of ``case`` in its directory D (fixtures from F)."""
    D.mkdir(parents=True, exist_ok=True)
    late = []
    for rel, spec in case.files.items():
        p = D / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        if callable(spec):
            spec = spec(F)
        if isinstance(spec, str):
            p.write_text(spec)
        elif isinstance(spec, bytes):
            p.write_bytes(spec)
        elif spec[0] == "copy":
            shutil.copy(F / spec[1], p)
        elif spec[0] == "copytree":
            shutil.copytree(F / spec[1], p, symlinks=True)
        elif spec[0] == "dir":
            p.mkdir(parents=True, exist_ok=True)
        elif spec[0] == "rodir":
            late.append(p)
        elif spec[0] == "link":
            os.symlink(spec[1], p)
        elif spec[0] == "fifo":
            os.mkfifo(p)
    (D / case.cwd).mkdir(parents=True, exist_ok=True)
    for p in late:
        make_readonly(p)


def snapshot(root: Path) -> dict:
    """Return {relative path: (kind, content hash or link target, mode)} of everything under root."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = os.lstat(p)
            rel = str(p.relative_to(root))
            if stat.S_ISLNK(st.st_mode):
                out[rel] = ("link", os.readlink(p), 0)
            elif stat.S_ISDIR(st.st_mode):
                out[rel] = ("dir", "", stat.S_IMODE(st.st_mode))
            elif stat.S_ISREG(st.st_mode):
                out[rel] = ("file", hashlib.sha1(p.read_bytes()).hexdigest(), stat.S_IMODE(st.st_mode))
            else:
                out[rel] = ("special", "", stat.S_IMODE(st.st_mode))
    return out


def leftovers(*dirs: Path, recursive_root: Path | None = None) -> list[str]:
    """Names of staging / old-set / temporary entries in ``dirs`` (and under ``recursive_root``)."""
    found = []
    for d in dirs:
        try:
            found += [str(d / n) for n in os.listdir(d) if LEFTOVER_RE.search(n)]
        except OSError:
            pass
    if recursive_root is not None:
        for dirpath, dirnames, filenames in os.walk(recursive_root):
            found += [os.path.join(dirpath, n) for n in dirnames + filenames if LEFTOVER_RE.search(n)]
    return sorted(set(found))


def last_line(stderr: str) -> str:
    lines = [s for s in stderr.splitlines() if s.strip()]
    return lines[-1].strip() if lines else ""


def judge(case: Case, rc, stderr: str, before: dict, after: dict, left: list[str], *, timed_out=False,
          finished_early=False) -> dict:
    """Classify one run against the promises; return {"handled": bool, "why": [...], ...}."""
    why = []
    line = last_line(stderr)
    warned = case.warn is not None and rc == 0 and "warning" in stderr.lower() and all(
        w.lower() in stderr.lower() for w in case.warn)
    if timed_out:
        why.append(f"timed out after {case.timeout:g} s")
    elif rc is not None and rc < 0:
        why.append(f"died of signal {-rc} ({signal.Signals(-rc).name})")
    elif rc not in case.expect and not warned:
        why.append(f"exit {rc}, promised {'/'.join(map(str, case.expect))}"
                   + (" or a warning naming " + "/".join(case.warn) if case.warn else "")
                   + (" (silently accepted)" if rc == 0 else ""))
    if "Traceback" in stderr:
        why.append("traceback: " + line[:160])
    if rc not in (0, None) and not timed_out:
        pattern = SIGNAL_RE if case.sig else LINE_RE
        if not pattern.match(line):
            why.append(f"last stderr line is not one 'nanoscan {case.cmd}: ...' line: {line[:160]!r}")
    if rc != 0 or case.sig:
        why += _changes(case, before, after)
    if left:
        why.append("leftovers: " + ", ".join(left[:4]))
    for path in case.must_write if rc == 0 else ():
        if path not in after:
            why.append(f"did not write {path}")
    said = (line if rc != 0 else stderr).lower().replace("_", "-")
    words_ok = all(w.lower().replace("_", "-") in said for w in case.words)
    return {"cid": case.cid, "cmd": case.cmd, "handled": not why, "why": why, "rc": rc, "line": line[:300],
            "words_ok": words_ok, "words": list(case.words), "finished_early": finished_early}


def _changes(case: Case, before: dict, after: dict) -> list[str]:
    """What a failed (or interrupted) run changed in its directory, beyond what it may leave."""
    def allowed(rel):
        return any(fnmatch.fnmatch(rel, pat) for pat in case.allow_new)
    new = [r for r in after if r not in before and not allowed(r)]
    gone = [r for r in before if r not in after]
    changed = [r for r in before if r in after and before[r] != after[r] and before[r][0] != "dir"]
    out = []
    if new:
        out.append("wrote although it failed: " + ", ".join(sorted(new)[:5]))
    if changed:
        out.append("changed: " + ", ".join(sorted(changed)[:5]))
    if gone:
        out.append("removed: " + ", ".join(sorted(gone)[:5]))
    return out


def run_case(case: Case, root: Path, F: Path, env: dict) -> dict:
    """Run one case in a directory of its own under root; return its verdict."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", case.cid)
    if len(name) > 80:
        name = name[:60] + "-" + hashlib.sha1(case.cid.encode()).hexdigest()[:12]
    D = root / name
    try:
        setup_case(case, D, F)
    except Exception as exc:  # a fixture the case needs could not be made: say so, do not judge
        return {"cid": case.cid, "cmd": case.cmd, "handled": None, "why": [f"setup failed: {exc}"], "rc": None,
                "line": "", "words_ok": None, "words": list(case.words), "finished_early": False, "seconds": 0}
    argv = [str(a).replace("{F}", str(F)) for a in case.argv]
    before = snapshot(D)
    root_before = set(os.listdir("/"))
    t0 = time.monotonic()
    rc, err, timed_out = _execute(argv, D / case.cwd, env, case)
    seconds = time.monotonic() - t0
    after = snapshot(D)
    left = leftovers(root, Path("/"), recursive_root=D)
    left += [f"/{n}" for n in set(os.listdir("/")) - root_before]
    early = bool(case.sig) and rc == 0
    verdict = judge(case, rc, err, before, after, sorted(set(left)), timed_out=timed_out, finished_early=early)
    if early:
        verdict.update(handled=None, why=[f"finished before the signal at {case.sig[1]:g} s (not probed)"])
    verdict.update(seconds=round(seconds, 2), argv=argv)
    if verdict["handled"] is False:
        verdict["stderr_tail"] = err[-2000:]
    for n in set(os.listdir("/")) - root_before:   # never leave anything in /
        if LEFTOVER_RE.search(n):
            shutil.rmtree(Path("/") / n, ignore_errors=True)
    return verdict


def _execute(argv, cwd, env, case: Case):
    """Run ``python -m nanoscan argv``; send the case's signal; return (rc, stderr, timed_out)."""
    proc = subprocess.Popen([PYTHON, "-m", "nanoscan", *argv], cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    timed_out = False
    _LIVE.add(proc)
    try:
        if case.sig:
            try:
                proc.wait(timeout=case.sig[1])
            except subprocess.TimeoutExpired:
                # Ctrl-C reaches the whole foreground group; `kill PID` (SIGTERM) the process only
                if case.sig[0] == signal.SIGINT:
                    os.killpg(proc.pid, case.sig[0])
                else:
                    proc.send_signal(case.sig[0])
        _, err = proc.communicate(timeout=case.timeout)
    except subprocess.TimeoutExpired:
        timed_out = True
        _, err = b"", b""
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)   # the process and any worker it left behind
        except ProcessLookupError:
            pass
        if proc.returncode is None or timed_out:
            _, err2 = proc.communicate()
            err = err or err2
        _LIVE.discard(proc)
    return proc.returncode, (err or b"").decode("utf-8", "replace"), timed_out


def cli_commands(env: dict) -> list[str]:
    """The command names ``nanoscan --help`` lists."""
    out = subprocess.run([PYTHON, "-m", "nanoscan", "--help"], env=env, capture_output=True, text=True).stdout
    m = re.search(r"\{([a-z0-9,-]+)\}", out)
    if m:
        return m.group(1).split(",")
    block = out.split("positional arguments:")[-1].split("options:")[0]
    return [s.split()[0] for s in block.splitlines() if re.match(r"^    [a-z]", s)]


def summarize(results: list[dict]) -> str:
    """Per-command counts and the mishandled cases, grouped by command."""
    by = {}
    for r in results:
        b = by.setdefault(r["cmd"], [0, 0, 0, 0])
        b[0 if r["handled"] else 1 if r["handled"] is False else 2] += 1
        b[3] += bool(r["handled"] and not r["words_ok"])
    lines = [f"{'command':<16}{'handled':>8}{'mishandled':>11}{'skipped':>8}{'unnamed':>8}"]
    for cmd in sorted(by):
        h, m, s, u = by[cmd]
        lines.append(f"{cmd:<16}{h:>8}{m:>11}{s:>8}{u:>8}")
    tot = [sum(b[i] for b in by.values()) for i in range(4)]
    lines.append(f"{'total':<16}{tot[0]:>8}{tot[1]:>11}{tot[2]:>8}{tot[3]:>8}")
    bad = [r for r in results if r["handled"] is False]
    if bad:
        lines.append(f"\nmishandled ({len(bad)}):")
        lines += [f"  {r['cid']}: {'; '.join(r['why'])}" for r in sorted(bad, key=lambda r: r["cid"])]
    skipped = [r for r in results if r["handled"] is None]
    if skipped:
        lines.append(f"\nnot judged ({len(skipped)}):")
        lines += [f"  {r['cid']}: {'; '.join(r['why'])}" for r in sorted(skipped, key=lambda r: r["cid"])]
    slow = sorted(results, key=lambda r: -r.get("seconds", 0))[:8]
    lines.append("\nslowest: " + ", ".join(f"{r['cid']} {r.get('seconds', 0):.0f} s" for r in slow))
    unnamed = [r for r in results if r["handled"] and not r["words_ok"]]
    if unnamed:
        lines.append(f"\nhandled, but the line lacks the expected words ({len(unnamed)}):")
        lines += [f"  {r['cid']}: wants {r['words']}: {r['line'][:140]}" for r in unnamed]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the small subset (cases marked quick)")
    ap.add_argument("--json", metavar="FILE", help="write the verdicts as JSON")
    ap.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2)")
    ap.add_argument("--only", help="comma-separated command names or case-id substrings")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    ap.add_argument("--keep", action="store_true", help="keep the temporary directory")
    ap.add_argument("--src", default=None,
                    help="PYTHONPATH of the probed nanoscan (default: the one this interpreter imports)")
    args = ap.parse_args(argv)
    env = nanoscan_env(Path(args.src) if args.src else None)
    cases = select(battery(cli_commands(env)), args)
    if args.list:
        print("\n".join(f"{'Q' if c.quick else ' '} {c.cid}: nanoscan {' '.join(map(str, c.argv))}" for c in cases))
        return 0
    root = Path(tempfile.mkdtemp(prefix="probe-bad-inputs-"))
    t0 = time.monotonic()
    signal.signal(signal.SIGTERM, _stop)
    # a shell's background job has SIGINT ignored, and children inherit that: the probed runs must
    # get SIGINT's default action (a Python handler here becomes the default in an exec'd child)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        results = run_battery(cases, root, env, args)
    finally:
        for proc in list(_LIVE):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        release(root)
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"cases": len(results), "results": results}, indent=1) + "\n")
    print(summarize(results))
    print(f"\n{len(results)} cases in {time.monotonic() - t0:.0f} s ({args.jobs} at once)")
    return 0


def _stop(signum, frame):
    raise KeyboardInterrupt(f"stopped by signal {signum}")


def select(cases: list[Case], args) -> list[Case]:
    if args.quick:
        cases = [c for c in cases if c.quick]
    if args.only:
        keys = args.only.split(",")
        cases = [c for c in cases if c.cmd in keys or any(k in c.cid for k in keys)]
    return cases


def run_battery(cases, root: Path, env: dict, args) -> list[dict]:
    F = root / "fixtures"
    slow = any(set(c.needs) & set(SLOW_FIXTURES) for c in cases)
    t0 = time.monotonic()
    build_fixtures(F, slow=slow, jobs=args.jobs, env=env)
    print(f"fixtures in {time.monotonic() - t0:.0f} s; {len(cases)} cases", file=sys.stderr)
    fixed = snapshot(F)
    results = []
    # the longest first, so that the two lanes end together
    order = sorted(cases, key=lambda c: -(c.sig[1] + 20 if c.sig else 0))
    pool = futures.ThreadPoolExecutor(max_workers=args.jobs)
    try:
        for i, r in enumerate(pool.map(lambda c: run_case(c, root / "cases", F, env), order), 1):
            results.append(r)
            if i % 25 == 0:
                print(f"  {i}/{len(order)} cases", file=sys.stderr)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
    touched = [k for k, v in snapshot(F).items() if fixed.get(k) != v]
    if touched:
        results.append({"cid": "fixtures/unchanged", "cmd": "(fixtures)", "handled": False, "rc": None, "line": "",
                        "why": ["a case changed the shared fixtures: " + ", ".join(touched[:5])], "words_ok": True,
                        "words": [], "finished_early": False, "seconds": 0})
    return sorted(results, key=lambda r: r["cid"])


if __name__ == "__main__":
    sys.exit(main())
