"""The stage's parametric uncertainty as a linear fractional transformation over the 2x2 plant.

For a box ``{parameter: (low, high)}`` (``nanoscan.robust.design.parse_box``) each parameter is
``centre + radius * delta`` with delta real in [-1, 1] (centre and radius of the box's interval).
Over the continuous chain of ``nanoscan.sim.loop.chain`` (x' = A x + B u_p, v = C x + D u_p before
the sensor delays; u_p the amplifier input):

- ``f1_scale``: the rows R of every first-mode oscillator's [A B] scale with f1 (the oscillator
  block and its input column are linear in the mode frequency, ``vary_stage``), a real scalar
  repeated once per row: x' = A_c x + B_c u_p + E w_f, z_f = r_f (A_R x + B_R u_p), w_f = delta_f z_f,
  with A_c, B_c the chain at f1 = centre;
- ``gain_x_scale``, ``gain_y_scale``: the plant's input gains (every modal gain and feed-through
  of that input column; the amplifier is diagonal, so the same as scaling its input):
  u_p = c_g u + w_g, z_g = r_g u, w_g = delta_g z_g.

The generalized plant P maps [w; u] to [z; v] (``UncertainPlant``); closing w = Delta z gives
F_u(P, Delta) = P_vu + P_vw Delta (I - P_zw Delta)^-1 P_zu, which equals ``vary_stage(stage,
**values).frf`` at the values delta stands for (the sensors' transport delays are applied to v as
the exact e^{-j w tau}; ``frf`` does that). Damping and delay terms are not in this LFT (damping
multiplies f1 on the first modes: a product of two parameters; a delay is not rational).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nanoscan.errors import ConfigError
from nanoscan.robust.vary import first_modes
from nanoscan.sim.loop import chain

#: the parameters the LFT covers, in channel order
LFT_PARAMETERS = ("f1_scale", "gain_x_scale", "gain_y_scale")


@dataclass(frozen=True)
class Block:
    """One real parameter of the LFT: its channels (slice of w, z), centre and radius."""

    name: str
    start: int
    size: int
    centre: float
    radius: float


@dataclass(frozen=True)
class UncertainPlant:
    """Generalized plant [z; v] = P [w; u] (continuous state space) with its block structure and sensor delays."""

    A: np.ndarray
    B: np.ndarray          # [Bw, Bu]
    C: np.ndarray          # [Cz; Cv]
    D: np.ndarray          # [[Dzw, Dzu], [Dvw, Dvu]]
    blocks: tuple
    delay_s: np.ndarray

    @property
    def nw(self) -> int:
        """Return the number of uncertainty channels."""
        return sum(b.size for b in self.blocks)

    def delta(self, values: dict) -> np.ndarray:
        """Return the channel-wise delta (length nw) of the parameter ``values`` (absent ones at their centre)."""
        d = np.zeros(self.nw)
        for b in self.blocks:
            v = float(values.get(b.name, b.centre))
            d[b.start:b.start + b.size] = (v - b.centre) / b.radius if b.radius else 0.0
        return d

    def response(self, freq_hz) -> np.ndarray:
        """Return P(j 2 pi f) (n, nw + 2, nw + 2), the sensor delays applied to the v rows."""
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        n = self.A.shape[0]
        out = np.empty((f.size, self.C.shape[0], self.B.shape[1]), complex)
        for i, fi in enumerate(f):
            s = 2j * np.pi * fi
            out[i] = self.C @ np.linalg.solve(s * np.eye(n) - self.A, self.B) + self.D
            out[i, self.nw:] *= np.exp(-s * self.delay_s)[:, None]
        return out

    def frf(self, freq_hz, values: dict) -> np.ndarray:
        """Return the 2x2 plant (n, 2, 2) at the parameter ``values``: F_u(P, Delta), Delta = diag(delta)."""
        P = self.response(freq_hz)
        k = self.nw
        dl = self.delta(values)
        Pzw, Pzu, Pvw, Pvu = P[:, :k, :k], P[:, :k, k:], P[:, k:, :k], P[:, k:, k:]
        X = np.linalg.solve(np.eye(k)[None] - Pzw * dl[None, None, :], Pzu)
        return Pvu + (Pvw * dl[None, None, :]) @ X


def _interval(box: dict, name: str) -> tuple:
    lo, hi = box.get(name, (1.0, 1.0))
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def uncertain_lft(stage, box: dict) -> UncertainPlant:
    """Return the :class:`UncertainPlant` of ``stage`` over ``box`` (``{parameter: (low, high)}``).

    Raises
    ------
    ConfigError
        A parameter the LFT does not cover (damping, delay), or f1 on a stage without modes.
    """
    bad = [n for n in box if n not in LFT_PARAMETERS]
    if bad:
        raise ConfigError(f"--robust {bad[0]}: not in the uncertain plant (LFT); allowed: {', '.join(LFT_PARAMETERS)}")
    ch = chain(stage)
    n = ch.A.shape[0]
    cf, rf = _interval(box, "f1_scale")
    rows = [r for name in first_modes(stage) for pair in ch.mode_states.get(name, []) for r in pair]
    if "f1_scale" in box and not rows:
        raise ConfigError(f"--robust f1: stage {stage.name} has no mode to scale")
    rows = rows if "f1_scale" in box else []
    nf = len(rows)
    E = np.zeros((n, nf))
    E[rows, np.arange(nf)] = 1.0
    Ac, Bc = ch.A.copy(), ch.B.copy()
    Ac[rows] *= cf
    Bc[rows] *= cf
    gains = [g for g in ("gain_x_scale", "gain_y_scale") if g in box]
    ng = len(gains)
    cg = np.diag([_interval(box, g)[0] for g in ("gain_x_scale", "gain_y_scale")])
    G = np.eye(2)[:, [("gain_x_scale", "gain_y_scale").index(g) for g in gains]]   # w_g enters u_p
    Rg = np.array([[_interval(box, g)[1] if j == ("gain_x_scale", "gain_y_scale").index(g) else 0.0
                    for j in range(2)] for g in gains]).reshape(ng, 2)
    Bw = np.hstack([E, Bc @ G])
    Bu = Bc @ cg
    Cz = np.vstack([rf * ch.A[rows], np.zeros((ng, n))])
    Dzw = np.zeros((nf + ng, nf + ng))
    Dzw[:nf, nf:] = rf * ch.B[rows] @ G
    Dzu = np.vstack([rf * ch.B[rows] @ cg, Rg])
    blocks, start = [], 0
    for name, size in (("f1_scale", nf), *((g, 1) for g in gains)):
        if size:
            c, r = _interval(box, name)
            blocks.append(Block(name, start, size, c, r))
            start += size
    return UncertainPlant(A=Ac, B=np.hstack([Bw, Bu]), C=np.vstack([Cz, ch.C]),
                          D=np.block([[Dzw, Dzu], [np.hstack([np.zeros((2, nf)), ch.D @ G]), ch.D @ cg]]), blocks=tuple(blocks), delay_s=ch.delay_s)
