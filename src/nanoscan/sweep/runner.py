"""``run_sweep``: the points of a spec as tasks on dask.distributed, results streamed to a table.

By default a LocalCluster of this machine's cores (one single-threaded worker process each) is
started and stopped around the sweep; ``scheduler`` uses an existing cluster instead (it must be
reachable within ``connect_timeout_s``). Fewer than ``SERIAL_BELOW`` points run in this process
without a cluster (its start-up would cost more than it saves). On Linux the LocalCluster's
workers are forked from this process after it has computed the first point, so they start with
nanoscan imported and the design made (``docs/sweeps.md``, "Speed"); every worker process runs
with one BLAS thread and glibc's malloc thresholds raised (``setup_process``). Points are grouped into batches (one task each) so that a
task's overhead stays small against its points' work; a finished batch is written as one part file
at once (``nanoscan.sweep.store``), so an interrupted sweep loses at most the batches in flight and
a resumed one computes only the points missing. Task failures of the cluster (a worker killed
more often than dask retries) leave their points missing for the next run; a point's own failure
is a row with its error.
"""
from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import logging
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import dask
from distributed import Client, LocalCluster, WorkerPlugin, as_completed

from nanoscan import progress as _progress
from nanoscan.errors import ConfigError
from nanoscan.sweep import store
from nanoscan.sweep.spec import Spec
from nanoscan.sweep.task import run_batch

#: Worker settings of the LocalCluster: the statistical profiler (a stack sample every 10 ms) and
#: the 20 ms event-loop tick cost CPU on every worker for nothing a sweep reads; switched off/slowed.
QUIET_WORKERS = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
                 "distributed.worker.profile.interval": "1s", "distributed.worker.profile.cycle": "10s"}
#: Environment of a spawned worker: dask's default also sets MALLOC_TRIM_THRESHOLD_=65536, which fixes
#: glibc's mmap threshold at 128 KiB, so every scan array came from fresh zeroed pages (3.7x the page
#: faults, +50 % CPU per point: docs/sweeps.md, "Where a worker's time went"). One BLAS thread each.
WORKER_ENV = {"OMP_NUM_THREADS": 1, "MKL_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1}
#: How LocalCluster workers start: forked from this process on Linux (0.4 s for 2 workers, nanoscan
#: already imported and the first point's design made), spawned elsewhere (2-3 s, then each imports
#: nanoscan: ~1.2 s CPU, and designs again).
START_METHOD = "fork" if sys.platform.startswith("linux") else "spawn"
#: A sweep of fewer points than this (to compute) runs in this process instead of starting a
#: LocalCluster: starting and stopping 2 forked workers costs ~0.6 s, 2 workers save ~5 ms a point.
SERIAL_BELOW = 200
#: glibc malloc thresholds (bytes) of a sweep process: glibc's own dynamic ceilings (32 MiB mmap,
#: 2x that trim), set at once, so a scan's arrays are reused from the heap: -17 % CPU per point.
MMAP_THRESHOLD, TRIM_THRESHOLD = 32 << 20, 64 << 20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3      # mallopt parameter numbers (glibc malloc.h)


def tune_malloc() -> bool:
    """Set glibc's malloc thresholds of this process (``MMAP_THRESHOLD``, ``TRIM_THRESHOLD``).

    Returns True if set; False where the C library has no ``mallopt`` (not glibc) or refused.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))


def _one_blas_thread():
    """Limit this process's BLAS/OpenMP pools to one thread (threadpoolctl); None if it is missing."""
    try:
        from threadpoolctl import threadpool_limits    # optional (not every install has it): imported here
    except ImportError:
        return None
    return threadpool_limits(limits=1)


def setup_process() -> dict:
    """Prepare this process for sweep points: one BLAS thread, malloc tuned; return what was done."""
    return {"malloc_tuned": tune_malloc(), "blas_limited": _one_blas_thread() is not None}


class SweepWorkerPlugin(WorkerPlugin):
    """Runs :func:`setup_process` in every worker of the LocalCluster, also in ones started later."""

    name = "nanoscan-sweep"

    def setup(self, worker):
        setup_process()


def dask_setup(worker):
    """``dask worker ADDRESS --preload nanoscan.sweep.runner``: :func:`setup_process` in that worker."""
    setup_process()


@dataclass(frozen=True)
class SweepResult:
    """What a sweep run did: the whole table so far, and this run's counts."""

    table: object          # pyarrow.Table, one row per finished point
    computed: int          # points computed by this run
    skipped: int           # points already in DIR
    missing: int           # points still missing (task failures): run again to resume
    elapsed_s: float
    out: Path
    workers: int
    dashboard: str | None = None   # the dask dashboard's address while the sweep ran (None: none)
    mode: str = "serial"           # "serial", "serial-small" (below serial_below), "local", "scheduler", "client"
    startup_s: float = 0.0         # start of the LocalCluster until its workers were ready (0: none)


def _check_address(address: str) -> str:
    a = address.strip()
    host_port = a.split("://", 1)[-1]
    if not a or ":" not in host_port or not host_port.rsplit(":", 1)[1].isdigit():
        raise ConfigError(f"--scheduler: must be HOST:PORT or tcp://HOST:PORT; got {address!r}")
    return a if "://" in a else "tcp://" + a


def connect(scheduler: str | None, workers: int | None, *, connect_timeout_s: float = 3.0):
    """Return (client, cluster or None): a client of ``scheduler`` or of a new LocalCluster.

    Raises
    ------
    ConfigError
        A malformed or unreachable scheduler address (within ``connect_timeout_s``), bad ``workers``.
    """
    if scheduler:
        addr = _check_address(scheduler)
        try:
            return Client(addr, timeout=f"{connect_timeout_s}s"), None
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler: cannot reach {scheduler} within {connect_timeout_s:g} s "
                              f"({type(exc).__name__})") from None
        except Exception as exc:  # noqa: BLE001 -- something answered that is not a dask scheduler
            raise ConfigError(f"--scheduler: {scheduler} is not a dask scheduler ({type(exc).__name__})") from None
    n = worker_count(workers)
    # the dashboard (where bokeh is installed) on a free port: a fixed :8787 taken by another
    # cluster made dask warn "Port 8787 is already in use" into the sweep's output
    dashboard = ":0" if _has_bokeh() else None
    for stream in (sys.stdout, sys.stderr):    # a forked worker would write this process's buffers again
        stream.flush()
    with dask.config.set(local_config()), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=dashboard,
                               silence_logs=logging.ERROR)
        client = Client(cluster)
        client.register_plugin(SweepWorkerPlugin())
    return client, cluster


def local_config() -> dict:
    """Return the dask settings of the LocalCluster a sweep starts (quiet workers, env, start method)."""
    return {**QUIET_WORKERS, "distributed.nanny.pre-spawn-environ": dict(WORKER_ENV),
            "distributed.worker.multiprocessing-method": START_METHOD}


def worker_count(workers) -> int:
    """Return the LocalCluster's worker count: ``workers``, or this machine's cores if None.

    Raises
    ------
    ConfigError
        ``workers`` not an integer in [1, 1024].
    """
    n = workers if workers is not None else (os.cpu_count() or 1)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 1024:
        raise ConfigError(f"--workers must be an integer in [1, 1024]; got {workers!r}")
    return n


def _has_bokeh() -> bool:
    """True if bokeh (dask's dashboard) is installed; finding it does not import it."""
    return importlib.util.find_spec("bokeh") is not None


def dashboard_of(client) -> str | None:
    """Return the dashboard address of ``client``'s scheduler (None: it runs none)."""
    try:
        services = client.scheduler_info().get("services", {})
    except Exception:  # noqa: BLE001 -- a scheduler that cannot say: no address to give
        return None
    return client.dashboard_link if "dashboard" in services else None


#: Points per task at most, by default: 50, or ``BATCH_PER_WORKER`` x the workers where more. The
#: scheduler and the client (part files) spend ~4 ms a task in the command's process, a point ~8 ms
#: in a worker: W workers keep that process below 5 % busy with batches of 20 x 4 / 8 x W ~ 11 W
#: points (docs/sweeps.md, "Scaling past one machine").
BATCH_CAP, BATCH_PER_WORKER = 50, 11


def batches(points: list, n_workers: int, batch_size: int = 0) -> list:
    """Return ``points`` cut into batches: ``batch_size`` each, or by default about 8 per worker
    (1..max(``BATCH_CAP``, ``BATCH_PER_WORKER`` x workers) points)."""
    if not points:
        return []
    w = max(1, n_workers)
    size = batch_size or max(1, min(max(BATCH_CAP, BATCH_PER_WORKER * w), math.ceil(len(points) / (8 * w))))
    return [points[i:i + size] for i in range(0, len(points), size)]


def _pending(spec: Spec, out: Path, limit: int | None) -> tuple:
    total = spec.n_points() if limit is None else min(limit, spec.n_points())
    done = store.done_points(out)
    return [i for i in range(total) if i not in done], total, len([i for i in done if i < total])


def _serial(spec: Spec, out: Path, todo: list, sch, bar, batch_size: int) -> int:
    n = 0
    for b in batches(todo, 1, batch_size):
        store.write_part(out, run_batch(spec.doc, b), sch)
        bar.advance(len(b))
        n += len(b)
    return n


def _distributed(client, spec: Spec, out: Path, todo: list, sch, bar, batch_size: int) -> int:
    """Run the batches of ``todo`` on ``client``; write each as it finishes; return points computed."""
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    doc = spec.doc
    futures = [client.submit(run_batch, doc, b, key=f"nanoscan-sweep-{spec.hash}-{b[0]}-{len(b)}", pure=False,
                             retries=3) for b in batches(todo, n_workers, batch_size)]
    n = 0
    try:
        for fut in as_completed(futures):
            try:
                rows = fut.result()
            except Exception as exc:  # noqa: BLE001 -- a lost task leaves its points for the next run
                logging.getLogger("nanoscan.sweep").warning("task %s failed: %s", fut.key, exc)
                continue
            store.write_part(out, rows, sch)
            bar.advance(len(rows))
            n += len(rows)
    finally:
        client.cancel([f for f in futures if not f.done()])
    return n


class _Counter(contextlib.nullcontext):
    """A task that shows nothing (``progress=False``)."""

    def __enter__(self):
        return self

    def advance(self, n: int = 1) -> None:
        pass


def _close(own) -> None:
    """Close a (client, cluster) pair this module started (None: nothing to close)."""
    if own is not None:
        own[0].close()
        if own[1] is not None:
            own[1].close()


def _mode(todo: list, serial: bool, scheduler, client, serial_below: int) -> str:
    """Return how the points ``todo`` run: serial, serial-small, client, scheduler or local."""
    if not todo or serial:
        return "serial"
    if client is not None:
        return "client"
    if scheduler:
        return "scheduler"
    return "serial-small" if len(todo) < serial_below else "local"


def _say_small(n: int, serial_below: int) -> None:
    _progress.say(f"{n} points to compute, fewer than {serial_below}: run in this process, no cluster started "
                  "(its start-up costs more than it saves; --serial-below 0 starts one)")


def _on_local(spec: Spec, out: Path, todo: list, sch, bar, workers, batch_size: int, progress: bool) -> tuple:
    """Run ``todo`` on a LocalCluster started here; return (computed, workers, dashboard, start-up s).

    With forked workers the first point runs here first, so that every worker starts with its
    stage, controller and design in the caches it inherits.
    """
    n = 0
    if START_METHOD == "fork":
        n = _serial(spec, out, todo[:1], sch, bar, 1)
    t0 = time.perf_counter()
    client, cluster = connect(None, workers)
    startup_s = time.perf_counter() - t0
    try:
        dashboard = dashboard_of(client)
        if progress and dashboard:
            _progress.say(f"dask dashboard: {dashboard}")
        n += _distributed(client, spec, out, todo[n:], sch, bar, batch_size)
        count = max(1, len(client.scheduler_info().get("workers", {})))
    finally:
        _close((client, cluster))
    return n, count, dashboard, startup_s


def run_sweep(spec: Spec, out, *, scheduler: str | None = None, workers: int | None = None,
              limit: int | None = None, progress: bool = True, serial: bool = False,
              connect_timeout_s: float = 3.0, client=None, serial_below: int = SERIAL_BELOW) -> SweepResult:
    """Run (or resume) the sweep ``spec`` into the directory ``out``; return a :class:`SweepResult`.

    Parameters
    ----------
    spec : Spec
    out : path
        Results directory (created; an existing one must hold the same spec).
    scheduler : str, optional
        Address of an existing dask scheduler (``tcp://host:8786``); default a LocalCluster.
    workers : int, optional
        Worker processes of the LocalCluster (default: this machine's cores).
    limit : int, optional
        Run only the first ``limit`` points of the spec.
    progress : bool
        Report the points to ``nanoscan.progress`` (a bar with points/s and ETA on stderr, where
        the CLI shows progress) and the dask dashboard's address.
    serial : bool
        Run the points in this process, one after the other (no dask).
    client : distributed.Client, optional
        Use this client (tests); ``scheduler`` and ``workers`` are then ignored.
    serial_below : int
        With neither ``scheduler`` nor ``client``, fewer points than this to compute run in this
        process without starting a LocalCluster (``mode`` "serial-small"; 0: always a cluster).

    Returns
    -------
    SweepResult

    Raises
    ------
    ConfigError
        Bad ``limit``/``workers``/``serial_below``, unreachable scheduler, or ``out`` holding another
        spec's sweep (nothing written then).
    """
    for name, v, lo in (("--limit", limit, 1), ("--serial-below", serial_below, 0)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < lo):
            raise ConfigError(f"{name} must be an integer >= {lo}; got {v!r}")
    t0 = time.perf_counter()
    out = store.check_dir(out, spec)
    sch = store.schema(spec)
    todo, total, skipped = _pending(spec, out, limit)
    mode = _mode(todo, serial, scheduler, client, serial_below)
    own = None
    if mode == "local":
        worker_count(workers)                           # a bad count is refused before any write
    elif mode == "scheduler":
        client, _ = connect(scheduler, workers, connect_timeout_s=connect_timeout_s)   # before any write
        own = (client, None)
    store.open_dir(out, spec)
    n_workers, dashboard, startup_s, batch = 1, None, 0.0, spec.doc.get("batch_size", 0)
    try:
        if mode in ("client", "scheduler"):
            n_workers, dashboard = max(1, len(client.scheduler_info().get("workers", {}))), dashboard_of(client)
        if progress and dashboard:
            _progress.say(f"dask dashboard: {dashboard}")
        if progress and mode == "serial-small":
            _say_small(len(todo), serial_below)
        with _progress.task("sweep", total=total, unit="points", start=skipped) if progress else _Counter() as bar:
            if mode == "local":
                computed, n_workers, dashboard, startup_s = _on_local(spec, out, todo, sch, bar, workers, batch,
                                                                      progress)
            elif mode in ("client", "scheduler"):
                computed = _distributed(client, spec, out, todo, sch, bar, batch)
            else:
                computed = _serial(spec, out, todo, sch, bar, batch)
    finally:
        _close(own)
    table = store.compact(out, sch)
    missing = total - len([p for p in table["point"].to_pylist() if p < total])
    return SweepResult(table, computed, skipped, missing, time.perf_counter() - t0, out, n_workers, dashboard,
                       mode, startup_s)
