"""Identification: the FRF experiment and estimate, subspace fitting, refinement, reduction.

The FRF object and its CSV format live in :mod:`nanoscan.formats` (re-exported here, as the
docs show them); MATLAB files and logs are read by :mod:`nanoscan.ident.readers`.
"""
from nanoscan.formats import FRF, read_frf_csv, write_frf_csv
from nanoscan.ident.estimate import estimate_frf
from nanoscan.ident.experiment import frf_experiment
from nanoscan.ident.identify import IdentResult, check_model, fit_metrics, identify, reduce_to_design
from nanoscan.ident.meta import result_meta
from nanoscan.ident.readers import read_frf, read_log

__all__ = ["FRF", "read_frf_csv", "write_frf_csv", "IdentResult", "check_model", "estimate_frf", "fit_metrics",
           "frf_experiment", "identify", "read_frf", "read_log", "reduce_to_design", "result_meta"]
