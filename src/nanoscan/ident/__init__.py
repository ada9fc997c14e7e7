"""Identification: FRF data and file I/O, the FRF experiment, subspace fitting, reduction."""
from nanoscan.ident.frf_io import FRF, read_frf_csv, write_frf_csv
from nanoscan.ident.estimate import estimate_frf
from nanoscan.ident.experiment import frf_experiment
from nanoscan.ident.identify import IdentResult, fit_metrics, identify, reduce_to_design

__all__ = ["FRF", "read_frf_csv", "write_frf_csv", "IdentResult", "estimate_frf", "fit_metrics", "frf_experiment",
           "identify", "reduce_to_design"]
