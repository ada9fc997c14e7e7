"""A wheel a lab can install without a compiler (issue 19 item 8; ``scripts/build_wheel.sh``, ``make wheel``).

The script builds the wheel from ``git archive HEAD`` (a clean tree, not build/), repairs it to a
manylinux tag with auditwheel, installs it into a fresh venv whose PATH has no compiler and runs
``nanoscan reproduce --fast`` there. This test runs it end to end (about a minute; needs PyPI for
the build requirements, auditwheel and the binary wheels of the dependencies) and checks what it
reports against the wheel itself: the tag in its file name and in its WHEEL metadata.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "build_wheel.sh"


@pytest.mark.slow
def test_wheel_from_a_clean_tree_is_manylinux_and_runs_reproduce_without_a_compiler(tmp_path):
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs the git checkout (the wheel is built from git archive HEAD)")
    out = tmp_path / "dist"
    proc = subprocess.run(["bash", str(SCRIPT), str(out)], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    wheels = list(out.glob("nanoscan-*.whl"))
    assert len(wheels) == 1, wheels
    wheel = wheels[0]
    m = re.search(r"-(manylinux_\d+_\d+_x86_64|manylinux_\d+_\d+_aarch64)\.whl$", wheel.name)
    assert m, f"{wheel.name}: no manylinux platform tag"
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        meta = z.read(next(n for n in names if n.endswith(".dist-info/WHEEL"))).decode()
    assert "Tag: " in meta and m.group(1) in meta, meta
    assert any(re.fullmatch(r"nanoscan/_core\.cpython-\d+.*\.so", n) for n in names), "no compiled _core in the wheel"
    assert any(n.startswith("nanoscan/stage/presets/") for n in names), "no stage presets in the wheel"
    assert f"tag {m.group(1)} (auditwheel show)" in proc.stdout, proc.stdout
    assert "nanoscan reproduce --fast" in proc.stdout and "no compiler on PATH" in proc.stdout
