"""examples/tour.ipynb runs from top to bottom, draws its figures, and is committed without outputs.

The notebook is executed by nbclient in a kernel of this very Python (a kernel spec written into
the test's folder, so a user's own "python3" kernel is not picked up), in an empty working
folder, with BLAS limited to one thread as the CLI does.
"""
from __future__ import annotations

import base64
import importlib
import json
import os
import re
import sys
from pathlib import Path

import pytest

TOUR = Path(__file__).resolve().parents[1] / "examples" / "tour.ipynb"
PARTS = ("stage", "frf", "identification", "design", "scan", "learning", "image", "robust")


def _notebook() -> dict:
    return json.loads(TOUR.read_text(encoding="utf-8"))


def test_the_tour_is_committed_without_outputs_and_covers_every_part():
    nb = _notebook()
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert code, "examples/tour.ipynb has no code cell"
    dirty = [i for i, c in enumerate(code) if c.get("outputs") or c.get("execution_count") is not None]
    assert not dirty, f"examples/tour.ipynb is committed with outputs in code cells {dirty}: clear them"
    headings = " ".join("".join(c["source"]).lower() for c in nb["cells"] if c["cell_type"] == "markdown")
    missing = [p for p in PARTS if p not in headings]
    assert not missing, f"the tour's text never names {missing}"
    source = "\n".join("".join(c["source"]) for c in code)
    imports = re.findall(r"^from nanoscan import (.+)$", source, flags=re.M)
    assert imports and "nanoscan." not in source, "the tour imports nanoscan's packages as `from nanoscan import ...`"
    aliases = {}
    for item in ",".join(imports).split(","):
        pkg, _, alias = item.strip().partition(" as ")
        aliases[alias or pkg] = pkg
    private = []
    for alias, pkg in aliases.items():
        public = set(importlib.import_module(f"nanoscan.{pkg}").__all__)
        private += [f"{alias}.{n}" for n in set(re.findall(rf"(?<![\w.]){alias}\.(\w+)", source)) - public]
    assert not private, f"the tour uses names outside the documented API (docs/api.md): {sorted(private)}"


def _kernel_spec(folder: Path) -> str:
    """Write a kernel spec running this Python into ``folder``/kernels; return its name."""
    name = "nanoscan-tour-test"
    spec = folder / "kernels" / name
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "nanoscan tour test", "language": "python"}), encoding="utf-8")
    return name


@pytest.mark.slow
def test_the_tour_runs_and_draws_its_figures(tmp_path, monkeypatch):
    why = "the tour needs nbclient, nbformat and ipykernel (the test extra: pip install nbclient nbformat ipykernel)"
    nbformat = pytest.importorskip("nbformat", reason=why)
    nbclient = pytest.importorskip("nbclient", reason=why)
    pytest.importorskip("ipykernel", reason=why)
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    here = str(Path(importlib.import_module("nanoscan").__file__).resolve().parents[1])   # the nanoscan under test
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([here] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    kernel = _kernel_spec(tmp_path / "jupyter")
    work = tmp_path / "work"
    work.mkdir()
    nb = nbformat.read(TOUR, as_version=4)
    nbclient.NotebookClient(nb, timeout=300, kernel_name=kernel, resources={"metadata": {"path": str(work)}}).execute()

    stderr = [o["text"] for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "stream" and o.name == "stderr"]
    assert not stderr, "the tour printed to stderr (a warning or an error):\n" + "\n".join(stderr)
    pngs = [base64.b64decode(o["data"]["image/png"]) for c in nb.cells if c.cell_type == "code"
            for o in c.outputs if o.output_type == "display_data" and "image/png" in o.get("data", {})]
    assert len(pngs) >= len(PARTS), f"the tour drew {len(pngs)} figures; one a part ({len(PARTS)}) at least"
    assert all(p.startswith(b"\x89PNG") and len(p) > 5000 for p in pngs), "a figure is empty or not a PNG"
    text = "".join(o["text"] for c in nb.cells if c.cell_type == "code" for o in c.outputs
                   if o.output_type == "stream" and o.name == "stdout")
    for claim in ("order ", "method hinf", "closed loop", "with ILC", "disk margin", "mu peak"):
        assert claim in text, f"the tour's output lacks {claim!r}"
    assert (work / "tour_frf.csv").is_file(), "the tour writes its files into its working folder"
    assert not (TOUR.parent / "tour_frf.csv").exists(), "the tour wrote into examples/"
