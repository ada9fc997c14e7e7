"""The house rules of issue 10, checked on the source tree (docs/architecture.md).

- Imports run one way, in the order the data flows (``LAYERS``); no library module imports a
  ``cli`` module; imports sit at module level unless a comment on the line before (or a
  module comment with the words "imported lazily") says why.
- No function over ``MAX_LINES`` lines (its docstring aside) in ``src/`` and ``csrc/`` unless a comment at its top
  says why it must be one piece (the words ``one piece``).
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "nanoscan"
MAX_LINES = 60

# Rank of each package: a module may import packages of its own rank or lower only.
LAYERS = {
    "errors": 0, "progress": 0, "formats": 0, "paper": 0, "_core": 0,
    "stage": 1,
    "sim": 2,
    "ident": 3,
    "design": 4,
    "scan": 5, "noise": 5,
    "track": 6,
    "image": 7, "robust": 7,
    "export": 8,
    "report": 9, "sweep": 9,
    "experiments": 10,
    "cli": 11, "__main__": 11, "__init__": 11,
}


def _modules():
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC)
        yield path, rel.parts


def _package(parts: tuple) -> str:
    return parts[0][:-3] if len(parts) == 1 else parts[0]


def _is_cli(parts: tuple) -> bool:
    """True for the modules of the CLI layer: the ``nanoscan.cli`` package and ``__main__``."""
    return parts[0] in ("cli", "__main__.py")


def _nanoscan_imports(tree: ast.Module):
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "nanoscan":
                for alias in node.names:
                    yield node, f"nanoscan.{alias.name}"
            elif node.module.startswith("nanoscan."):
                yield node, node.module
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("nanoscan."):
                    yield node, alias.name


def test_layers_table_covers_every_package():
    packages = {_package(parts) for _, parts in _modules()}
    assert packages - set(LAYERS) == set(), "add the new package to LAYERS and docs/architecture.md"


def test_imports_run_one_way():
    bad = []
    for path, parts in _modules():
        own = LAYERS[_package(parts)]
        for node, target in _nanoscan_imports(ast.parse(path.read_text())):
            tparts = target.split(".")[1:]
            if tparts[0] == "cli" and not _is_cli(parts):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} imports a CLI module {target}")
                continue
            rank = LAYERS.get(tparts[0])
            if rank is not None and rank > own:
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} ({_package(parts)}, layer {own}) "
                           f"imports {target} (layer {rank})")
    assert not bad, "\n".join(bad)


def _local_imports_without_reason(path: Path):
    text = path.read_text()
    lines = text.splitlines()
    # A module may give its reason once, in a comment or its docstring: "imported lazily"
    # (e.g. CLI modules: `nanoscan --help` must not load scipy, control and matplotlib).
    if re.search(r"imported lazily", text, re.I):
        return
    tree = ast.parse("\n".join(lines))
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                before = lines[node.lineno - 2].strip() if node.lineno >= 2 else ""
                same = lines[node.lineno - 1]
                if not before.startswith("#") and "#" not in same:
                    yield node.lineno


def test_imports_at_module_level_unless_a_comment_says_why():
    bad = []
    for path, _ in _modules():
        bad += [f"{path.relative_to(ROOT)}:{n}" for n in _local_imports_without_reason(path)]
    assert not bad, "function-level imports without a comment saying why:\n" + "\n".join(bad)


def _long_python_functions(path: Path):
    lines = path.read_text().splitlines()
    for node in ast.walk(ast.parse("\n".join(lines))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            body0 = node.body[0]
            if isinstance(body0, ast.Expr) and isinstance(getattr(body0, "value", None), ast.Constant) \
                    and isinstance(body0.value.value, str):
                n -= body0.end_lineno - body0.lineno + 1   # the docstring is not code
            head = "\n".join(lines[node.lineno - 1:node.lineno + 12]).lower()
            if n > MAX_LINES and "one piece" not in head:
                yield node.name, node.lineno, n


def test_no_long_python_function_without_a_reason():
    bad = []
    for path, _ in _modules():
        bad += [f"{path.relative_to(ROOT)}:{ln} {name}() {n} lines" for name, ln, n in _long_python_functions(path)]
    assert not bad, f"functions over {MAX_LINES} lines without a 'one piece' comment:\n" + "\n".join(bad)


_C_DEF = re.compile(r"^[A-Za-z_][\w \*]*\b(\w+)\s*\([^;]*$")


def _long_c_functions(path: Path):
    lines = path.read_text().splitlines()
    i = 0
    while i < len(lines):
        m = _C_DEF.match(lines[i])
        if m and not lines[i].startswith(("typedef", "struct", "enum", "#")):
            j = i
            while j < len(lines) and "{" not in lines[j] and ";" not in lines[j]:
                j += 1
            if j < len(lines) and "{" in lines[j] and ";" not in lines[j].split("{")[0]:
                depth, k = 0, j
                while k < len(lines):
                    depth += lines[k].count("{") - lines[k].count("}")
                    if depth == 0:
                        break
                    k += 1
                n = k - i + 1
                head = "\n".join(lines[max(0, i - 6):j + 6]).lower()
                if n > MAX_LINES and "one piece" not in head:
                    yield m.group(1), i + 1, n
                i = k
        i += 1


def test_no_long_c_function_without_a_reason():
    bad = []
    for path in sorted((ROOT / "csrc").rglob("*.[ch]")):
        if "tests" in path.parts:
            continue
        bad += [f"{path.relative_to(ROOT)}:{ln} {name}() {n} lines" for name, ln, n in _long_c_functions(path)]
    assert not bad, f"C functions over {MAX_LINES} lines without a 'one piece' comment:\n" + "\n".join(bad)


@pytest.mark.parametrize("doc", ["architecture.md", "api.md", "errors.md"])
def test_docs_name_nothing_outside_the_repository(doc):
    text = (ROOT / "docs" / doc).read_text()
    assert "shared/" not in text and "../" not in text


def test_no_library_package_keeps_a_cli_module():
    # The commands live in nanoscan/cli/ (one layer above every library package), nowhere else.
    strays = [str(p.relative_to(ROOT)) for p in SRC.rglob("cli.py")]
    assert strays == [], f"move these into src/nanoscan/cli/: {strays}"
