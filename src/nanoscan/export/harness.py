"""Compile exported C with a small driver and run it from Python (tests, benchmarks, checks).

The driver reads raw little-endian float64 samples ``r_x r_y v_x v_y`` from a file, runs
``NAME_step`` on each from ``NAME_init``, and writes ``u_x u_y sat`` (float64) back; or, in
``bench`` mode, times the step with ``clock_gettime`` and prints the median ns per step.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from nanoscan.errors import ToolchainError

#: Flags every generated file must compile warning-free with.
STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]

_DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "@P@.h"

typedef @P@_real_t real_t;

static int cmp_ll(const void *a, const void *b)
{
    long long x = *(const long long *)a, y = *(const long long *)b;
    return (x > y) - (x < y);
}

static long long now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

int main(int argc, char **argv)
{
    static @P@_t s;
    if (argc >= 2 && strcmp(argv[1], "bench") == 0) {
        /* bench STEPS_PER_BATCH BATCHES: median over batches of ns per step */
        long steps = argc > 2 ? atol(argv[2]) : 100000, batches = argc > 3 ? atol(argv[3]) : 21, b, k;
        long long *t = malloc(sizeof(long long) * (size_t)batches);
        real_t r[2] = {0, 0}, v[2], u[2];
        volatile real_t sink = 0;
        unsigned int seed = 1u;
        if (!t) return 3;
        @P@_init(&s);
        for (b = 0; b < batches; b++) {
            long long t0 = now_ns();
            for (k = 0; k < steps; k++) {
                seed = seed * 1664525u + 1013904223u;
                v[0] = (real_t)((int)(seed >> 16) - 32768) * (real_t)1e-6;
                v[1] = -v[0];
                @P@_step(&s, r, v, u);
                sink += u[0];
            }
            t[b] = now_ns() - t0;
        }
        qsort(t, (size_t)batches, sizeof(long long), cmp_ll);
        printf("%.3f\n", (double)t[batches / 2] / (double)steps);
        free(t);
        (void)sink;
        return 0;
    }
    if (argc < 3) {
        fprintf(stderr, "usage: %s IN OUT [wide] | bench [STEPS BATCHES]\n", argv[0]);
        return 2;
    }
    {
        FILE *fi = fopen(argv[1], "rb"), *fo = fopen(argv[2], "wb");
        double in[4], out[3];
        if (!fi || !fo) return 2;
        @P@_init(&s);
        if (argc > 3 && strcmp(argv[3], "wide") == 0) {
            s.u_min[0] = s.u_min[1] = (real_t)-1e30;
            s.u_max[0] = s.u_max[1] = (real_t)1e30;
        }
        while (fread(in, sizeof(double), 4, fi) == 4) {
            real_t r[2], v[2], u[2];
            int sat;
            r[0] = (real_t)in[0]; r[1] = (real_t)in[1];
            v[0] = (real_t)in[2]; v[1] = (real_t)in[3];
            sat = @P@_step(&s, r, v, u);
            out[0] = u[0]; out[1] = u[1]; out[2] = sat;
            if (fwrite(out, sizeof(double), 3, fo) != 3) return 2;
        }
        fclose(fi);
        fclose(fo);
    }
    return 0;
}
"""


@dataclass(frozen=True)
class Harness:
    """A compiled driver executable for one exported controller."""

    exe: Path
    prefix: str

    def run(self, r, v, *, wide: bool = False):
        """Return (u (N, 2), sat (N,)) of the compiled step over inputs r, v (N, 2) from init."""
        r = np.asarray(r, float)
        v = np.asarray(v, float)
        data = np.ascontiguousarray(np.column_stack([r, v]), dtype="<f8")
        with tempfile.TemporaryDirectory() as td:
            fi, fo = Path(td) / "in.bin", Path(td) / "out.bin"
            data.tofile(fi)
            cmd = [str(self.exe), str(fi), str(fo)] + (["wide"] if wide else [])
            subprocess.run(cmd, check=True, capture_output=True, timeout=600)
            out = np.fromfile(fo, dtype="<f8").reshape(-1, 3)
        return out[:, :2], out[:, 2].astype(int)

    def bench(self, steps: int = 100000, batches: int = 21) -> float:
        """Return the median ns per step over ``batches`` batches of ``steps`` steps."""
        p = subprocess.run([str(self.exe), "bench", str(steps), str(batches)], check=True,
                           capture_output=True, text=True, timeout=600)
        return float(p.stdout.strip())


def find_cc() -> str | None:
    """Return the C compiler to use (``$CC``, gcc or cc), or None when there is none."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return cand
    return None


def build_harness(src_dir, prefix: str, work_dir=None, *, opt: str = "-O2", extra_flags=()) -> Harness:
    """Return a ``Harness``: compile ``src_dir/prefix.c`` with the driver under STRICT_FLAGS.

    Raises RuntimeError with the compiler's message if it does not compile warning-free.
    """
    cc = find_cc()
    if cc is None:
        raise ToolchainError("no C compiler found (set CC, or install gcc)")
    src_dir = Path(src_dir)
    work_dir = Path(work_dir) if work_dir is not None else src_dir
    work_dir.mkdir(parents=True, exist_ok=True)
    drv = work_dir / f"{prefix}_driver.c"
    drv.write_text(_DRIVER.replace("@P@", prefix), encoding="utf-8")
    exe = work_dir / f"{prefix}_driver"
    cmd = [cc, *STRICT_FLAGS, opt, *extra_flags, "-I", str(src_dir), str(src_dir / f"{prefix}.c"), str(drv),
           "-o", str(exe), "-lm"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise ToolchainError(f"compiling {prefix}.c failed:\n{' '.join(cmd)}\n{p.stderr}")
    return Harness(exe=exe, prefix=prefix)
