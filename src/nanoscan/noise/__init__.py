"""Sensor noise and scan resolution (Sec. 7 of the paper): noise_analysis -> NoiseResult.

The figure lives in ``nanoscan.noise.plots`` (matplotlib imported there only).
"""
from nanoscan.noise.analysis import NoiseResult, h2_sigma, noise_analysis, noise_model, project

__all__ = ["NoiseResult", "h2_sigma", "noise_analysis", "noise_model", "project"]
