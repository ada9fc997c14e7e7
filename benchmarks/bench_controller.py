"""Speed of the exported controller step, and the reference real-time loop at 40 kHz.

Run: .venv/bin/python benchmarks/bench_controller.py [--seconds S] [--quick]

1. Step of an 8-state-per-axis controller (examples.integral_notch: integrator, 3 Hz lag,
   lightly damped pair at the 2.7 kHz mode, 6 kHz notch, roll-off; 16 states, 2x2),
   median ns per step over batches, side by side in this run:
     generated C, float32 and float64 (modal delta form, saturation + anti-windup)
     the C core's dense state space ns_ss_step on the same controller (what the simulator runs)
     numpy: the same step as matrix products x = A x + B e, u = C x + D e, one call per sample
   Target: generated step <= 100 ns median.
2. The reference loop csrc/rt at 40 kHz on the simulated stage for --seconds (default 10):
   wake-up latency p50/p99/max, plain absolute-deadline sleeping and sleep + spin.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nanoscan import paper
from nanoscan.formats.controller_json import Controller
from nanoscan.design import hinf_axis
from nanoscan.export import examples, export_c, stacked_ss
from nanoscan.export.harness import build_harness, find_cc
from nanoscan.export.rt import build_rt

ROOT = Path(__file__).resolve().parents[1]
CSRC = ROOT / "csrc"

_DENSE = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "nanoscan/ns_ss.h"
#include "dense_coef.h"
static long long now_ns(void){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return (long long)t.tv_sec*1000000000LL+t.tv_nsec;}
static int cmp(const void*a,const void*b){long long x=*(const long long*)a,y=*(const long long*)b;return (x>y)-(x<y);}
int main(int argc,char**argv){
  long steps=atol(argv[1]),batches=atol(argv[2]),b,k; long long t[101];
  static double x[NX],w[NX]; double e[2]={0,0},u[2]; volatile double sink=0; unsigned s=1u; ns_ss ss;
  if(batches>101)batches=101;
  ns_ss_init(&ss,NX,2,2,A,B,C,D,x,w);
  for(b=0;b<batches;b++){long long t0=now_ns();
    for(k=0;k<steps;k++){s=s*1664525u+1013904223u;e[0]=((int)(s>>16)-32768)*1e-6;e[1]=-e[0];ns_ss_step(&ss,e,u);sink+=u[0];}
    t[b]=now_ns()-t0;}
  qsort(t,(size_t)batches,sizeof t[0],cmp);printf("%.3f\n",(double)t[batches/2]/(double)steps);(void)sink;return 0;}
"""


def _carr(name, M):
    M = np.asarray(M, float).ravel()
    return f"static const double {name}[{max(M.size, 1)}] = {{{', '.join(repr(float(v)) for v in M) or '0'}}};"


def bench_dense_c(A, B, C, D, work: Path, steps: int, batches: int) -> float:
    """Median ns per step of the C core's dense ns_ss_step on (A, B, C, D)."""
    (work / "dense_coef.h").write_text("\n".join([f"#define NX {A.shape[0]}", _carr("A", A), _carr("B", B),
                                                  _carr("C", C), _carr("D", D)]) + "\n")
    (work / "dense.c").write_text(_DENSE)
    exe = work / "dense"
    subprocess.run([find_cc(), "-std=c99", "-O2", "-I", str(CSRC / "include"), "-I", str(work), str(work / "dense.c"),
                    str(CSRC / "src" / "ns_ss.c"), str(CSRC / "src" / "ns_common.c"), "-o", str(exe), "-lm"],
                   check=True, capture_output=True)
    p = subprocess.run([str(exe), str(steps), str(batches)], check=True, capture_output=True, text=True)
    return float(p.stdout)


def bench_numpy(A, B, C, D, steps: int, batches: int) -> float:
    """Median ns per step of the controller step as numpy matrix products (one Python call per sample)."""
    x = np.zeros(A.shape[0])
    e = np.zeros(2)
    rng = np.random.default_rng(0)
    es = rng.standard_normal((steps, 2)) * 1e-3
    times = []
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        for k in range(steps):
            e = es[k]
            u = C @ x + D @ e
            x = A @ x + B @ e
        times.append((time.perf_counter_ns() - t0) / steps)
    del u
    return statistics.median(times)


def bench_steps(td: Path, steps: int, batches: int, np_steps: int, np_batches: int) -> None:
    """Print the step times: generated C float32/float64, the dense C core, numpy (part 1)."""
    ctrl = examples.integral_notch()
    A, B, C, D = stacked_ss(ctrl)
    res = {}
    for single in (True, False):
        d = td / ("f32" if single else "f64")
        export_c(ctrl, d, prefix="kb", single=single, sim_stage=True)
        res[single] = build_harness(d, "kb").bench(steps, batches)
    dense = bench_dense_c(A, B, C, D, td, steps, batches)
    npy = bench_numpy(A, B, C, D, np_steps, np_batches)
    print(f"controller step: {A.shape[0]} states (8 per axis), 2 inputs, 2 outputs, median of {batches} batches "
          f"of {steps} steps (numpy: {np_batches} x {np_steps})")
    print(f"  generated C float32   {res[True]:8.1f} ns/step")
    print(f"  generated C float64   {res[False]:8.1f} ns/step")
    print(f"  C core dense ns_ss    {dense:8.1f} ns/step   (float64, no saturation)")
    print(f"  numpy matrix products {npy:8.1f} ns/step")
    print(f"  ratio numpy / generated float64: {npy / res[False]:.0f}x; dense C / generated float64: "
          f"{dense / res[False]:.2f}x")
    worst = max(res.values())
    print(f"  target <= 100 ns median: {'met' if worst <= 100 else 'NOT met'} (worst {worst:.1f} ns)")


def bench_hinf(td: Path, steps: int, batches: int) -> None:
    """Print the step times of the paper's H-infinity design (Eq. 2-6), generated vs dense."""
    dx, dy = hinf_axis(paper.gxx(), axis="x"), hinf_axis(paper.gyy(), axis="y")
    hinf = Controller(fs_hz=40000.0, x=dx.controller_d, y=dy.controller_d)
    Ah, Bh, Ch, Dh = stacked_ss(hinf)
    hres = {}
    for single in (True, False):
        d = td / ("h32" if single else "h64")
        export_c(hinf, d, prefix="kh", single=single)
        hres[single] = build_harness(d, "kh").bench(steps, batches)
    hd = bench_dense_c(Ah, Bh, Ch, Dh, td, steps, batches)
    print(f"  paper H-inf design ({Ah.shape[0]} states): generated float32 {hres[True]:.1f} ns, "
          f"float64 {hres[False]:.1f} ns, dense ns_ss {hd:.1f} ns")


def bench_loop(td: Path, seconds: float) -> None:
    """Print the real-time loop's latencies, plain sleeping vs sleep + spin (part 2)."""
    loop = build_rt(td / "f32", "kb", CSRC)
    print(f"\nreal-time loop csrc/rt, float32 controller, simulated stage, 40 kHz, {seconds:g} s per mode")
    for label, extra in (("sleep (clock_nanosleep, absolute deadlines)", ()),
                         ("sleep + spin 30 us before each deadline", ("--spin-us", "30"))):
        run = loop.run(seconds, extra=extra)
        lat, comp = run.latency_ns, run.compute_ns
        sched = "SCHED_FIFO" if run.fifo else "SCHED_OTHER"
        print(f"  {label} [{sched}, memory {'locked' if run.locked else 'not locked'}]")
        print(f"    wake-up latency  p50 {lat['p50'] / 1e3:9.3f} us  p99 {lat['p99'] / 1e3:9.3f} us  "
              f"max {lat['max'] / 1e3:10.3f} us")
        print(f"    step in the loop p50 {comp['p50']:6d} ns  p99 {comp['p99']:6d} ns  max {comp['max']:8d} ns")
        print(f"    overruns {run.overruns} of {run.cycles} cycles, {run.missed} deadlines skipped")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="real-time loop duration per mode (default 10)")
    ap.add_argument("--quick", action="store_true", help="fewer steps and a 1 s loop (a smoke run)")
    args = ap.parse_args(argv)
    if args.quick:
        args.seconds = min(args.seconds, 1.0)
    if find_cc() is None:
        print("no C compiler: nothing to benchmark")
        return 0
    steps, batches = (20000, 11) if args.quick else (200000, 21)
    np_steps, np_batches = (2000, 5) if args.quick else (20000, 7)
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        bench_steps(td, steps, batches, np_steps, np_batches)
        bench_hinf(td, steps, batches)
        bench_loop(td, args.seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
