"""The house rules of issue 10, checked on the source tree (docs/architecture.md).

- Imports run one way, in the order the data flows (``LAYERS``), and the whole graph (Python
  imports, lazy ones included, and C includes and calls between units) has no upward edge and
  no cycle (issue 20); no library module imports a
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


# -- issue 20: the whole import graph (Python, lazy imports included, and C), upward edges and cycles --

#: C units: a file's stem without ``_impl`` (ns_modal.c + ns_modal_impl.h are ``ns_modal``);
#: the public headers of csrc/include are the API (types and prototypes), the bottom layer.
#: The real-time loop (csrc/rt) and the Python extension (csrc/python) sit on top.
C_LAYERS = {"api": 0, "ns_common": 1, "ns_simd": 1, "ns_rt_io": 1, "ns_rng": 2, "ns_modal": 2, "ns_ss": 2,
            "ns_kernels": 3, "ns_avx": 4, "ns_stage": 5, "ns_sim": 6, "ns_rt_card": 7, "ns_rt_sim": 7,
            "ns_rt_loop": 8, "_core": 8}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def python_import_graph(src: Path = None) -> dict:
    """{module: {imported module}} of every nanoscan import, at module level or inside a function."""
    src = src or SRC
    paths = {_module_name(p): p for p in sorted(src.rglob("*.py"))}
    graph = {}
    for mod, path in paths.items():
        is_pkg = path.name == "__init__.py"
        out = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[:len(base) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if not target.startswith("nanoscan"):
                    continue
                for alias in node.names:
                    sub = f"{target}.{alias.name}"
                    out.add(sub if sub in paths else target)
            elif isinstance(node, ast.Import):
                out |= {a.name for a in node.names if a.name.startswith("nanoscan")}
        # a module importing its own package's __init__ (or its parent packages) is not an edge:
        # Python runs a package's __init__ before any of its modules anyway
        graph[mod] = {t for t in out if t in paths and t != mod and not mod.startswith(t + ".")}
    return graph


def _layer_of(mod: str) -> int:
    parts = mod.split(".")[1:]
    if not parts:
        return LAYERS["__init__"]
    return LAYERS.get(parts[0], LAYERS.get(parts[0].removesuffix(".py")))


def upward_edges(graph: dict, rank) -> list:
    return sorted(f"{a} -> {b}" for a, outs in graph.items() for b in outs
                  if rank(a) is not None and rank(b) is not None and rank(b) > rank(a))


def cycles(graph: dict) -> list:
    """The strongly connected components with more than one node (Tarjan), each sorted."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def _c_strip(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    text = re.sub(r"//[^\n]*", " ", text)
    text = re.sub(r'"(\\.|[^"\\])*"', '""', text)
    text = re.sub(r'extern\s*""\s*\{', " ", text)
    return re.sub(r"^[ \t]*#(?:[^\n]*\\\n)*[^\n]*", " ", text, flags=re.M)


def _c_bodies(text: str) -> str:
    depth, out = 0, []
    for ch in text:
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        out.append(ch if depth > 0 or ch == "\n" else " ")
    return "".join(out)


def _c_unit(path: Path) -> str:
    return "api" if "include" in path.parts else path.stem.removesuffix("_impl")


_C_DEF = re.compile(r"\b([A-Za-z_]\w*)\s*\([^;{}()]*(?:\([^()]*\)[^;{}()]*)*\)\s*\{")
_C_KEYWORDS = {"if", "for", "while", "switch", "return", "sizeof", "defined"}


def c_graph(csrc: Path = None) -> dict:
    """{unit: {unit}}: what each C unit includes, and whose functions its function bodies call."""
    csrc = csrc or ROOT / "csrc"
    files = sorted(p for p in csrc.rglob("*.[ch]") if "tests" not in p.parts)
    defined = {}
    for p in files:
        text = _c_strip(p.read_text())
        for m in _C_DEF.finditer(text):
            if m.group(1) not in _C_KEYWORDS and text[:m.start()].count("{") == text[:m.start()].count("}"):
                defined.setdefault(m.group(1), _c_unit(p))
    by_name = {p.name: p for p in files}
    graph = {}
    for p in files:
        unit, raw = _c_unit(p), p.read_text()
        out = graph.setdefault(unit, set())
        for m in re.finditer(r'#\s*include\s*"([^"]+)"', raw):
            inc = by_name.get(Path(m.group(1)).name)
            if inc is not None:
                out.add(_c_unit(inc))
        for m in re.finditer(r"\b([A-Za-z_]\w*)\s*\(", _c_bodies(_c_strip(raw))):
            if m.group(1) in defined:
                out.add(defined[m.group(1)])
        out.discard(unit)
    return graph


def test_python_import_graph_has_no_upward_edge_and_no_cycle():
    graph = python_import_graph()
    up = upward_edges(graph, _layer_of)
    circles = cycles(graph)
    assert not up, "imports that run up the layers (lazy ones included):\n" + "\n".join(up)
    assert not circles, "import cycles (lazy imports included):\n" + "\n".join(" <-> ".join(c) for c in circles)


def test_c_graph_has_no_upward_edge_and_no_cycle():
    graph = c_graph()
    assert set(graph) <= set(C_LAYERS), f"add the new C unit to C_LAYERS: {sorted(set(graph) - set(C_LAYERS))}"
    up = upward_edges(graph, C_LAYERS.get)
    circles = cycles(graph)
    assert not up, "C units that include or call a higher unit:\n" + "\n".join(up)
    assert not circles, "C units that refer to each other in a loop:\n" + "\n".join(" <-> ".join(c) for c in circles)


def test_the_graphs_see_a_planted_cycle_and_upward_edge():
    # the checks above are only as good as the graph: a known circle and a known upward edge are found
    g = {"nanoscan.stage.model": {"nanoscan.stage.from_model"}, "nanoscan.stage.from_model": {"nanoscan.stage.model"},
         "nanoscan.sim.core": {"nanoscan.design.axis"}}
    assert cycles(g) == [["nanoscan.stage.from_model", "nanoscan.stage.model"]]
    assert upward_edges(g, _layer_of) == ["nanoscan.sim.core -> nanoscan.design.axis"]
    lazy = python_import_graph()
    assert "nanoscan.sim.core" in lazy and lazy["nanoscan.cli.entry"], "the graph holds the CLI's lazy imports"
