"""H-infinity design of the paper's Sec. 5: weights, generalized plant, our own synthesis,
independent verification, reduction, discretization, baselines.

``hinf_axis`` designs one axis on its SISO design model; ``design_stage`` designs both axes
of a stage or identified model and returns a ``DesignResult`` with the ``Controller``.
"""
from nanoscan.design.axis import HinfDesign, hinf_axis
from nanoscan.design.hinfnorm import hinf_norm, sweep_norm
from nanoscan.design.stage_design import DesignResult, design_stage
from nanoscan.design.synth import hinfsyn, lft_lower
from nanoscan.design.verification import verify
from nanoscan.design.weights import Weights, paper_weights

__all__ = ["DesignResult", "HinfDesign", "Weights", "design_stage", "hinf_axis", "hinf_norm", "hinfsyn", "lft_lower", "paper_weights",
           "sweep_norm", "verify"]
