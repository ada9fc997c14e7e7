"""The stage's uncertainty as a linear fractional transformation over the 2x2 plant.

For a box ``{parameter: (low, high)}`` (``nanoscan.robust.design.parse_box``) each *parametric*
term is ``centre + radius * delta`` with delta real in [-1, 1] (centre and radius of the box's
interval). Over the continuous chain of ``nanoscan.sim.loop.chain`` (x' = A x + B u_p,
v = C x + D u_p before the sensor delays; u_p the amplifier input):

- ``f1_scale``: the rows R of every first-mode oscillator's [A B] scale with f1 (the oscillator
  block and its input column are linear in the mode frequency, ``vary_stage``), a real scalar
  repeated once per row: x' = A_c x + B_c u_p + E w_f, z_f = r_f (A_R x + B_R u_p), w_f = delta_f z_f,
  with A_c, B_c the chain at f1 = centre;
- ``gain_x_scale``, ``gain_y_scale``: the plant's input gains (every modal gain and feed-through
  of that input column; the amplifier is diagonal, so the same as scaling its input):
  u_p = c_g u + w_g, z_g = r_g u, w_g = delta_g z_g.

Two *complex* terms (each a complex scalar per axis, |delta| <= 1; ``Block.kind == "complex"``):

- ``unmodelled`` (``unmodelled=RHO`` in the box syntax, stored as ``(0, RHO)``): multiplicative
  input uncertainty u_eff = (1 + W_m(s) delta_m) u on each axis, with
  W_m(s) = RHO (s + 0.1 w_1) / (s + w_1), w_1 = 2 pi x the stage's lowest first-mode frequency:
  a relative error of RHO/10 at DC rising to RHO above the first resonance (RHO/sqrt(2)*1.005 at it);
  RHO in (0, 1] (:data:`UNMODELLED_MAX`).
- ``disk_margin_db`` (``disk=DB`` in ``design --method dk``'s box, stored as ``(0, DB)``): the
  multiloop symmetric disk at the plant input that a gain margin of DB stands for, exactly:
  u_eff = f u on each axis with f = (1 + alpha delta / 2) / (1 - alpha delta / 2), |delta| <= 1,
  alpha = 2 (g - 1) / (g + 1) for g = 10^(DB/20) (3 dB: alpha = 0.342; f covers gains g^-1 .. g and
  the phases up to 2 atan(alpha / 2)). As an LFT, u_eff = u + w_m, z_m = alpha (u + w_m / 2): a
  static complex block with a feed-through (Blight, Dailey & Gangsaas 1994; Seiler, Packard &
  Gahinet 2020, the disk margin's definition). DB in (0, :data:`DISK_MAX_DB`].
- ``extra_delay_samples`` (``delay=LO:HI``): the sensors' delay becomes tau_s + tau_c + tau' with
  tau_c the centre of the range (applied exactly, as e^{-j w tau}) and |tau'| <= tau_r the radius;
  e^{-s tau'} = 1 + W_d(s) delta_d on each sensor with W_d(s) = 2.2 tau_r s / (tau_r s + 1), which
  bounds |e^{-j w tau'} - 1| = 2 |sin(w tau' / 2)| <= min(w tau_r, 2) at every frequency
  (:func:`delay_weight_gap` measures the margin on a grid; the two sensors get independent deltas,
  a cover of the one shared delay: conservative).

The generalized plant P maps [w; u] to [z; v] (``UncertainPlant``); closing w = Delta z gives
F_u(P, Delta) = P_vu + P_vw Delta (I - P_zw Delta)^-1 P_zu, which equals ``vary_stage(stage,
**values).frf`` at the values delta stands for (the sensors' transport delays are applied to v as
the exact e^{-j w tau}; ``frf`` does that). Damping is not in this LFT (damping multiplies f1 on
the first modes: a product of two parameters).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nanoscan.errors import ConfigError
from nanoscan.robust.vary import first_modes
from nanoscan.sim.loop import chain

#: the parametric (real) terms the LFT covers, in channel order
LFT_PARAMETERS = ("f1_scale", "gain_x_scale", "gain_y_scale")
#: the complex terms, in channel order after the real ones
COMPLEX_TERMS = ("unmodelled", "disk_margin_db", "extra_delay_samples")
#: the largest relative high-frequency error of ``unmodelled=``
UNMODELLED_MAX = 1.0
#: the largest ``disk_margin_db`` (alpha = 1.6 at 20 dB; alpha -> 2 only at an infinite margin)
DISK_MAX_DB = 20.0
#: W_d(s) = DELAY_WEIGHT_GAIN tau_r s / (tau_r s + 1)
DELAY_WEIGHT_GAIN = 2.2


@dataclass(frozen=True)
class Block:
    """One block of the LFT: its channels (slice of w, z), centre and radius, real or complex."""

    name: str
    start: int
    size: int
    centre: float
    radius: float
    kind: str = "real"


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

    def delta(self, values: dict, complex_deltas: dict | None = None) -> np.ndarray:
        """Return the channel-wise delta (length nw) of the parameter ``values`` (absent ones at their centre).

        ``complex_deltas`` gives a complex block's delta by name (a number, or an array over the
        frequencies of ``frf``; absent: 0); the result is then (n_freq, nw) if any is an array.
        """
        cd = complex_deltas or {}
        parts = []
        for b in self.blocks:
            if b.kind == "complex":
                v = np.asarray(cd.get(b.name, 0.0), dtype=complex)
            else:
                x = float(values.get(b.name, b.centre))
                v = np.asarray((x - b.centre) / b.radius if b.radius else 0.0, dtype=complex)
            parts.append(np.repeat(v[..., None], b.size, axis=-1))
        n = max((p.shape[0] for p in parts if p.ndim == 2), default=None)
        if n is None:
            return np.concatenate(parts) if parts else np.zeros(0, complex)
        return np.concatenate([np.broadcast_to(p, (n, p.shape[-1])) for p in parts], axis=1)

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

    def frf(self, freq_hz, values: dict, complex_deltas: dict | None = None) -> np.ndarray:
        """Return the 2x2 plant (n, 2, 2) at the parameter ``values``: F_u(P, Delta), Delta = diag(delta)."""
        P = self.response(freq_hz)
        k = self.nw
        dl = self.delta(values, complex_deltas)
        dl = np.broadcast_to(dl, (P.shape[0], k))
        Pzw, Pzu, Pvw, Pvu = P[:, :k, :k], P[:, :k, k:], P[:, k:, :k], P[:, k:, k:]
        X = np.linalg.solve(np.eye(k)[None] - Pzw * dl[:, None, :], Pzu)
        return Pvu + (Pvw * dl[:, None, :]) @ X


@dataclass
class _Parts:
    """A generalized plant in blocks while it is assembled: x' = A x + Bw w + Bu u, z = .., v = .."""

    A: np.ndarray
    Bw: np.ndarray
    Bu: np.ndarray
    Cz: np.ndarray
    Dzw: np.ndarray
    Dzu: np.ndarray
    Cv: np.ndarray
    Dvw: np.ndarray
    Dvu: np.ndarray


def _interval(box: dict, name: str) -> tuple:
    lo, hi = box.get(name, (1.0, 1.0))
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def unmodelled_weight(stage, rho: float):
    """Return (num, den) of W_m(s) = rho (s + 0.1 w_1) / (s + w_1) (module docstring), w_1 in rad/s."""
    f1 = min((stage.modes_of(ax)[0].freq_hz for ax in ("x", "y") if stage.modes_of(ax)),
             default=0.1 * stage.fs_hz)
    w1 = 2 * math.pi * f1
    return np.array([rho, 0.1 * rho * w1]), np.array([1.0, w1])


def delay_weight(tau_r_s: float):
    """Return (num, den) of W_d(s) = 2.2 tau_r s / (tau_r s + 1)."""
    return np.array([DELAY_WEIGHT_GAIN * tau_r_s, 0.0]), np.array([tau_r_s, 1.0])


def delay_weight_gap(tau_r_s: float, freq_hz) -> float:
    """Return min over ``freq_hz`` of |W_d(jw)| - max_{|tau'| <= tau_r} |e^{-j w tau'} - 1| (>= 0: W_d covers)."""
    w = 2 * np.pi * np.asarray(freq_hz, dtype=float)
    num, den = delay_weight(tau_r_s)
    wd = np.abs(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))
    worst = 2 * np.sin(np.minimum(w * tau_r_s / 2, np.pi / 2))     # 2|sin(x/2)| peaks at |x| = pi
    return float(np.min(wd - worst))


def _check_unmodelled(box: dict) -> float:
    lo, rho = box["unmodelled"]
    if lo != 0.0 or not (0.0 < rho <= UNMODELLED_MAX):
        raise ConfigError(f"--robust unmodelled: the relative error must be in (0, {UNMODELLED_MAX:g}]; got {rho:g}")
    return rho


def _parametric(stage, box: dict) -> tuple:
    """Return (_Parts, blocks) of the real terms of ``box`` (module docstring)."""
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
    names = ("gain_x_scale", "gain_y_scale")
    gains = [g for g in names if g in box]
    ng = len(gains)
    cg = np.diag([_interval(box, g)[0] for g in names])
    G = np.eye(2)[:, [names.index(g) for g in gains]]   # w_g enters u_p
    Rg = np.array([[_interval(box, g)[1] if j == names.index(g) else 0.0
                    for j in range(2)] for g in gains]).reshape(ng, 2)
    Dzw = np.zeros((nf + ng, nf + ng))
    Dzw[:nf, nf:] = rf * ch.B[rows] @ G
    parts = _Parts(A=Ac, Bw=np.hstack([E, Bc @ G]), Bu=Bc @ cg, Cz=np.vstack([rf * ch.A[rows], np.zeros((ng, n))]),
                   Dzw=Dzw, Dzu=np.vstack([rf * ch.B[rows] @ cg, Rg]), Cv=ch.C,
                   Dvw=np.hstack([np.zeros((2, nf)), ch.D @ G]), Dvu=ch.D @ cg)
    blocks, start = [], 0
    for name, size in (("f1_scale", nf), *((g, 1) for g in gains)):
        if size:
            c, r = _interval(box, name)
            blocks.append(Block(name, start, size, c, r))
            start += size
    return parts, blocks


def _first_order(num, den):
    """Return (a, b, c, d) of the proper first-order (num[0] s + num[1]) / (den[0] s + den[1])."""
    a = -den[1] / den[0]
    d = num[0] / den[0]
    return a, 1.0, num[1] / den[0] - d * den[1] / den[0], d


def _add_unmodelled(p: _Parts, num, den) -> _Parts:
    """Return ``p`` with u_eff = u + w_m (two new w columns) and z_m = W_m u (two new states, z rows)."""
    a, b, c, d = _first_order(num, den)
    n, nw = p.A.shape[0], p.Bw.shape[1]
    A = np.block([[p.A, np.zeros((n, 2))], [np.zeros((2, n)), a * np.eye(2)]])
    Bw = np.vstack([np.hstack([p.Bw, p.Bu]), np.zeros((2, nw + 2))])
    Bu = np.vstack([p.Bu, b * np.eye(2)])
    Cz = np.block([[p.Cz, np.zeros((p.Cz.shape[0], 2))], [np.zeros((2, n)), c * np.eye(2)]])
    Dzw = np.block([[p.Dzw, p.Dzu], [np.zeros((2, nw + 2))]])
    Dzu = np.vstack([p.Dzu, d * np.eye(2)])
    Cv = np.hstack([p.Cv, np.zeros((2, 2))])
    return _Parts(A=A, Bw=Bw, Bu=Bu, Cz=Cz, Dzw=Dzw, Dzu=Dzu, Cv=Cv, Dvw=np.hstack([p.Dvw, p.Dvu]), Dvu=p.Dvu)


def disk_alpha(db: float) -> float:
    """Return alpha of the symmetric disk whose gain margin is ``db`` (module docstring)."""
    g = 10.0 ** (db / 20.0)
    return 2.0 * (g - 1.0) / (g + 1.0)


def _add_disk(p: _Parts, alpha: float) -> _Parts:
    """Return ``p`` with u_eff = u + w_m (two new w columns) and z_m = alpha (u + w_m / 2) (two z rows)."""
    n, nw = p.A.shape[0], p.Bw.shape[1]
    Cz = np.vstack([p.Cz, np.zeros((2, n))])
    Dzw = np.block([[p.Dzw, p.Dzu], [np.zeros((2, nw)), 0.5 * alpha * np.eye(2)]])
    Dzu = np.vstack([p.Dzu, alpha * np.eye(2)])
    return _Parts(A=p.A, Bw=np.hstack([p.Bw, p.Bu]), Bu=p.Bu, Cz=Cz, Dzw=Dzw, Dzu=Dzu, Cv=p.Cv,
                  Dvw=np.hstack([p.Dvw, p.Dvu]), Dvu=p.Dvu)


def _check_disk(box: dict) -> float:
    lo, db = box["disk_margin_db"]
    if lo != 0.0 or not (0.0 < db <= DISK_MAX_DB):
        raise ConfigError(f"--robust disk: the gain margin must be in (0, {DISK_MAX_DB:g}] dB; got {db:g}")
    return db


def _add_delay(p: _Parts, num, den) -> _Parts:
    """Return ``p`` with v_new = v + w_d (two new w columns) and z_d = W_d v (two new states, z rows)."""
    a, b, c, d = _first_order(num, den)
    n, nw = p.A.shape[0], p.Bw.shape[1]
    A = np.block([[p.A, np.zeros((n, 2))], [b * p.Cv, a * np.eye(2)]])
    Bw = np.vstack([np.hstack([p.Bw, np.zeros((n, 2))]), np.hstack([b * p.Dvw, np.zeros((2, 2))])])
    Bu = np.vstack([p.Bu, b * p.Dvu])
    Cz = np.block([[p.Cz, np.zeros((p.Cz.shape[0], 2))], [d * p.Cv, c * np.eye(2)]])
    Dzw = np.block([[p.Dzw, np.zeros((p.Dzw.shape[0], 2))], [d * p.Dvw, np.zeros((2, 2))]])
    Dzu = np.vstack([p.Dzu, d * p.Dvu])
    Cv = np.hstack([p.Cv, np.zeros((2, 2))])
    return _Parts(A=A, Bw=Bw, Bu=Bu, Cz=Cz, Dzw=Dzw, Dzu=Dzu, Cv=Cv, Dvw=np.hstack([p.Dvw, np.eye(2)]), Dvu=p.Dvu)


def uncertain_lft(stage, box: dict) -> UncertainPlant:
    """Return the :class:`UncertainPlant` of ``stage`` over ``box`` (``{parameter: (low, high)}``).

    Raises
    ------
    ConfigError
        A parameter the LFT does not cover (damping), f1 on a stage without modes, an
        ``unmodelled`` error outside (0, 1].
    """
    bad = [n for n in box if n not in LFT_PARAMETERS + COMPLEX_TERMS]
    if bad:
        raise ConfigError(f"--robust {bad[0]}: not in the uncertain plant (LFT); allowed: "
                          f"{', '.join(LFT_PARAMETERS + COMPLEX_TERMS)}")
    p, blocks = _parametric(stage, box)
    start = sum(b.size for b in blocks)
    if "unmodelled" in box:
        rho = _check_unmodelled(box)
        p = _add_unmodelled(p, *unmodelled_weight(stage, rho))
        blocks.append(Block("unmodelled", start, 2, 0.0, rho, "complex"))
        start += 2
    if "disk_margin_db" in box:
        db = _check_disk(box)
        p = _add_disk(p, disk_alpha(db))
        blocks.append(Block("disk_margin_db", start, 2, 0.0, db, "complex"))
        start += 2
    delay_s = np.asarray(chain(stage).delay_s, dtype=float)
    if "extra_delay_samples" in box:
        c, r = (x / stage.fs_hz for x in _interval(box, "extra_delay_samples"))
        delay_s = delay_s + c
        if r > 0:
            p = _add_delay(p, *delay_weight(r))
            blocks.append(Block("extra_delay_samples", start, 2, c * stage.fs_hz, r * stage.fs_hz, "complex"))
    return UncertainPlant(A=p.A, B=np.hstack([p.Bw, p.Bu]), C=np.vstack([p.Cz, p.Cv]),
                          D=np.block([[p.Dzw, p.Dzu], [p.Dvw, p.Dvu]]), blocks=tuple(blocks), delay_s=delay_s)
