"""Sweeps: grid or random points over stage parameters, design settings, scan rates and seeds,
each a task on dask.distributed, results in one resumable Parquet table (``docs/sweeps.md``)."""
from nanoscan.sweep.runner import SweepResult, run_sweep
from nanoscan.sweep.spec import Spec, load_spec, parse_spec, point_values
from nanoscan.sweep.store import read_table
from nanoscan.sweep.task import run_point

__all__ = ["Spec", "SweepResult", "load_spec", "parse_spec", "point_values", "read_table", "run_point", "run_sweep"]
