"""Identification: the FRF experiment and estimate, subspace fitting, refinement, reduction.

The FRF object and its CSV format live in :mod:`nanoscan.formats` (re-exported here, as the
docs show them); MATLAB files and logs are read by :mod:`nanoscan.ident.readers`.

The FRF experiment and estimate are imported lazily, on first use (PEP 562
``__getattr__``): every ``nanoscan.ident.<module>`` import runs this file first, and the
experiment brings the simulator, scipy.signal and python-control with matplotlib (about 1 s),
which ``nanoscan identify`` on a measured FRF does not need (issue 11 item 6).
"""
import importlib

from nanoscan.formats import FRF, read_frf_csv, write_frf_csv
from nanoscan.ident.identification import IdentResult, check_model, fit_metrics, identify, reduce_to_design
from nanoscan.ident.meta import result_meta
from nanoscan.ident.readers import read_frf, read_log

# Where each lazily imported public name lives; ``from nanoscan.ident import X`` works as before.
_WHERE = {
    "estimate_frf": "nanoscan.ident.estimate",
    "frf_experiment": "nanoscan.ident.experiment",
}

__all__ = ["FRF", "read_frf_csv", "write_frf_csv", "IdentResult", "check_model", "estimate_frf", "fit_metrics",
           "frf_experiment", "identify", "read_frf", "read_log", "reduce_to_design", "result_meta"]


def __getattr__(name):
    """Return the public name ``name`` from its module (imported on first use)."""
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'nanoscan.ident' has no attribute {name!r}")
    value = getattr(importlib.import_module(where), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
