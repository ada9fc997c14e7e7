"""docs/api.md is the API: its worked examples run, and each package's ``__all__`` is what it documents.

- Every ```python block of docs/api.md runs, in order, in one namespace, in an empty working
  folder (the doc says so). A block preceded by ``<!-- slow -->`` (one taking over 10 s) runs
  only in the slow suite, on a copy of the namespace, so no quick block depends on it.
- The "## Reference" section documents, under ``### `nanoscan.<package>```, one bullet per name
  (the backticked names before the em dash). A package's ``__all__`` must equal that set: an
  undocumented export and a documented name that is not exported both fail.
"""
from __future__ import annotations

import contextlib
import importlib
import os
import re
from pathlib import Path

import pytest

API_MD = Path(__file__).resolve().parents[1] / "docs" / "api.md"
SLOW_MARK = "<!-- slow -->"


def _blocks(text: str) -> list[tuple[str, str, bool]]:
    """Return [(heading, code, slow)] of the ```python blocks, in order."""
    out, heading = [], "top"
    for m in re.finditer(r"^(#{2,4} [^\n]+)$|^```python\n(.*?)^```$", text, flags=re.M | re.S):
        if m.group(1):
            heading = m.group(1).lstrip("#").strip()
            continue
        before = text[:m.start()].rstrip()
        out.append((heading, m.group(2), before.endswith(SLOW_MARK)))
    return out


def _reference(text: str) -> dict[str, set[str]]:
    """Return {package: documented names} from the "## Reference" section."""
    section = text.split("\n## Reference\n", 1)[1].split("\n## ", 1)[0]
    docs, pkg = {}, None
    for line in section.splitlines():
        head = re.match(r"^### `(nanoscan\.\w+)`\s*$", line)
        if head:
            pkg = head.group(1)
            docs[pkg] = set()
        elif line.startswith("- `") and pkg is not None:
            names = line[2:].split(" — ", 1)[0]
            docs[pkg] |= {tok.split("(")[0] for tok in re.findall(r"`([^`]+)`", names)}
    return docs


TEXT = API_MD.read_text(encoding="utf-8")
BLOCKS = _blocks(TEXT)
REFERENCE = _reference(TEXT)


def test_the_doc_has_a_worked_example_per_part():
    headings = " ".join(h.lower() for h, _, _ in BLOCKS)
    for part in ("load", "identify", "design", "scan", "robust", "export"):
        assert part in headings, f"docs/api.md has no worked example under a heading naming {part!r}"
    assert len(REFERENCE) >= 12, sorted(REFERENCE)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """The namespace the quick blocks share, and the folder they run in."""
    return {"ns": {"__name__": "api_md"}, "cwd": tmp_path_factory.mktemp("api_md"), "failed": None}


@contextlib.contextmanager
def _in(folder: Path):
    old = Path.cwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(old)


def _params():
    for i, (heading, code, slow) in enumerate(BLOCKS):
        marks = [pytest.mark.slow] if slow else []
        yield pytest.param(i, heading, code, slow, id=f"{i}-{re.sub(r'[^a-z]+', '-', heading.lower()).strip('-')}",
                           marks=marks)


@pytest.mark.parametrize("index, heading, code, slow", list(_params()))
def test_worked_example_runs(session, index, heading, code, slow, capsys):
    if session["failed"] is not None:
        pytest.fail(f"an earlier block ({session['failed']}) failed, and this one runs on what it made")
    ns = dict(session["ns"]) if slow else session["ns"]
    with _in(session["cwd"]):
        try:
            exec(compile(code, f"docs/api.md block {index} ({heading})", "exec"), ns)
        except BaseException:
            if not slow:
                session["failed"] = heading
            raise
    assert capsys.readouterr().out.strip(), f"the block under {heading!r} prints nothing for the reader"


@pytest.mark.parametrize("package", sorted(REFERENCE))
def test_all_is_what_the_doc_documents(package):
    mod = importlib.import_module(package)
    exported = set(getattr(mod, "__all__", ()))
    documented = REFERENCE[package]
    assert not exported - documented, f"{package}.__all__ exports names docs/api.md does not document: " \
                                      f"{sorted(exported - documented)}"
    assert not documented - exported, f"docs/api.md documents names {package}.__all__ does not export: " \
                                      f"{sorted(documented - exported)}"
    missing = sorted(n for n in exported if not hasattr(mod, n))
    assert not missing, f"{package}.__all__ names attributes the package lacks: {missing}"


def test_every_package_with_an_all_is_documented():
    root = Path(importlib.import_module("nanoscan").__file__).parent
    skip = {"cli", "experiments"}   # the command line and the runs behind it: docs/pipeline.md, --help
    packages = {f"nanoscan.{p.parent.name}" for p in root.glob("*/__init__.py") if p.parent.name not in skip}
    with_all = {p for p in packages if getattr(importlib.import_module(p), "__all__", None)}
    assert with_all <= set(REFERENCE), f"packages exporting names with no section in docs/api.md: " \
                                       f"{sorted(with_all - set(REFERENCE))}"


def test_scan_metrics_carry_their_unit_and_keep_their_json_keys():
    """Lengths on ScanMetrics end in _m (metres); to_dict_nm keeps metrics.json's keys, in nm."""
    from dataclasses import fields

    import numpy as np

    from nanoscan.scan import ScanMetrics, raster, scan_metrics

    r = raster(range_m=2e-6, lines=4, rate_hz=100.0, fs_hz=10_000.0)
    pos = r.reference + np.column_stack([np.zeros(r.n_samples), 3e-9 * np.sin(np.arange(r.n_samples))])
    m = scan_metrics(type("Rec", (), {"position": pos, "measured": pos})(), r)
    lengths = [f.name for f in fields(ScanMetrics) if f.type in ("float", float)]
    assert len(lengths) == 12 and all(n.endswith("_m") for n in lengths), lengths
    d = m.to_dict_nm()
    want = {f"{fig}_{tag}_nm" for fig in ("y_line_rms", "y_peak", "y_ref_rms", "y_ref_peak", "x_rms", "x_peak")
            for tag in ("measured", "true")} | {"lines_used", "samples_used"}
    assert set(d) == want
    for name in lengths:
        assert d[name[:-2] + "_nm"] == pytest.approx(getattr(m, name) * 1e9, rel=1e-15)
    dev = []                                                   # Table 1's figure, line by line
    for line in range(r.lines):
        y = pos[r.x_central & (r.line == line), 1]
        dev.extend(y - y.mean())
    assert m.y_line_rms_true_m == pytest.approx(np.sqrt(np.mean(np.square(dev))), rel=1e-12)
    assert m.y_line_rms_true_m > 1e-9
