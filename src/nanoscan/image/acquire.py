"""Acquisition: run a trajectory on the simulated stage and record the height the tip sees.

The tip sees the sample at the TRUE position of the stage (bilinear interpolation of the
height map) plus an optional white Z noise; the instrument knows only the reference and the
sensor reading. A raster runs through ``nanoscan.scan.run_scan`` (lead-in from rest included);
a spiral or Lissajous scan runs through ``nanoscan.sim.simulate`` after the same lead-in
(``nanoscan.scan.raster_scan.lead_in``); a raster with feedforward (model inversion or ILC) through
``nanoscan.track.track_scan``. ``ideal_acquisition`` is the perfect stage: the true and
measured positions are the reference itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nanoscan.errors import ConfigError
from nanoscan.image.samples import Sample
from nanoscan.image.trajectories import Trajectory
from nanoscan.scan import run_scan
from nanoscan.scan.raster_scan import lead_in, stage_scan_range_limit
from nanoscan.sim import simulate
from nanoscan.track import track_scan

#: Seed offset of the Z-noise stream, so it differs from the simulator's streams of the same seed.
_Z_NOISE_STREAM = 0x5A4E


@dataclass(frozen=True, eq=False)
class Acquisition:
    """What a scan recorded (lengths in metres, one row per sample of the trajectory).

    Attributes
    ----------
    trajectory : Trajectory
    position_m : (N, 2) array
        True X, Y position of the stage.
    measured_m : (N, 2) array
        Sensor reading.
    height_m : (N,) array
        Height seen by the tip: the sample at ``position_m`` plus Z noise.
    loop : str
        "open", "closed" or "ideal".
    sensor_lag_s : (2,) tuple
        Low-frequency lag of each axis' sensor chain [s] (the stage file's sensor model:
        transport delay + the Butterworth low-pass's group delay at DC; 0 on the ideal stage):
        the reading at t is the position at t - lag.
    """

    trajectory: Trajectory
    position_m: np.ndarray
    measured_m: np.ndarray
    height_m: np.ndarray
    loop: str
    sensor_lag_s: tuple = (0.0, 0.0)

    @property
    def reference_m(self) -> np.ndarray:
        """Return the (N, 2) reference [m]."""
        return self.trajectory.reference_m


def sensor_lag_s(stage) -> tuple:
    """Return the (x, y) low-frequency lag [s] of the stage's sensor chains.

    The Butterworth low-pass of order n at f_c delays a slow signal by its group delay at DC,
    1 / (2 pi f_c sin(pi / 2n)); the transport delay adds to it.
    """
    out = []
    for ax in ("x", "y"):
        sen = stage.axes[ax].sensor
        out.append(1.0 / (2 * math.pi * sen.lowpass_hz * math.sin(math.pi / (2 * sen.lowpass_order))) + sen.delay_s)
    return tuple(out)


def tip_heights(sample: Sample, position_m: np.ndarray, z_noise_m: float = 0.0, seed: int = 0) -> np.ndarray:
    """Return the heights [m] the tip sees at ``position_m``: bilinear sample plus N(0, z_noise_m^2).

    Parameters
    ----------
    sample : Sample
    position_m : (N, 2) array
        True positions [m].
    z_noise_m : float
        RMS of the white Z noise [m], >= 0.
    seed : int
        Seed of the noise (``numpy.random.default_rng([seed, stream])``).

    Returns
    -------
    (N,) array
    """
    if not (math.isfinite(z_noise_m) and z_noise_m >= 0):
        raise ConfigError(f"z_noise_m must be a finite RMS >= 0 m; got {z_noise_m!r}")
    h = sample.height_at(position_m[:, 0], position_m[:, 1])
    if z_noise_m > 0:
        h = h + z_noise_m * np.random.default_rng([int(seed), _Z_NOISE_STREAM]).standard_normal(h.shape)
    return h


def _simulate_path(stage, controller, traj: Trajectory, seed: int, effects, lead_in_s: float):
    limit = stage_scan_range_limit(stage)
    peak = 2 * float(np.max(np.abs(traj.reference_m)))
    if peak > limit * (1 + 1e-12):
        raise ConfigError(f"range_m: a {traj.kind} scan spans {peak:g} m; stage {stage.name!r} allows up to {limit:g} m")
    pre = lead_in(traj.reference_m[0], stage.fs_hz, lead_in_s)
    ref = np.ascontiguousarray(np.vstack([pre, traj.reference_m]))
    sim = simulate(stage, ref, controller, seed=seed, effects=effects)
    k0 = pre.shape[0]
    return np.asarray(sim.position)[k0:], np.asarray(sim.measured)[k0:]


def _raster_run(stage, controller, traj: Trajectory, seed, effects, lead_in_s, feedforward: str, model):
    r = traj.raster
    if feedforward == "none":
        res = run_scan(stage, controller, rate_hz=r.rate_hz, lines=r.lines, range_m=r.range_m, seed=seed,
                       effects=effects, shape=r.shape, step_fraction=r.step_fraction, lead_in_s=lead_in_s)
    else:
        res = track_scan(stage, controller, model, feedforward=feedforward, rate_hz=r.rate_hz, lines=r.lines,
                         range_m=r.range_m, shape=r.shape, seed=seed, effects=effects, lead_in_s=lead_in_s).scan
    return res.position, res.measured


def acquire(stage, controller, traj: Trajectory, sample: Sample, *, seed: int = 0, effects=None,
            z_noise_m: float = 0.0, lead_in_s: float = 0.05, feedforward: str = "none",
            model=None) -> Acquisition:
    """Return the :class:`Acquisition` of scanning ``sample`` along ``traj`` on ``stage``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        Its sample rate must equal ``traj.fs_hz``.
    controller : None or nanoscan.formats.Controller
        None scans in open loop.
    traj : Trajectory
    sample : Sample
    seed : int
        Seed of the simulator's noise and drift and of the Z noise.
    effects : dict, optional
        Simulator effects (``nanoscan.sim.EFFECTS``); None: all on.
    z_noise_m : float
        RMS Z noise added to the heights [m].
    lead_in_s : float
        Approach from rest and hold before the frame [s].
    feedforward : {"none", "inversion", "ilc"}
        Feedforward of ``nanoscan.track.track_scan`` (raster scans only; needs ``model``).
    model : control.StateSpace, optional
        Identified 2x2 model (``nanoscan.formats.lti_json.load("model.json")``) for the feedforward.

    Returns
    -------
    Acquisition
    """
    if feedforward != "none" and traj.raster is None:
        raise ConfigError(f"feedforward {feedforward!r} needs a raster scan (nanoscan.track learns rasters); "
                          f"got a {traj.kind} scan")
    if not math.isclose(traj.fs_hz, stage.fs_hz, rel_tol=1e-9):
        raise ConfigError(f"trajectory fs_hz must equal the stage's sample rate {stage.fs_hz:g} Hz; got {traj.fs_hz:g}")
    if traj.raster is not None:
        pos, meas = _raster_run(stage, controller, traj, seed, effects, lead_in_s, feedforward, model)
    else:
        pos, meas = _simulate_path(stage, controller, traj, seed, effects, lead_in_s)
    return Acquisition(traj, pos, meas, tip_heights(sample, pos, z_noise_m, seed),
                       "open" if controller is None else "closed", sensor_lag_s(stage))


def ideal_acquisition(traj: Trajectory, sample: Sample, *, z_noise_m: float = 0.0, seed: int = 0) -> Acquisition:
    """Return the acquisition of a perfect stage: true and measured position = the reference.

    Parameters
    ----------
    traj : Trajectory
    sample : Sample
    z_noise_m : float
        RMS Z noise [m].
    seed : int

    Returns
    -------
    Acquisition
    """
    ref = traj.reference_m
    return Acquisition(traj, ref, ref, tip_heights(sample, ref, z_noise_m, seed), "ideal")
