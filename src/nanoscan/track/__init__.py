"""Tracking beyond feedback: model-inversion feedforward and iterative learning control for rasters.

``track_scan(stage, controller, model, feedforward="none" | "inversion" | "ilc", ...)`` runs a
scan with the chosen feedforward and returns a :class:`TrackResult` (the scan, the learning
record, the learned signal as an array); ``beyond_runs`` / ``beyond_table`` run every method at
several rates (the report's "Beyond the paper" table); ``nanoscan.track.plots`` draws the ILC
convergence and the XY rasters. ``docs/tracking.md`` explains the methods.
"""
from nanoscan.track.ilc import Convergence, convergence, harmonics
from nanoscan.track.inversion import Band, Feedforward, inversion_feedforward
from nanoscan.track.learned import LearnedSignal, load_learned, save_learned
from nanoscan.track.loop import Loop
from nanoscan.track.methods import BEYOND_RATES_HZ, TrackResult, beyond_runs, beyond_table, perturbed_stage, track_scan
from nanoscan.track.feedforward_scan import FEEDFORWARDS, ILCResult, Setup, learn, prepare

__all__ = [
    "BEYOND_RATES_HZ", "Band", "Convergence", "FEEDFORWARDS", "Feedforward", "ILCResult", "LearnedSignal",
    "Loop", "Setup", "TrackResult", "beyond_runs", "beyond_table", "convergence", "harmonics",
    "inversion_feedforward", "learn", "load_learned", "perturbed_stage", "prepare", "save_learned",
    "track_scan",
]
