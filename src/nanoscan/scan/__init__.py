"""Raster scans: trajectories, scan metrics, simulated scans and their figures.

``raster(...)`` builds the reference, ``run_scan(...)`` simulates it on a stage (open or
closed loop), ``scan_metrics(...)`` scores it over the central 90 % of X; the figures
live in ``nanoscan.scan.plots`` (matplotlib imported there only).
"""
from nanoscan.scan.metrics import ScanMetrics, scan_metrics
from nanoscan.scan.raster_scan import ScanResult, load_scan, run_scan, save_scan, simulate_raster
from nanoscan.scan.trajectory import Raster, raster

__all__ = [
    "Raster", "ScanMetrics", "ScanResult", "load_scan", "raster", "run_scan", "save_scan", "scan_metrics",
    "simulate_raster",
]
