"""Sweeps: grid or random points over stage parameters, design settings, scan rates and seeds,
each a task on dask.distributed, results in one resumable Parquet table (``docs/sweeps.md``)."""
# Not in __all__, imported here only for callers that still import them from the package
# (undocumented helpers: import them from their modules): point_values.
from nanoscan.sweep.runner import SweepResult, run_sweep
from nanoscan.sweep.spec import Spec, load_spec, parse_spec, point_values
from nanoscan.sweep.store import read_table

__all__ = [
    "Spec", "SweepResult", "load_spec", "parse_spec", "read_table", "run_sweep",
]
