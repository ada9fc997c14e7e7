"""Shared set-up of the design tests: the notch variant's generalized plant on a family stage."""
from dataclasses import dataclass

from nanoscan.design import stage_design as sd
from nanoscan.design.auto import variant_weights
from nanoscan.design.axis import first_resonance_hz
from nanoscan.design.plant import axis_plant, default_eps
from nanoscan.stage.family import random_stage


@dataclass
class NotchCase:
    """One axis of a family stage with the notch variant's weights at a crossover of ``frac`` x f1."""

    su: object        # design_stage's set-up (design models, verification plants, fs, delay)
    G: object         # the axis's design model
    f1: float         # its first resonance [Hz]
    W: object         # the notch variant's Weights
    tau: float        # design delay [s]: computation delay + half a sample of hold
    gp: object        # the generalized plant (Pade of order 2)


def notch_case(seed: int, axis: str, frac: float, w_u: float) -> NotchCase:
    su = sd._setup(random_stage(seed), None, None, None, weights="auto")
    W0, _ = sd._weights(su, "auto", None, None)
    G = su.dms[axis]
    f1 = first_resonance_hz(G)
    W = variant_weights(frac * f1, W0[axis].w_bp, notch=True, w_u=w_u)
    tau = su.delay_samples / su.fs_hz + 0.5 / su.fs_hz
    gp = axis_plant(G, W, integrator="shift", eps_rad_s=default_eps(W), delay_s=tau, pade_order=2)
    return NotchCase(su=su, G=G, f1=f1, W=W, tau=tau, gp=gp)
