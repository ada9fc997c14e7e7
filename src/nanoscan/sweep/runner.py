"""``run_sweep``: the points of a spec as tasks on dask.distributed, results streamed to a table.

By default a LocalCluster of this machine's cores (one single-threaded worker process each) is
started and stopped around the sweep; ``scheduler`` uses an existing cluster instead (it must be
reachable within ``connect_timeout_s``). Points are grouped into batches (one task each) so that a
task's overhead stays small against its points' work; a finished batch is written as one part file
at once (``nanoscan.sweep.store``), so an interrupted sweep loses at most the batches in flight and
a resumed one computes only the points missing. Task failures of the cluster (a worker killed
more often than dask retries) leave their points missing for the next run; a point's own failure
is a row with its error.
"""
from __future__ import annotations

import contextlib
import importlib.util
import logging
import math
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import dask
from distributed import Client, LocalCluster, as_completed

from nanoscan import progress as _progress
from nanoscan.errors import ConfigError
from nanoscan.sweep import store
from nanoscan.sweep.spec import Spec
from nanoscan.sweep.task import run_batch

#: Worker settings of the LocalCluster: the statistical profiler (a stack sample every 10 ms) and
#: the 20 ms event-loop tick cost CPU on every worker for nothing a sweep reads; switched off/slowed.
QUIET_WORKERS = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
                 "distributed.worker.profile.interval": "1s", "distributed.worker.profile.cycle": "10s"}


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
    n = workers if workers is not None else (os.cpu_count() or 1)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 1024:
        raise ConfigError(f"--workers must be an integer in [1, 1024]; got {workers!r}")
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")     # one thread per worker process: the workers are the parallelism
    # the dashboard (where bokeh is installed) on a free port: a fixed :8787 taken by another
    # cluster made dask warn "Port 8787 is already in use" into the sweep's output
    dashboard = ":0" if _has_bokeh() else None
    with dask.config.set(QUIET_WORKERS), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=dashboard,
                               silence_logs=logging.ERROR)
    return Client(cluster), cluster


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


def batches(points: list, n_workers: int, batch_size: int = 0) -> list:
    """Return ``points`` cut into batches: ``batch_size`` each, or by default about 8 per worker (1..50)."""
    if not points:
        return []
    size = batch_size or max(1, min(50, math.ceil(len(points) / (8 * max(1, n_workers)))))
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


def run_sweep(spec: Spec, out, *, scheduler: str | None = None, workers: int | None = None,
              limit: int | None = None, progress: bool = True, serial: bool = False,
              connect_timeout_s: float = 3.0, client=None) -> SweepResult:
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

    Returns
    -------
    SweepResult

    Raises
    ------
    ConfigError
        Bad ``limit``/``workers``, unreachable scheduler, or ``out`` holding another spec's sweep
        (nothing written then).
    """
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise ConfigError(f"--limit must be an integer >= 1; got {limit!r}")
    t0 = time.perf_counter()
    out = store.check_dir(out, spec)
    sch = store.schema(spec)
    todo, total, skipped = _pending(spec, out, limit)
    own = None
    if todo and not serial and client is None:
        client, cluster = connect(scheduler, workers, connect_timeout_s=connect_timeout_s)   # before any write
        own = (client, cluster)
    store.open_dir(out, spec)
    n_workers, dashboard = 1, None
    try:
        if todo and not serial:
            n_workers = max(1, len(client.scheduler_info().get("workers", {})))
            dashboard = dashboard_of(client)
        if progress and dashboard:
            _progress.say(f"dask dashboard: {dashboard}")
        with _progress.task("sweep", total=total, unit="points", start=skipped) if progress else _Counter() as bar:
            if todo and not serial:
                computed = _distributed(client, spec, out, todo, sch, bar, spec.doc.get("batch_size", 0))
            else:
                computed = _serial(spec, out, todo, sch, bar, spec.doc.get("batch_size", 0)) if todo else 0
    finally:
        _close(own)
    table = store.compact(out, sch)
    missing = total - len([p for p in table["point"].to_pylist() if p < total])
    return SweepResult(table, computed, skipped, missing, time.perf_counter() - t0, out, n_workers, dashboard)
