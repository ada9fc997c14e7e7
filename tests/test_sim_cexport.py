"""The stage coefficients exported as a C header run the same stage in a plain C program."""
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import nanoscan.stage as stage_mod
from nanoscan import _core
from nanoscan.sim import EFFECTS, simulate_drive, stage_coefficients
from nanoscan.sim.cexport import c_header, work_len, write_c_header

ROOT = Path(__file__).resolve().parents[1]

PROGRAM = r"""
#include <stdio.h>
#include "nanoscan/ns_stage.h"
#include "stage_test.h"
int main(void) {
    ns_stage_cfg cfg; ns_stage st; static double work[STAGE_TEST_WORK_LEN];
    double v[2], p[2], u[2], q[2]; int sat[2], k;
    stage_test_cfg(&cfg);
    if (ns_stage_work_len(&cfg) != STAGE_TEST_WORK_LEN) { printf("work_len %zu\n", ns_stage_work_len(&cfg)); return 2; }
    if (ns_stage_init(&st, &cfg, work, STAGE_TEST_WORK_LEN, 11, NS_FX_ALL) != NS_OK) return 3;
    for (k = 0; k < 3000; ++k) {
        if (ns_stage_sample(&st, v, p) != NS_OK) return 4;
        printf("%.17g %.17g %.17g %.17g\n", v[0], v[1], p[0], p[1]);
        u[0] = 0.8 * ((k / 500) % 2) - 0.2; u[1] = -0.5 * ((k / 300) % 2);
        if (ns_stage_step(&st, u, q, sat) != NS_OK) return 5;
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def st():
    return stage_mod.load("yong2009")


def test_header_work_len_matches_the_c_core(st):
    co = stage_coefficients(st)
    assert work_len(co) == _core.stage_work_len(co.cfg_dict())


def test_header_rejects_a_bad_prefix(st):
    with pytest.raises(ValueError, match=r"prefix must be a C identifier \(\[A-Za-z_\]\[A-Za-z0-9_\]\*\); got '9lives'"):
        c_header(st, prefix="9lives")


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
def test_exported_header_reproduces_simulate_drive(st, tmp_path):
    write_c_header(st, tmp_path / "stage_test.h", prefix="stage_test")
    (tmp_path / "main.c").write_text(PROGRAM)
    exe = tmp_path / "stage_test"
    srcs = sorted(str(p) for p in (ROOT / "csrc" / "src").glob("*.c"))
    subprocess.run(["cc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{ROOT / 'csrc' / 'include'}",
                    f"-I{tmp_path}", str(tmp_path / "main.c"), *srcs, "-lm", "-o", str(exe)], check=True,
                   capture_output=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    c = np.array([[float(x) for x in line.split()] for line in out.splitlines()])
    k = np.arange(3000)
    u = np.c_[0.8 * ((k // 500) % 2) - 0.2, -0.5 * ((k // 300) % 2)]
    res = simulate_drive(st, u, seed=11, effects={e: True for e in EFFECTS})
    np.testing.assert_allclose(c[:, :2], res.measured_v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c[:, 2:], res.position, rtol=0, atol=1e-18)
