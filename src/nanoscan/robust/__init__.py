"""Robustness of a controller on a stage: disk margins, stability boundaries, mu bound, Monte Carlo.

``robustness(stage, controller)`` returns a :class:`RobustReport` (``docs/robustness.md``);
``vary_stage`` makes the varied stages; ``report_section`` is the record ``reproduce`` adds.
"""
from nanoscan.robust.analysis import RobustReport, robustness
from nanoscan.robust.boundary import Interval, boundary, pair_boundary
from nanoscan.robust.margins import classical_margins, disk_margins
from nanoscan.robust.montecarlo import Distribution, MonteCarloResult, monte_carlo
from nanoscan.robust.mu import MuResult, mu_bound
from nanoscan.robust.report import report_section
from nanoscan.robust.vary import PARAMETERS, vary_stage

__all__ = [
    "Distribution", "Interval", "MonteCarloResult", "MuResult", "PARAMETERS", "RobustReport", "boundary",
    "classical_margins", "disk_margins", "monte_carlo", "mu_bound", "pair_boundary", "report_section",
    "robustness", "vary_stage",
]
