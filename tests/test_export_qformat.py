"""export-c --arith q31|q15: integer C, bit-exact to the Python reference, strict C99, Cortex-M0+ build."""
import re
import shutil
import subprocess

import pytest

from nanoscan.export.fixed import fixed_realization, run_fixed
from nanoscan.export.qformat import cortex_m0plus_figures, export_fixed_c, generate_fixed_c, vector_codes

GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc not on PATH: cannot compile the generated code")
STRICT = ["-Wall", "-Wextra", "-Werror", "-std=c99", "-pedantic"]


def _build_check(d, prefix):
    subprocess.run([GCC, *STRICT, "-O2", f"{prefix}.c", f"{prefix}_check.c", "-o", "chk"], cwd=d, check=True)
    return subprocess.run(["./chk"], cwd=d, stdin=open(d / f"{prefix}_vectors.csv"), capture_output=True, text=True)


@needs_gcc
def test_q31_c_is_bit_exact_over_the_vectors_saturation_included(paper_design, yong2009, tmp_path):
    res = export_fixed_c(paper_design.controller, tmp_path, prefix="kq", stage=yong2009, vectors=20000)
    rows = [ln.split(",") for ln in res.vectors_path.read_text().splitlines() if ln[0].isdigit()]
    assert len(rows) == 20000 and sum(r[-1] != "0" for r in rows) > 500     # the tail saturates both ways
    proc = _build_check(tmp_path, "kq")
    assert proc.returncode == 0 and "0 differ" in proc.stdout and "PASS" in proc.stdout, proc.stdout


@needs_gcc
def test_checker_fails_on_one_changed_code(paper_design, yong2009, tmp_path):
    res = export_fixed_c(paper_design.controller, tmp_path, prefix="kq", stage=yong2009, vectors=500)
    lines = res.vectors_path.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("300,"))
    f = lines[k].split(",")
    f[5] = str(int(f[5]) + 1)
    lines[k] = ",".join(f)
    res.vectors_path.write_text("\n".join(lines) + "\n")
    proc = _build_check(tmp_path, "kq")
    assert proc.returncode == 1 and "1 differ" in proc.stdout and "k = 300" in proc.stdout


@needs_gcc
def test_q15_c_matches_its_reference_exactly(paper_design, yong2009, tmp_path):
    """q15 is refused for export on this design (too short); its C still equals its Python reference."""
    fx = fixed_realization(paper_design.controller, yong2009, arith="q15", strict=False)
    g = generate_fixed_c(fx, "k15")
    (tmp_path / "k15.h").write_text(g.header)
    (tmp_path / "k15.c").write_text(g.source)
    from nanoscan.export.qformat import check_source, vectors_csv
    (tmp_path / "k15_vectors.csv").write_text(vectors_csv(fx, "k15", g.code_id, 5000))
    (tmp_path / "k15_check.c").write_text(check_source("k15"))
    assert "PASS" in _build_check(tmp_path, "k15").stdout


def test_step_has_no_float_no_libm_and_no_allocation(paper_design, yong2009):
    g = generate_fixed_c(fixed_realization(paper_design.controller, yong2009), "kq")
    code = re.sub(r"/\*.*?\*/", "", g.header + g.source, flags=re.S)      # the code, not its comments
    for word in ("float", "double", "math.h", "malloc", "static int64_t kq_x", "stdlib"):
        assert word not in code
    assert "(float)" not in code and "." not in re.sub(r'"[^"]*"|#include.*', "", code)   # no float literal
    assert re.search(r"int kq_step\(kq_t \*s, const int16_t r\[2\], const int16_t v\[2\], int16_t u\[2\]\)", code)
    assert "nearest, ties toward +infinity" in g.header and "l1 norm" in g.header


def test_vector_codes_are_16_bit_and_the_reference_runs_from_reset(paper_design, yong2009):
    fx = fixed_realization(paper_design.controller, yong2009)
    r, v = vector_codes(fx, 2000)
    assert r.min() >= -32768 and r.max() <= 32767 and v.min() >= -32768 and v.max() <= 32767
    U1, _ = run_fixed(fx, r, v)
    U2, _ = run_fixed(fx, r, v)
    assert (U1 == U2).all()


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                    reason="arm-none-eabi-gcc not on PATH (.ci/run installs gcc-arm-none-eabi)")
def test_cross_compiles_for_cortex_m0plus_and_reports_size_and_cycles(paper_design, yong2009, tmp_path):
    g = generate_fixed_c(fixed_realization(paper_design.controller, yong2009), "kq")
    fig = cortex_m0plus_figures(g, tmp_path)
    assert 1000 < fig["text_bytes"] < 20000
    assert fig["lmul_calls"] > 0 and fig["cycles_per_step"] > fig["step_instructions"]


def test_cli_export_c_arith_q31_and_one_line_refusals(run_cli, tmp_path):
    from nanoscan.export import examples
    from nanoscan.formats.controller_json import save
    k = tmp_path / "k.json"
    save(examples.integral_notch(), k)
    proc = run_cli("export-c", k, "--out", tmp_path / "o", "--prefix", "kq", "--arith", "q31", "--vectors", "300")
    assert proc.returncode == 0, proc.stderr
    assert "SQNR" in proc.stdout and (tmp_path / "o" / "kq_check.c").is_file()
    for extra, needle in ((["--arith", "q15"], "needs"), (["--arith", "q31", "--form", "sos"], "--form must be ss"),
                          (["--arith", "q31", "--float32"], "contradicts")):
        proc = run_cli("export-c", k, "--out", tmp_path / "bad", "--prefix", "kq", *extra)
        assert proc.returncode != 0 and needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())
