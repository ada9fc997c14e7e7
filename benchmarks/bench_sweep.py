"""Speed of nanoscan sweeps on dask.distributed, side by side with a plain serial loop.

A Monte Carlo of 64-line 100 Hz scans on yong2009 with the paper design (f1 and both input
gains +-10 % uniform, ``examples/sweeps/montecarlo_yong2009.toml`` with the designed controller in
a file). Prints, for N points (default 1000, ``--points``):
  1. the plain serial loop (``nanoscan.robust.montecarlo.scan_point`` per point, nothing else):
     points/s;
  2. ``run_sweep`` in-process (``serial=True``: parts, Parquet, resume bookkeeping);
  3. ``run_sweep`` on a LocalCluster of 1 and of 2 worker processes (cluster started before the
     timing; its start-up time printed apart): points/s, the 2-vs-1 scaling (target >= 1.7x on 2
     free cores) and the per-task overhead against the serial loop (target <= 10 %).
Wall-clock times: the machine may be shared; ``os.getloadavg`` is printed before and after, so a
reading taken under load says so.

    PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_sweep.py [--points 200]
"""
from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from nanoscan import controller as controller_file  # noqa: E402
from nanoscan.design import design_stage  # noqa: E402
from nanoscan.robust.montecarlo import scan_point  # noqa: E402
from nanoscan.sim.loop import controller_ss  # noqa: E402
from nanoscan.stage import load  # noqa: E402
from nanoscan.sweep import parse_spec, point_values, run_sweep  # noqa: E402
from nanoscan.sweep.runner import connect  # noqa: E402


def spec_for(ctrl_path: Path, n: int):
    """The Monte Carlo spec of the example, with the controller from a file."""
    law = {"nominal": 1.0, "spread": 0.1, "law": "uniform"}
    return parse_spec({"format": "nanoscan.sweep/1", "name": "bench", "stage": "yong2009",
                       "controller": str(ctrl_path), "mode": "random", "points": n, "seed": 1,
                       "scan": {"rate_hz": 100.0, "lines": 64, "range_m": 10e-6, "seed": 0},
                       "parameters": {"f1_scale": law, "gain_x_scale": law, "gain_y_scale": law}})


def _cpu_s() -> float:
    """CPU seconds of this process (all threads: the LocalCluster's scheduler runs here)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def serial_loop(spec, stage, ctrl) -> tuple:
    """(wall s, CPU s) of the plain loop over the spec's points."""
    K = controller_ss(ctrl)
    t0, c0 = time.perf_counter(), _cpu_s()
    for i in range(spec.n_points()):
        scan_point(stage, ctrl, point_values(spec, i), rate_hz=100.0, lines=64, range_m=10e-6, seed=0, ctrl=K)
    return time.perf_counter() - t0, _cpu_s() - c0


def _loop_in_worker(ctrl_path: str, n: int) -> tuple:
    """The plain loop run inside a worker process (same process kind as the tasks)."""
    spec = spec_for(Path(ctrl_path), n)
    return serial_loop(spec, load("yong2009"), controller_file.load(ctrl_path))


def on_cluster(spec, workers: int, tmp: Path, repeats: int = 2) -> dict:
    """Time the sweep on a LocalCluster of ``workers`` processes, and the plain loop in one worker.

    Returns best-of-``repeats`` figures: start-up s, sweep wall s, sweep CPU s (workers + this
    process, which runs the scheduler), and the loop's wall and CPU s inside a worker (1 worker only).
    """
    t0 = time.perf_counter()
    client, cluster = connect(None, workers)          # the LocalCluster the command starts
    client.wait_for_workers(workers)
    ctrl_path = spec.doc["controller"]
    # warm each worker (imports, the controller file): a sweep of its own, not timed
    run_sweep(spec_for(Path(ctrl_path), 2 * workers), tmp / f"warm{workers}", client=client, progress=False)
    out = {"startup_s": time.perf_counter() - t0, "wall_s": float("inf"), "cpu_s": float("inf"),
           "loop_wall_s": float("inf"), "loop_cpu_s": float("inf")}
    for k in range(repeats):
        if workers == 1:
            (lw, lc), = client.run(_loop_in_worker, ctrl_path, spec.n_points()).values()
            out["loop_wall_s"], out["loop_cpu_s"] = min(out["loop_wall_s"], lw), min(out["loop_cpu_s"], lc)
        w0, c0 = sum(client.run(_cpu_s).values()), _cpu_s()
        t1 = time.perf_counter()
        res = run_sweep(spec, tmp / f"w{workers}-{k}", client=client, progress=False)
        wall = time.perf_counter() - t1
        cpu = sum(client.run(_cpu_s).values()) - w0 + _cpu_s() - c0
        assert res.table.num_rows == spec.n_points() and res.missing == 0
        out["wall_s"], out["cpu_s"] = min(out["wall_s"], wall), min(out["cpu_s"], cpu)
    client.close()
    cluster.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1000)
    args = ap.parse_args()
    n = args.points
    stage = load("yong2009")
    ctrl = design_stage(stage, weights="paper").controller
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as d:
        tmp = Path(d)
        controller_file.save(ctrl, tmp / "controller.json")
        spec = spec_for(tmp / "controller.json", n)
        print(f"load average before: {os.getloadavg()[0]:.2f} (cores: {os.cpu_count()})")
        t_loop, c_loop = serial_loop(spec, stage, ctrl)
        t0, c0 = time.perf_counter(), _cpu_s()
        run_sweep(spec, tmp / "serial", serial=True, progress=False)
        t_inproc, c_inproc = time.perf_counter() - t0, _cpu_s() - c0
        one = on_cluster(spec, 1, tmp)
        two = on_cluster(spec, 2, tmp)
        print(f"load average after: {os.getloadavg()[0]:.2f}")
    print(f"{n} points, 64-line 100 Hz scans on yong2009, paper design (best of 2 for the cluster rows)")
    print(f"  {'method':38s} {'wall [s]':>9s} {'points/s':>9s} {'CPU [s]':>8s}")
    rows = (("plain serial loop (this process)", t_loop, c_loop),
            ("run_sweep serial=True (this process)", t_inproc, c_inproc),
            ("plain serial loop inside a worker", one["loop_wall_s"], one["loop_cpu_s"]),
            ("LocalCluster, 1 worker", one["wall_s"], one["cpu_s"]),
            ("LocalCluster, 2 workers", two["wall_s"], two["cpu_s"]))
    for name, t, c in rows:
        print(f"  {name:38s} {t:9.2f} {n / t:9.1f} {c:8.2f}")
    print(f"  cluster start-up + warm-up: 1 worker {one['startup_s']:.1f} s, 2 workers {two['startup_s']:.1f} s "
          "(not in the times above)")
    print(f"  scaling 2 vs 1 worker: {one['wall_s'] / two['wall_s']:.2f}x (target >= 1.7x on 2 free cores; "
          f"load average {os.getloadavg()[0]:.1f})")
    n_tasks = -(-n // max(1, min(50, -(-n // 8))))
    over_cpu = one["cpu_s"] / one["loop_cpu_s"] - 1
    print(f"  overhead of the sweep on 1 worker vs the same loop in a worker: CPU {over_cpu * 100:+.1f} %, wall "
          f"{(one['wall_s'] / one['loop_wall_s'] - 1) * 100:+.1f} % (target <= 10 %); "
          f"{(one['cpu_s'] - one['loop_cpu_s']) / n_tasks * 1e3:.1f} ms CPU per task of ~{-(-n // n_tasks)} points")
    print(f"  run_sweep serial=True vs the loop in this process: CPU {(c_inproc / c_loop - 1) * 100:+.1f} %")

if __name__ == "__main__":
    main()
