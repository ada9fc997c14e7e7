"""Issue 20's house rules, checked on the source tree: one name for the sample rate, typed raises,
every error class documented."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "nanoscan"

#: A parameter / field name that means a sample rate or a sample time.
SAMPLE_RATE_NAME = re.compile(r"^(fs|f_s|fsample|fs_[a-z]+|sample_?rate(_hz)?|rate_?sample|samplerate|dt|dt_[a-z]+|"
                              r"ts|Ts|T_s|sample_?(time|period)(_s)?|period_s)$")
ALLOWED = {"fs_hz", "dt_s"}
#: The stage file's key ``converters.sample_rate_hz`` (docs/stage-format.md), which the loader's dataclass mirrors.
#: ``FamilySpec.sample_rate_hz`` is the range that key is drawn from for a stage family.
#: ``StateArrays.dt`` stands in for python-control's ``StateSpace.dt`` (the writers duck-type on it).
FILE_KEYS = {("Converters", "sample_rate_hz"), ("FamilySpec", "sample_rate_hz"), ("StateArrays", "dt")}

#: Python protocols that must raise the builtin itself (PEP 562 module __getattr__).
PROTOCOL_RAISES = {("__getattr__", "AttributeError")}
BUILTIN_ERRORS = {
    "ValueError", "RuntimeError", "TypeError", "KeyError", "IndexError", "OSError", "IOError", "FileNotFoundError",
    "FileExistsError", "PermissionError", "NotImplementedError", "AssertionError", "ArithmeticError",
    "ZeroDivisionError", "OverflowError", "FloatingPointError", "LookupError", "Exception", "AttributeError",
    "ImportError", "ModuleNotFoundError", "EnvironmentError", "UnicodeError", "StopIteration", "BufferError"}


def _public_defs():
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(ROOT)
        tree = ast.parse(path.read_text())
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not node.name.startswith("_"):
                yield rel, node.name, node
            elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                for b in node.body:
                    if isinstance(b, (ast.FunctionDef, ast.AsyncFunctionDef)) and (
                            not b.name.startswith("_") or b.name == "__init__"):
                        yield rel, f"{node.name}.{b.name}", b
                    elif isinstance(b, ast.AnnAssign) and isinstance(b.target, ast.Name):
                        yield rel, f"{node.name}.{b.target.id}", b


def sample_rate_names_in_public_api():
    """{(file, qualified name, name)} of every public parameter, field or property that names a sample rate/time."""
    out = set()
    for rel, qual, node in _public_defs():
        if isinstance(node, ast.AnnAssign):
            names = [node.target.id]
        else:
            a = node.args
            names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
            if any(isinstance(d, ast.Name) and d.id == "property" for d in node.decorator_list):
                names.append(node.name)
        for n in names:
            if SAMPLE_RATE_NAME.match(n):
                out.add((str(rel), qual, n))
    return out


def test_public_signatures_name_the_sample_rate_fs_hz_and_the_sample_time_dt_s():
    bad = sorted(f"{rel}: {qual}: {n}" for rel, qual, n in sample_rate_names_in_public_api()
                 if n not in ALLOWED and (qual.split(".")[0], n) not in FILE_KEYS)
    assert not bad, "sample rates are fs_hz, sample times dt_s (issue 20):\n" + "\n".join(bad)


def test_the_name_check_sees_the_old_names():
    src = "def f(x, fs=None):\n    pass\nclass S:\n    dt: float\n    fs_hz: float\n"
    tree = ast.parse(src)
    fn = tree.body[0]
    assert [a.arg for a in fn.args.args if SAMPLE_RATE_NAME.match(a.arg)] == ["fs"]
    assert SAMPLE_RATE_NAME.match("dt") and SAMPLE_RATE_NAME.match("sample_rate") and not SAMPLE_RATE_NAME.match("rate_hz")


def test_stage_has_fs_hz_only():
    from nanoscan.stage import load
    st = load("yong2009")
    assert st.fs_hz == 40e3 and st.dt_s == pytest.approx(1 / 40e3)
    assert not hasattr(st, "fs") and not hasattr(st, "dt")


def _error_classes():
    tree = ast.parse((SRC / "errors.py").read_text())
    return {n.name for n in tree.body if isinstance(n, ast.ClassDef)}


def bare_raises(src: Path = SRC):
    """[file:line builtin] of every ``raise Builtin(...)`` in the library (protocol raises aside)."""
    out = []
    for path in sorted(src.rglob("*.py")):
        tree = ast.parse(path.read_text())
        parents = {c: n for n in ast.walk(tree) for c in ast.iter_child_nodes(n)}
        for node in ast.walk(tree):
            if not isinstance(node, ast.Raise) or node.exc is None:
                continue
            exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if not isinstance(exc, ast.Name) or exc.id not in BUILTIN_ERRORS:
                continue
            fn = node
            while fn in parents and not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                fn = parents[fn]
            if (getattr(fn, "name", ""), exc.id) in PROTOCOL_RAISES:
                continue
            out.append(f"{path.relative_to(src.parents[1])}:{node.lineno} {exc.id}")
    return out


def test_no_bare_builtin_raise_in_the_library():
    bad = bare_raises()
    assert not bad, ("raise one of nanoscan.errors' classes (they subclass the builtins), e.g. ArgumentError "
                     "for ValueError:\n" + "\n".join(bad))


def test_the_raise_check_sees_a_bare_raise(tmp_path):
    pkg = tmp_path / "src" / "nanoscan"
    pkg.mkdir(parents=True)
    (pkg / "m.py").write_text("def f(x):\n    if x < 0:\n        raise ValueError(f'x must be >= 0; got {x}')\n"
                              "def __getattr__(name):\n    raise AttributeError(name)\n")
    assert bare_raises(pkg) == ["src/nanoscan/m.py:3 ValueError"]


def test_every_raised_class_is_a_nanoscan_error_and_subclasses_a_builtin():
    import nanoscan.errors as E
    for name in _error_classes():
        cls = getattr(E, name)
        assert issubclass(cls, E.NanoscanError) or cls is E.NanoscanError
        assert cls is E.NanoscanError or any(b.__module__ == "builtins" and b is not Exception for b in cls.__mro__[1:])


def test_docs_errors_lists_every_error_class():
    text = (ROOT / "docs" / "errors.md").read_text()
    listed = set(re.findall(r"^\| `(\w+)` \|", text, re.M))
    assert listed == _error_classes(), (f"docs/errors.md's class table and nanoscan.errors differ: missing "
                                        f"{sorted(_error_classes() - listed)}, extra {sorted(listed - _error_classes())}")
