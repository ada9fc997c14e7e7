"""``robustness(stage, controller)``: disk margins, stability boundaries and the mu bound, as one record."""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

from nanoscan import progress
from nanoscan.errors import ConfigError
from nanoscan.formats import jsonable
from nanoscan.robust.boundary import Interval, boundary, pair_boundary
from nanoscan.robust.margins import classical_margins, disk_margins
from nanoscan.robust.mu import MuResult, mu_bound
from nanoscan.sim.loop import controller_ss
from nanoscan.robust.vary import PARAMETERS


@dataclass(frozen=True)
class RobustReport:
    """Robustness of one controller on one stage (see ``docs/robustness.md``)."""

    stage_name: str
    disk: dict                    # {"input"|"output": {"multiloop": DiskMargin, "loop_at_a_time": {...}}}
    classical: dict               # loop-at-a-time gain/phase margins per axis
    boundary: dict                # {name: Interval}
    pairs: dict                   # {"p,q": [ray points]}
    mu: MuResult | None
    timing_s: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Return the JSON record (keys ``disk_margin``, ``boundary``, ``mu``, ...)."""
        disk = {}
        for side, d in self.disk.items():
            disk[side] = dict(d["multiloop"].to_dict(),
                              loop_at_a_time={ax: m.to_dict() for ax, m in d["loop_at_a_time"].items()})
        bnd = {k: {"low": iv.low, "high": iv.high, "low_limited": iv.low_limited, "high_limited": iv.high_limited,
                   "evaluations": iv.evaluations, "text": iv.text()} for k, iv in self.boundary.items()}
        pairs = {k: {"points": v, "worst_t": min(p["t"] for p in v)} for k, v in self.pairs.items()}
        return jsonable({"stage": self.stage_name, "disk_margin": disk, "classical_margins": self.classical,
                         "boundary": bnd, "pairs": pairs, "mu": self.mu.to_dict() if self.mu else None,
                         "timing_s": self.timing_s})

    def text(self) -> str:
        """Return the human-readable summary the CLI prints."""
        lines = [f"robustness on {self.stage_name}"]
        for side, d in self.disk.items():
            m = d["multiloop"]
            lat = ", ".join(f"{ax} {v.gain_db:.2f} dB / {v.phase_deg:.1f} deg" for ax, v in d["loop_at_a_time"].items())
            lines.append(f"  disk margin at plant {side}: {m.gain_db:.2f} dB, {m.phase_deg:.1f} deg "
                         f"(at {m.freq_hz:.0f} Hz; loop-at-a-time {lat})")
        for ax, c in self.classical.items():
            lines.append(f"  classical {ax} (other loop closed): GM {c['gain_margin_db']:.2f} dB, "
                         f"PM {c['phase_margin_deg']:.1f} deg")
        lines += [f"  {iv.text()}" for iv in self.boundary.values()]
        for k, pts in self.pairs.items():
            worst = min(pts, key=lambda p: p["t"])
            lines.append(f"  pair {k}: boundary at {worst['t']:.2f} of the one-parameter edges "
                         f"(worst direction {worst['angle_deg']:.0f} deg)")
        if self.mu is not None:
            r = self.mu.ranges
            lines.append(f"  mu upper bound (D-G) for f1 +-{r['f1_scale'] * 100:g} %, gains +-{r['gain_scale'] * 100:g} %: "
                         f"{self.mu.peak:.3f} at {self.mu.peak_hz:.0f} Hz "
                         f"({'robustly stable' if self.mu.peak < 1 else 'not guaranteed'} over that box)")
        return "\n".join(lines)


def _check(stage, controller, parameters):
    if not math.isclose(controller.fs_hz, stage.fs_hz, rel_tol=1e-9):
        raise ConfigError(f"controller fs_hz must equal the stage's sample rate {stage.fs_hz:g} Hz; got {controller.fs_hz:g}")
    for p in parameters:
        if p not in PARAMETERS:
            raise ConfigError(f"parameter {p!r}: unknown; allowed: {', '.join(PARAMETERS)}")


def robustness(stage, controller, *, parameters=tuple(PARAMETERS), pairs: bool = True, rays: int = 12,
               rel_tol: float = 1e-4, mu_f1_range: float | None = 0.1, mu_gain_range: float = 0.1) -> RobustReport:
    """Return the :class:`RobustReport` of ``controller`` on ``stage``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.formats.Controller
        Its ``fs_hz`` must be the stage's sample rate.
    parameters : sequence of str
        The parameters whose boundaries are searched (default all of ``PARAMETERS``).
    pairs : bool
        Also search the boundary of every pair of parameters (``rays`` directions each).
    rel_tol : float
        Bisection tolerance (see :func:`nanoscan.robust.boundary.boundary`).
    mu_f1_range, mu_gain_range : float
        The box of the mu bound (relative ranges); ``mu_f1_range=None`` skips the bound.

    Returns
    -------
    RobustReport

    Raises
    ------
    ConfigError
        Mismatched sample rates or an unknown parameter.
    DesignError
        If the nominal loop is unstable.
    """
    _check(stage, controller, parameters)
    ctrl = controller_ss(controller)
    t0 = time.perf_counter()
    ivs: dict[str, Interval] = {}
    with progress.task("stability boundaries", total=len(parameters), unit="parameters") as t:
        for p in parameters:
            t.note(p)
            ivs[p] = boundary(stage, controller, p, rel_tol=rel_tol, ctrl=ctrl)
            t.advance()
    t1 = time.perf_counter()
    pts = {}
    combos = list(itertools.combinations(parameters, 2)) if pairs else []
    with progress.task("pair boundaries", total=len(combos), unit="pairs") as t:
        for p, q in combos:
            t.note(f"{p},{q}")
            pts[f"{p},{q}"] = pair_boundary(stage, controller, (p, q), ivs, rays=rays, ctrl=ctrl)
            t.advance()
    t2 = time.perf_counter()
    with progress.task("disk and classical margins"):
        disk = disk_margins(stage, controller)
        classical = classical_margins(stage, controller)
    t3 = time.perf_counter()
    mu = mu_bound(stage, controller, f1_range=mu_f1_range, gain_range=mu_gain_range) if mu_f1_range is not None else None
    t4 = time.perf_counter()
    timing = {"boundary": t1 - t0, "pairs": t2 - t1, "margins": t3 - t2, "mu": t4 - t3}
    return RobustReport(stage.name, disk, classical, ivs, pts, mu, timing)
