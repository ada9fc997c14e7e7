"""Speed of ``nanoscan sweep``: ``--serial`` against 2 workers, as a user runs it, side by side.

Three parts (all by default; ``--only modes|profile|scaling``):

1. **modes** -- the command ``nanoscan sweep examples/sweeps/montecarlo_yong2009.toml`` (1,000
   points, the paper design made by the sweep) run as a subprocess, ``--serial`` and
   ``--workers 2``, alternating, ``--repeats`` times each: the command's wall time (interpreter
   start to exit), the sweep's own time, the cluster's start-up (stated apart, also included),
   CPU seconds of the command and its workers per point, and a size below ``SERIAL_BELOW`` run
   with ``--workers 2`` to show it runs without a cluster. Target: 2 workers >= 1.7x in wall.
2. **profile** -- where a worker's time goes: CPU (user, system), minor page faults per point of
   the same points in this process and as one task on a 1-worker LocalCluster under dask's
   defaults, each setting of nanoscan's changed alone, and nanoscan's settings.
3. **scaling** -- the scheduler's cost per task (``batch_size`` 1 against 50 on 1 worker) and the
   sweep on LocalClusters of 1, 2 and 4 workers (4 on 2 cores shows the overhead, not a speed-up).

Wall-clock times depend on the machine being free: the load average is printed before and after,
and every figure is the median with its range over the repeats.

    PYTHONPATH=src .venv/bin/python benchmarks/bench_sweep.py [--points 1000] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "sweeps" / "montecarlo_yong2009.toml"


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_command(args: list, out: Path) -> dict:
    """Run ``nanoscan sweep EXAMPLE --out OUT ARGS --json --no-plots``; return wall, CPU and its JSON."""
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    c0, t0 = _children_cpu(), time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "nanoscan", "sweep", str(EXAMPLE), "--out", str(out), "--json",
                           "--no-plots", "--quiet", *args], capture_output=True, text=True, env=env)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    if proc.returncode != 0:
        raise RuntimeError(f"nanoscan sweep {' '.join(args)} failed: {proc.stderr.strip()}")
    return {"wall_s": wall, "cpu_s": cpu, **json.loads(proc.stdout)}


def _spread(values) -> str:
    v = sorted(values)
    return f"{statistics.median(v):6.2f} ({v[0]:.2f}-{v[-1]:.2f})"


def modes(n: int, repeats: int, tmp: Path) -> None:
    """Part 1: the command, --serial against --workers 2, alternating; then a small sweep."""
    runs = {"--serial": [], "--workers 2": []}
    for k in range(repeats):
        for name in (runs if k % 2 == 0 else reversed(list(runs))):
            runs[name].append(run_command([*name.split(), "--limit", str(n)], tmp / f"m{k}{name.strip('-')[:3]}"))
    print(f"\n1. nanoscan sweep {EXAMPLE.relative_to(ROOT)} --limit {n} (the sweep designs), "
          f"{repeats} runs each, alternating; median (min-max)")
    print(f"  {'mode':14s} {'command wall [s]':>22s} {'sweep [s]':>20s} {'start-up [s]':>20s} {'CPU ms/point':>22s}")
    for name, rs in runs.items():
        assert all(r["computed"] == n for r in rs)
        print(f"  {name:14s} {_spread([r['wall_s'] for r in rs]):>22s} {_spread([r['elapsed_s'] for r in rs]):>20s} "
              f"{_spread([r['startup_s'] for r in rs]):>20s} {_spread([r['cpu_s'] / n * 1e3 for r in rs]):>22s}")
    ratio = [s["wall_s"] / w["wall_s"] for s, w in zip(runs["--serial"], runs["--workers 2"])]
    sweep_ratio = [s["elapsed_s"] / w["elapsed_s"] for s, w in zip(runs["--serial"], runs["--workers 2"])]
    print(f"  2 workers vs --serial, pairwise: command wall {_spread(ratio)}x, sweep {_spread(sweep_ratio)}x "
          "(target >= 1.7x on 2 free cores, start-up included)")
    from nanoscan.sweep.runner import SERIAL_BELOW

    small = run_command(["--workers", "2", "--limit", str(SERIAL_BELOW - 1)], tmp / "small")
    print(f"  --workers 2 --limit {SERIAL_BELOW - 1} (< SERIAL_BELOW {SERIAL_BELOW}): mode {small['mode']}, "
          f"{small['workers']} worker, start-up {small['startup_s']:.2f} s, command wall {small['wall_s']:.2f} s")


def _usage() -> tuple:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime, r.ru_stime, r.ru_minflt


def _thread_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_THREAD)
    return r.ru_utime + r.ru_stime


def loop_usage(doc: dict, n: int) -> tuple:
    """(user s, system s, minor faults, CPU s of the process's other threads) of points 2..n+1 of
    ``doc`` run here (2 warm-up points first); in a worker the other threads are dask's."""
    from nanoscan.sweep.task import run_batch

    run_batch(doc, [0, 1])
    a, t = _usage(), _thread_cpu()
    run_batch(doc, list(range(2, n + 2)))
    d = [y - x for x, y in zip(a, _usage())]
    return (*d, d[0] + d[1] - (_thread_cpu() - t))


PROFILE_CASES = (
    ("dask defaults (spawn, profiler on, MALLOC_TRIM_THRESHOLD_=65536)", {}, False),
    ("  statistical profiler off, 1 s tick", "quiet", False),
    ("  memory monitor every 10 s (was 100 ms)", "memory", False),
    ("  without MALLOC_TRIM_THRESHOLD_", "env", False),
    ("  2 BLAS threads in the worker (dask's default: 1)", "blas2", False),
    ("nanoscan's LocalCluster (fork, quiet, env, malloc tuned)", "nanoscan", True),
)


def _case_config(which) -> dict:
    import dask

    from nanoscan.sweep import runner

    cfg = {"quiet": runner.QUIET_WORKERS, "nanoscan": runner.local_config(),
           "memory": {"distributed.worker.memory.monitor-interval": "10s"},
           "env": {"distributed.nanny.pre-spawn-environ": runner.WORKER_ENV},
           "blas2": {"distributed.nanny.pre-spawn-environ": {**dask.config.get("distributed.nanny.pre-spawn-environ"),
                                                              "OPENBLAS_NUM_THREADS": 2, "OMP_NUM_THREADS": 2}}}
    return cfg.get(which, {}) if which else {}


def profile(n: int, doc: dict) -> None:
    """Part 2: CPU and page faults per point, this process vs a task in 1 worker, setting by setting."""
    import dask
    from distributed import Client, LocalCluster

    from nanoscan.sweep import runner

    rows = [("this process (no malloc tuning)", loop_usage(doc, n))]
    for name, which, tuned in PROFILE_CASES:
        os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)     # a nanny writes its pre-spawn environment here too
        with dask.config.set(_case_config(which)):
            with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as c, \
                    Client(c) as client:
                if tuned:
                    client.register_plugin(runner.SweepWorkerPlugin())
                rows.append((name, client.submit(loop_usage, doc, n, pure=False).result()))
    runner.tune_malloc()
    rows.append(("this process, malloc tuned (the CLI)", loop_usage(doc, n)))
    base = sum(rows[0][1][:2])
    print(f"\n2. Where a worker's time goes: {n} points of the example (64-line 100 Hz scans), one BLAS thread")
    print(f"  {'where the points run':64s} {'user ms':>8s} {'sys ms':>7s} {'CPU vs here':>11s} {'faults':>7s} "
          f"{'dask threads ms':>15s}  (per point)")
    for name, (u, s, f, other) in rows:
        print(f"  {name:64s} {u / n * 1e3:8.2f} {s / n * 1e3:7.2f} {((u + s) / base - 1) * 100:+10.0f}% {f / n:7.0f} "
              f"{other / n * 1e3:15.2f}")


def _sweep_usage(client, spec, out: Path) -> tuple:
    """(wall s, CPU s of the workers, CPU s of this process: scheduler, client, part files) of ``run_sweep``."""
    from nanoscan.sweep import run_sweep

    def cpu():
        return sum(client.run(lambda: sum(_usage()[:2])).values()), sum(_usage()[:2])

    (w0, m0), t0 = cpu(), time.perf_counter()
    res = run_sweep(spec, out, client=client, progress=False)
    assert res.missing == 0
    w1, m1 = cpu()
    return time.perf_counter() - t0, w1 - w0, m1 - m0


def scaling(n: int, doc: dict, tmp: Path) -> None:
    """Part 3: the scheduler's cost per task, and 1, 2, 4 workers."""
    from nanoscan.sweep import parse_spec, runner

    def spec(batch):
        return parse_spec({**_raw(doc), "points": n, "batch_size": batch})

    print(f"\n3. Scaling: {n} points, LocalCluster (nanoscan's settings), wall and CPU (workers + scheduler)")
    per_task = {}
    for workers in (1, 2, 4):
        client, cluster = runner.connect(None, workers)
        try:
            client.run(loop_usage, doc, 2)                        # warm: imports, the design
            for batch in ((1, 50) if workers == 1 else (50,)):
                wall, wcpu, mcpu = _sweep_usage(client, spec(batch), tmp / f"s{workers}-{batch}")
                per_task[(workers, batch)] = (wall, wcpu, mcpu)
                print(f"  {workers} worker(s), batch {batch:2d} ({-(-n // batch):4d} tasks): wall {wall:6.2f} s, "
                      f"CPU workers {wcpu:6.2f} s ({wcpu / n * 1e3:5.2f} ms/point), scheduler+client {mcpu:5.2f} s")
        finally:
            client.close()
            cluster.close()
    import pickle

    task_bytes = len(pickle.dumps((doc, list(range(50)))))
    (t1, w1, m1), (t50, w50, m50) = per_task[(1, 1)], per_task[(1, 50)]
    dn = n - -(-n // 50)
    print(f"  cost of a task (batch 1 vs 50, 1 worker): worker {(w1 - w50) / dn * 1e3:.2f} ms CPU, scheduler+client "
          f"{(m1 - m50) / dn * 1e3:.2f} ms CPU, {(t1 - t50) / dn * 1e3:.2f} ms wall (a task's arguments: {task_bytes} "
          f"bytes pickled); a point {w50 / n * 1e3:.2f} ms CPU")


def _raw(doc: dict) -> dict:
    """The example's spec as written (its TOML), for parse_spec with changed points and batch size."""
    import tomllib

    with open(EXAMPLE, "rb") as f:
        return tomllib.load(f)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1000, help="points of part 1 (default 1000)")
    ap.add_argument("--profile-points", type=int, default=200, help="points per case of part 2")
    ap.add_argument("--scaling-points", type=int, default=400, help="points of part 3")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", choices=("modes", "profile", "scaling"))
    args = ap.parse_args()
    from nanoscan.sweep import load_spec

    doc = load_spec(EXAMPLE).doc
    print(f"load average before: {os.getloadavg()[0]:.2f} (cores: {os.cpu_count()})")
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as d:
        if args.only in (None, "modes"):
            modes(args.points, args.repeats, Path(d))
        if args.only in (None, "profile"):
            profile(args.profile_points, doc)
        if args.only in (None, "scaling"):
            scaling(args.scaling_points, doc, Path(d))
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
