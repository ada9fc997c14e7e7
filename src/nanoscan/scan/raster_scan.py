"""Simulated raster scans: ``run_scan`` -> ``ScanResult``, saved as NPZ.

A scan starts from rest at the bias point, as a lab's does: a lead-in first moves the
reference smoothly (raised cosine, ``move_fraction`` of ``lead_in_s``) to the raster's
start corner and holds it there; then the raster runs. The simulator runs lead-in and
raster in one go; the result keeps the raster's N samples only (``docs/scanning.md``).
"""
from __future__ import annotations

import contextlib
import contextvars
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from nanoscan import progress
from nanoscan.formats.files import atomic_path
from nanoscan.formats.controller_json import Controller
from nanoscan.errors import ArgumentError, FormatError
from nanoscan.formats.files import read_npz
from nanoscan.scan.metrics import ScanMetrics, scan_metrics
from nanoscan.scan.trajectory import Raster, raised_cosine_step, raster as make_raster
from nanoscan.sim import simulate
from nanoscan.sim.guard import require_stable
from nanoscan.stage.model import AXES

NPZ_FORMAT = "nanoscan.scan/1"


@dataclass(frozen=True, eq=False)
class ScanResult:
    """One simulated raster scan (the raster's samples only; lengths in metres).

    Attributes
    ----------
    raster : Raster
        The reference that was scanned.
    metrics : ScanMetrics
        Its scan metrics.
    t : (N,) array
        Time since the start of the raster [s].
    position : (N, 2) array
        True X, Y position [m].
    measured : (N, 2) array
        Sensor reading [m] (noise, sensor lag and quantization included).
    control : (N, 2) array
        Control signals u at the amplifier inputs [V].
    saturated_samples : (2,) int array
        Samples at an actuator voltage limit, per axis, during the whole run (lead-in included).
    loop : str
        "open" or "closed".
    """

    raster: Raster
    metrics: ScanMetrics
    t: np.ndarray
    position: np.ndarray
    measured: np.ndarray
    control: np.ndarray
    saturated_samples: np.ndarray
    loop: str
    stage_name: str = ""
    seed: int = 0
    effects: dict = field(default_factory=dict)
    lead_in_samples: int = 0
    stability: object = None          # nanoscan.sim.guard.LoopCheck of a closed loop, if checked

    @property
    def reference(self) -> np.ndarray:
        """The (N, 2) reference [m]."""
        return self.raster.reference


def stage_scan_range_limit(stage) -> float:
    """Return the largest scan range [m] a centred raster can have on ``stage``.

    The raster is centred on the rest (bias) position, so each axis must travel range/2
    both ways: limited by ``travel_m`` and by the actuator voltage head-room around the bias
    (travel scales with voltage over [v_min, v_max]).
    """
    lim = math.inf
    for ax in AXES:
        a = stage.axes[ax]
        amp = a.amplifier
        span = amp.v_max - amp.v_min
        head = min(amp.bias_v - amp.v_min, amp.v_max - amp.bias_v)
        lim = min(lim, a.travel_m, 2.0 * a.travel_m * head / span)
    return lim


def _check_controller(stage, controller):
    if controller is None:
        return
    if isinstance(controller, Controller):
        if not math.isclose(controller.fs_hz, stage.fs_hz, rel_tol=1e-9):
            raise ArgumentError(f"controller fs_hz must equal the stage's sample rate {stage.fs_hz:g} Hz; "
                             f"got {controller.fs_hz:g}")
        return
    if isinstance(controller, dict):
        return                       # {"x": Kx, "y": Ky}: the simulator checks it
    if hasattr(controller, "dt") and hasattr(controller, "A"):
        return                       # one 2x2 StateSpace: the simulator checks it
    raise ArgumentError(f"controller must be None, a nanoscan.formats.Controller, a dict of "
                     f"per-axis StateSpace or a 2x2 StateSpace; got {type(controller).__name__}")


def lead_in(start: np.ndarray, fs_hz: float, lead_in_s: float, move_fraction: float = 0.4) -> np.ndarray:
    """Return the (M, 2) lead-in reference [m]: rest (0, 0) -> ``start``, then hold.

    The move is a raised cosine over the first ``move_fraction`` of ``lead_in_s``; its
    spectrum falls off far below the stage's first mode, so it rings nothing.
    """
    m = int(round(lead_in_s * fs_hz))
    if m == 0:
        return np.zeros((0, 2))
    n_move = max(1, int(round(move_fraction * m)))
    k = np.arange(m)
    s = np.clip((k + 1) / n_move, 0.0, 1.0) - 0.5
    w = raised_cosine_step(s)
    return w[:, None] * np.asarray(start, dtype=float)[None, :]


def run_scan(stage, controller=None, *, rate_hz: float = 100.0, lines: int = 256, range_m: float = 10e-6,
             seed: int = 0, effects=None, shape: str = "triangle", step_fraction: float | None = None,
             lead_in_s: float = 0.05, bandwidth_hz: float | None = None,
             allow_unstable: bool | None = None, u_ff=None) -> ScanResult:
    """Return the :class:`ScanResult` of a simulated raster scan on ``stage``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage to scan.
    controller : None or nanoscan.formats.Controller
        None scans in open loop (the simulator drives u = r / DC gain).
    rate_hz, lines, range_m, shape, step_fraction, bandwidth_hz
        The raster (see :func:`nanoscan.scan.raster`); ``range_m`` at most
        :func:`stage_scan_range_limit` (20 um on ``yong2009``).
    seed : int
        Seed of the simulator's noise and drift.
    effects : dict or None
        Passed to ``nanoscan.sim.simulate`` (None: all effects on).
    lead_in_s : float
        Duration of the approach and hold before the raster [s], in [0, 10].
    allow_unstable : bool, optional
        Scan even when the closed loop is unstable on ``stage`` (default: as
        ``nanoscan.sim.guard.options`` sets, else False).
    u_ff : callable, optional
        ``u_ff(n) -> (n, 2)`` plant-input signal [V] over the n samples simulated (lead-in and
        raster), added to the controller's output: e.g. the drift monitor's dither
        (``nanoscan.robust.drift.dither``; ``scan --dither-mv``).

    Returns
    -------
    ScanResult
        ``stability`` holds the loop's ``LoopCheck`` (None in open loop).

    Raises
    ------
    ValueError
        For a range beyond the stage's limit, a bad controller or lead-in, or a bad raster.
    UnstableLoopError
        The loop is unstable on ``stage`` (``nanoscan.sim.guard``), checked before simulating.
    """
    _check_controller(stage, controller)
    check = require_stable(stage, controller, allow_unstable=allow_unstable, rate_hz=rate_hz)
    r = scan_raster(stage, controller, rate_hz=rate_hz, lines=lines, range_m=range_m, shape=shape,
                    step_fraction=step_fraction, lead_in_s=lead_in_s, bandwidth_hz=bandwidth_hz)
    signal = None
    if u_ff is not None:
        signal = np.ascontiguousarray(u_ff(scan_reference(r, lead_in_s)[0].shape[0]), dtype=float)
    res = simulate_raster(stage, controller, r, seed=seed, effects=effects, lead_in_s=lead_in_s, u_ff=signal)
    return res if check is None else replace(res, stability=check)


def scan_raster(stage, controller=None, *, rate_hz: float = 100.0, lines: int = 256, range_m: float = 10e-6,
                shape: str = "triangle", step_fraction: float | None = None, lead_in_s: float = 0.05,
                bandwidth_hz: float | None = None) -> Raster:
    """Return the :class:`Raster` that :func:`run_scan` scans, after checking range, controller and lead-in.

    Parameters
    ----------
    stage, controller, rate_hz, lines, range_m, shape, step_fraction, lead_in_s, bandwidth_hz
        As :func:`run_scan`.

    Returns
    -------
    Raster

    Raises
    ------
    ValueError
        As :func:`run_scan`.
    """
    if not (isinstance(range_m, (int, float)) and math.isfinite(range_m)):
        raise ArgumentError(f"range_m must be a finite number; got {range_m!r}")
    limit = stage_scan_range_limit(stage)
    if not 0 < range_m <= limit * (1 + 1e-12):
        raise ArgumentError(f"range_m must be in (0, {limit:g}] m for stage {stage.name!r} (a raster centred on "
                         f"the bias position within the stage's travel); got {range_m:g}")
    _check_controller(stage, controller)
    if isinstance(lead_in_s, bool) or not isinstance(lead_in_s, (int, float)) or not 0 <= lead_in_s <= 10:
        raise ArgumentError(f"lead_in_s must be in [0, 10] s; got {lead_in_s!r}")
    return make_raster(range_m=range_m, lines=lines, rate_hz=rate_hz, fs_hz=stage.fs_hz, shape=shape,
                       step_fraction=step_fraction, bandwidth_hz=bandwidth_hz)


def scan_reference(r: Raster, lead_in_s: float = 0.05) -> tuple[np.ndarray, int]:
    """Return (reference, k0): the lead-in followed by the raster, (k0 + N, 2) [m], and the lead-in length k0.

    Parameters
    ----------
    r : Raster
        The raster.
    lead_in_s : float
        Duration of the approach and hold [s] (see :func:`lead_in`).

    Returns
    -------
    tuple of ((k0 + N, 2) ndarray, int)
    """
    pre = lead_in(r.reference[0], r.fs_hz, lead_in_s)
    return np.ascontiguousarray(np.vstack([pre, r.reference])), int(pre.shape[0])


# The closed-loop simulator of the scans (``closed_loop_simulator``): a command sets it once and every
# scan inside (Table 1, an image's raster, the ILC's iterations) runs with it.
_CLOSED_LOOP_SIM = contextvars.ContextVar("nanoscan_closed_loop_simulator", default=None)


@contextlib.contextmanager
def closed_loop_simulator(fn):
    """Within the block, closed-loop scans run ``fn(stage, reference, controller, seed=, effects=[, u_ff=])``
    in place of ``nanoscan.sim.simulate`` (e.g. the exact integer controller of
    ``nanoscan.export.fixed_loop.simulate_fixed``, for ``scan --controller-arith q31``); open loop
    is unchanged."""
    token = _CLOSED_LOOP_SIM.set(fn)
    try:
        yield fn
    finally:
        _CLOSED_LOOP_SIM.reset(token)


def _simulate(stage, reference, controller, *, seed, effects, u_ff=None):
    """Run ``nanoscan.sim.simulate``, or the simulator of ``closed_loop_simulator`` in closed loop (with
    the plant-input feedforward ``u_ff`` [V] when given)."""
    sim = (_CLOSED_LOOP_SIM.get() if controller is not None else None) or simulate
    if u_ff is None:
        return sim(stage, reference, controller, seed=seed, effects=effects)
    return sim(stage, reference, controller, seed=seed, effects=effects, u_ff=u_ff)


def simulate_raster(stage, controller, r: Raster, *, seed: int = 0, effects=None, lead_in_s: float = 0.05,
                    sim_reference=None, u_ff=None) -> ScanResult:
    """Return the :class:`ScanResult` of scanning raster ``r`` (lead-in first), optionally with feedforward.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage.
    controller : None or nanoscan.formats.Controller
        The feedback controller (None: open loop).
    r : Raster
        The raster; the metrics compare the motion with ``r.reference``.
    seed : int
        Seed of the simulator's noise and drift.
    effects : dict or None
        Simulator effects (None: all on).
    lead_in_s : float
        Approach and hold before the raster [s].
    sim_reference : (k0 + N, 2) array, optional
        Reference given to the loop instead of lead-in + raster [m] (e.g. a feedforward's).
    u_ff : (k0 + N, 2) array, optional
        Plant-input feedforward [V], added to the controller output before the DAC.

    Returns
    -------
    ScanResult
    """
    ref, k0 = scan_reference(r, lead_in_s)
    if sim_reference is not None:
        sim_reference = np.asarray(sim_reference, dtype=float)
        if sim_reference.shape != ref.shape:
            raise ArgumentError(f"sim_reference must have shape {ref.shape} (lead-in + raster); got {sim_reference.shape}")
        ref = np.ascontiguousarray(sim_reference)
    loop = "open" if controller is None else "closed"
    with progress.task(f"simulate {r.lines} lines, {len(ref)} samples ({loop} loop)"):
        sim = _simulate(stage, ref, controller, seed=seed, effects=effects, u_ff=u_ff)
    pos = np.asarray(sim.position)[k0:]
    meas = np.asarray(sim.measured)[k0:]
    ctrl = np.asarray(sim.control)[k0:]
    metrics = scan_metrics(SimpleNamespace(position=pos, measured=meas), r)
    return ScanResult(raster=r, metrics=metrics, t=r.t, position=pos, measured=meas, control=ctrl,
                      saturated_samples=np.asarray(sim.saturated_samples, dtype=np.int64),
                      loop=loop, stage_name=stage.name, seed=int(seed),
                      effects=dict(sim.effects) if isinstance(getattr(sim, "effects", None), dict) else {},
                      lead_in_samples=k0)


def save_scan(result: ScanResult, path) -> None:
    """Write ``result`` to ``path`` as an NPZ file (atomically): time series and raster settings."""
    r = result.raster
    meta = {"format": NPZ_FORMAT, "stage": result.stage_name, "loop": result.loop, "seed": result.seed,
            "effects": result.effects, "lead_in_samples": result.lead_in_samples,
            "raster": {"range_m": r.range_m, "lines": r.lines, "rate_hz": r.rate_hz, "fs": r.fs_hz, "shape": r.shape,
                       "step_fraction": r.step_fraction, "central_fraction": r.central_fraction,
                       "bandwidth_hz": r.bandwidth_hz},
            "metrics_nm": result.metrics.to_dict_nm()}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, t=result.t, reference=r.reference, position=result.position,
                                measured=result.measured, control=result.control, line=r.line,
                                x_central=r.x_central, saturated_samples=result.saturated_samples,
                                meta=np.array(json.dumps(meta)))


def load_scan(path) -> ScanResult:
    """Return the :class:`ScanResult` stored by :func:`save_scan` at ``path``."""
    path = Path(path)
    data = read_npz(path, "scan file")
    try:
        meta = json.loads(str(data["meta"]))
    except (OSError, ValueError, KeyError) as exc:
        raise FormatError(f"{path}: not a nanoscan scan file: {exc}") from None
    if meta.get("format") != NPZ_FORMAT:
        raise FormatError(f"{path}: format must be {NPZ_FORMAT!r}; got {meta.get('format')!r}")
    rs = meta["raster"]
    r = make_raster(range_m=rs["range_m"], lines=rs["lines"], rate_hz=rs["rate_hz"], fs_hz=rs["fs"], shape=rs["shape"],
                    step_fraction=rs["step_fraction"], central_fraction=rs["central_fraction"],
                    bandwidth_hz=rs.get("bandwidth_hz"))
    view = SimpleNamespace(position=data["position"], measured=data["measured"])
    return ScanResult(raster=r, metrics=scan_metrics(view, r), t=data["t"], position=data["position"],
                      measured=data["measured"], control=data["control"],
                      saturated_samples=data["saturated_samples"], loop=meta["loop"], stage_name=meta["stage"],
                      seed=meta["seed"], effects=meta["effects"], lead_in_samples=meta["lead_in_samples"])
