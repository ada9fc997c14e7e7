"""H-infinity design of the paper's Sec. 5: weights, generalized plant, our own synthesis,
independent verification, reduction, discretization, baselines (docs/design.md).

``hinf_axis`` designs one axis on its SISO design model; ``design_stage`` designs both axes
of a stage or identified model and returns a ``DesignResult`` with the ``Controller``.
Figures: ``nanoscan.design.plots`` (matplotlib, imported there only).
"""
from nanoscan.design.axis import HinfDesign, WuRule, choose_wu, hinf_axis
from nanoscan.design.baselines import BaselineDesign, MimoDesign, hinf_mimo, notch_pi_axis, pi_axis
from nanoscan.design.discretize import discretize
from nanoscan.design.hinfnorm import hinf_norm, sweep_norm
from nanoscan.design.reduce import Reduction, balanced_truncation
from nanoscan.design.stage_design import DesignResult, design_stage
from nanoscan.design.synth import SynthesisResult, hinfsyn, lft_lower
from nanoscan.design.verification import LoopFigures, Verification, siso_loop, verify
from nanoscan.design.weights import Weights, auto_bandpass, paper_weights

__all__ = [
    "BaselineDesign", "DesignResult", "HinfDesign", "LoopFigures", "MimoDesign", "Reduction",
    "SynthesisResult", "Verification", "Weights", "WuRule", "auto_bandpass", "balanced_truncation",
    "choose_wu", "design_stage", "discretize", "hinf_axis", "hinf_mimo", "hinf_norm", "hinfsyn", "lft_lower",
    "notch_pi_axis", "paper_weights", "pi_axis", "siso_loop", "sweep_norm", "verify",
]
