"""``nanoscan sweep SPEC.toml --out DIR [--scheduler ADDRESS] [--workers N] [--limit N]``.

Runs (or resumes) the sweep of SPEC into DIR: ``results.parquet`` (one row per point),
``summary.html`` and the summary plots. Bad input (an unknown parameter, a negative spread, an
unreachable scheduler, DIR holding another spec's sweep) fails in one line with exit 2 and leaves
DIR as it was. DIR follows the output rules of every command (``nanoscan.formats.check_outputs``),
checked before any cluster starts: a symbolic link, a folder that cannot be written, an empty
path, the file system root, the current folder (or a parent of it) and a DIR holding the spec, its
stage or its controller file are refused. DIR is resumed in place (never swapped as a whole).
"""
from __future__ import annotations

import argparse
import json
import math

from nanoscan.errors import ConfigError
from nanoscan.formats import check_outputs, jsonable
from nanoscan.sweep.runner import SERIAL_BELOW, run_sweep, tune_malloc
from nanoscan.sweep.spec import load_spec
from nanoscan.sweep.summary import write_summary


_HOW = {"serial": "in this process", "serial-small": "in this process, too few points for a cluster",
        "local": "LocalCluster", "scheduler": "on the scheduler's cluster", "client": "on the given client"}


def _check_cluster_args(args) -> None:
    """Refuse a worker count or a connection timeout out of range, before the spec is even read."""
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise ConfigError(f"--workers must be an integer in [1, 1024]; got {args.workers}")
    if not (math.isfinite(args.connect_timeout) and 0 < args.connect_timeout <= 3600):
        raise ConfigError(f"--connect-timeout must be a number of seconds in (0, 3600]; got {args.connect_timeout}")
    if args.serial and (args.workers is not None or args.scheduler is not None):
        raise ConfigError("--serial runs in this process: it takes no --workers or --scheduler")


def _run(args) -> int:
    _check_cluster_args(args)
    spec = load_spec(args.spec)
    inputs = [args.spec, spec.doc["stage"], spec.doc["controller"]]   # a preset name is no path: ignored
    check_outputs((), inputs=inputs, dirs={"--out": args.out})       # before any cluster starts
    tune_malloc()             # a scan's arrays reused from the heap: -17 % CPU a point (docs/sweeps.md)
    res = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers, limit=args.limit,
                    serial=args.serial, connect_timeout_s=args.connect_timeout, serial_below=args.serial_below)
    summ = write_summary(spec, res.table, res.out, plots=not args.no_plots)
    doc = {"spec": str(args.spec), "spec_hash": spec.hash, "out": str(res.out), "points": res.table.num_rows,
           "computed": res.computed, "skipped": res.skipped, "missing": res.missing, "workers": res.workers,
           "mode": res.mode, "startup_s": res.startup_s, "dashboard": res.dashboard, "elapsed_s": res.elapsed_s,
           "summary": summ}
    if args.json:
        print(json.dumps(jsonable(doc), indent=2))
    else:
        start = f", cluster start-up {res.startup_s:.1f} s" if res.mode == "local" else ""
        print(f"sweep {spec.doc['name'] or args.spec}: {res.table.num_rows} points in {res.out} "
              f"({res.computed} computed now, {res.skipped} already there; {res.elapsed_s:.1f} s{start}, "
              f"{res.workers} worker{'s' if res.workers != 1 else ''}, {_HOW[res.mode]})")
        y = summ.get("y_line_rms_nm") or {}
        if y:
            print(f"  Y line RMS median {y['median']:.2f} nm (p95 {y['p95']:.2f}); "
                  f"diverged {summ['fraction_diverged'] * 100:.1f} %, failed {summ['failed']}")
        print(f"  wrote {res.out / 'results.parquet'}, {res.out / 'summary.html'}")
    if res.missing:
        print(f"  {res.missing} points missing (tasks lost): run the same command again to resume")
        return 1
    return 0


def register(subparsers) -> None:
    """Add the ``sweep`` subcommand."""
    p = subparsers.add_parser("sweep", help="run a grid or Monte Carlo sweep on dask.distributed",
                              description="Run or resume the sweep of a spec (docs/sweeps.md): every point a "
                                          "scan (and design), on a LocalCluster or an existing dask scheduler.")
    p.add_argument("spec", metavar="SPEC.toml", help="sweep spec (format nanoscan.sweep/1)")
    p.add_argument("--out", required=True, metavar="DIR", help="results directory (resumed if it exists)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="existing dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes (default: cores)")
    p.add_argument("--limit", type=int, default=None, help="run only the first N points of the spec")
    p.add_argument("--serial", action="store_true", help="run in this process, without dask")
    p.add_argument("--serial-below", type=int, default=SERIAL_BELOW, metavar="N",
                   help=f"fewer points than N to compute run in this process, without starting a LocalCluster "
                        f"(default {SERIAL_BELOW}; 0: always start one)")
    p.add_argument("--connect-timeout", type=float, default=3.0, metavar="S",
                   help="seconds to reach --scheduler (default 3)")
    p.add_argument("--no-plots", action="store_true", help="do not draw the summary plots")
    p.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="no progress bar (points, points/s, ETA) and no dashboard address on stderr")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_run)
