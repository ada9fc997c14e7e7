"""The drift monitor: each axis's first resonance estimated from a closed-loop log, against the design.

A lab's stage drifts from its model (a sample's mass, temperature, a new sensor target). During
normal scanning the reference r excites the stage at the line rate's harmonics; the log holds r,
the sensor readings v and the controller's outputs u (``docs/safety.md``). With the record cut to
a whole number of line periods, the DFT bins of those harmonics carry the excitation; the sensor
noise, which the loop feeds back into u, is spread over every bin and averages out of these. At
the bins where r is strong (the ``MAX_BINS`` strongest in ``BAND`` x the design's first resonance)
the monitor fits

    V_a(f) = sum_b P_ab(f; theta) U_b(f)        (a, b in x, y: the coupling is in the model)

where P is the sampled plant of the design stage (``nanoscan.sim.discrete_frf``) with, per axis,
its first mode's frequency and damping and its input column's gain free (theta: 6 numbers), by
nonlinear least squares on the relative complex residual. The first resonance of each axis is
its fitted first-mode frequency; its drift is against the design stage, and its margin is the
distance to the controller's f1 stability boundary (``nanoscan.robust.boundary``, in % of the
design f1).

:func:`tolerance_text` is the stability guard's last clause (``nanoscan.sim.guard``): what a
controller tolerates, in the words of issue 22.
"""
from __future__ import annotations

import csv
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from nanoscan.errors import ConfigError, DesignError, FormatError
from nanoscan.formats import AXES
from nanoscan.robust.boundary import boundary
from nanoscan.robust.vary import first_modes, vary_stage
from nanoscan.sim.coeffs import discrete_frf
from nanoscan.sim.guard import RHO_STABLE
from nanoscan.sim.loop import controller_ss, spectral_radius
from nanoscan.stage import load as load_stage

#: The CSV log's columns (sensor volts for r and v, DAC volts for u; t in seconds).
CSV_COLUMNS = ("t", "r_x", "r_y", "v_x", "v_y", "u_x", "u_y")
#: Band of the fit, as factors of the design's first resonance.
BAND = (0.4, 2.0)
#: Harmonic bins used by the fit (the strongest of the reference in the band).
MAX_BINS = 48
#: Shortest log: this many line periods (the harmonics' bins must be clean of the record's ends).
MIN_LINES = 16
#: Default margin [% of the design f1] below which ``nanoscan check`` exits 1.
DEFAULT_MIN_MARGIN_PERCENT = 2.0


@dataclass(frozen=True)
class Log:
    """A closed-loop log: (N, 2) arrays r, v (sensor volts) and u (V); fs [Hz]; where it came from."""

    r: np.ndarray
    v: np.ndarray
    u: np.ndarray
    fs_hz: float
    source: str
    line_rate_hz: float | None = None


@dataclass(frozen=True)
class AxisDrift:
    """One axis's estimate: first resonance [Hz], drift [%] from the design, margin [% of design f1]."""

    axis: str
    f1_hz: float
    design_f1_hz: float
    drift_percent: float
    margin_percent: float
    damping: float
    gain_scale: float

    def to_dict(self) -> dict:
        """Return the JSON record ``axes.<axis>``."""
        return {"f1_hz": self.f1_hz, "design_f1_hz": self.design_f1_hz, "drift_percent": self.drift_percent,
                "margin_percent": self.margin_percent, "damping": self.damping, "gain_scale": self.gain_scale}


@dataclass(frozen=True)
class DriftReport:
    """The drift monitor's verdict: per-axis estimates, the controller's f1 boundary, the threshold."""

    axes: dict
    boundary: tuple
    min_margin_percent: float
    stage_name: str
    bins: int

    @property
    def ok(self) -> bool:
        """True when every axis keeps at least ``min_margin_percent`` to the boundary."""
        return all(a.margin_percent >= self.min_margin_percent for a in self.axes.values())

    def to_dict(self) -> dict:
        """Return the ``--json`` document."""
        return {"ok": self.ok, "stage": self.stage_name, "axes": {k: a.to_dict() for k, a in self.axes.items()},
                "boundary": {"f1_low": self.boundary[0], "f1_high": self.boundary[1]},
                "min_margin_percent": self.min_margin_percent, "bins": self.bins}


def _f1_edges(stage, controller) -> tuple | None:
    """Return (low, high) of the f1 scale that keeps the loop on ``stage``, or None when it is unstable."""
    try:
        iv = boundary(stage, controller, "f1_scale", rel_tol=1e-4)
    except DesignError:
        return None
    return iv.low, iv.high


def _island(stage, ctrl) -> tuple | None:
    """Return a stable f1 scale near 1 on ``stage`` (whose own loop is unstable), or None."""
    for s in sorted(np.exp(np.linspace(math.log(0.5), math.log(2.0), 71)), key=lambda x: abs(math.log(x))):
        if spectral_radius(vary_stage(stage, f1_scale=float(s)), ctrl) < RHO_STABLE:
            return float(s)
    return None


def tolerance_text(stage, controller) -> str:
    """Return what ``controller`` tolerates: ``this controller keeps f1 within x0.749..1.068``.

    On a stage where the loop is unstable, the interval is the design stage's (``meta.stage``, a
    preset) when the controller is stable there, else the stable f1 interval nearest to this stage.
    """
    edges = _f1_edges(stage, controller)
    if edges is not None:
        return f"this controller keeps f1 within x{edges[0]:.3f}..{edges[1]:.3f}"
    design = _design_stage(controller, None)
    if design is not None and math.isclose(design.fs, stage.fs, rel_tol=1e-9):
        edges = _f1_edges(design, controller)
        if edges is not None:
            return f"this controller keeps f1 within x{edges[0]:.3f}..{edges[1]:.3f} of {design.name}"
    ctrl = controller_ss(controller)
    s = _island(stage, ctrl)
    if s is None:
        return "no f1 scale in x0.5..2 of this stage keeps the loop"
    lo, hi = _f1_edges(vary_stage(stage, f1_scale=s), controller)
    return f"this controller keeps f1 within x{lo * s:.3f}..{hi * s:.3f} of this stage's"


def _design_stage(controller, stage):
    """Return ``stage``, else the preset named in ``controller.meta['stage']``, else None."""
    if stage is not None:
        return stage
    name = (getattr(controller, "meta", None) or {}).get("stage")
    try:
        return load_stage(name) if isinstance(name, str) else None
    except (FileNotFoundError, ValueError):
        return None


def read_csv_log(path, fs_hz: float | None = None) -> Log:
    """Return the :class:`Log` of a CSV with the header ``t,r_x,r_y,v_x,v_y,u_x,u_y`` (any column order).

    Raises
    ------
    FormatError
        A missing column (named), a non-number (line named), fewer than 2 rows, or uneven sample times.
    """
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise FormatError(f"{path}: empty; a log needs the header {','.join(CSV_COLUMNS)}")
    head = [c.strip() for c in rows[0]]
    missing = [c for c in CSV_COLUMNS if c not in head]
    if missing:
        raise FormatError(f"{path}: missing column(s) {', '.join(missing)}; a log needs {','.join(CSV_COLUMNS)}")
    idx = [head.index(c) for c in CSV_COLUMNS]
    data = np.empty((len(rows) - 1, len(CSV_COLUMNS)))
    for i, row in enumerate(rows[1:]):
        try:
            data[i] = [float(row[j]) for j in idx]
        except (ValueError, IndexError):
            raise FormatError(f"{path}:{i + 2}: expected {len(head)} numbers; got {','.join(row)[:80]!r}") from None
    if data.shape[0] < 2 or not np.all(np.isfinite(data)):
        raise FormatError(f"{path}: needs at least 2 rows of finite numbers; got {data.shape[0]}")
    dt = np.diff(data[:, 0])
    fs = 1.0 / float(np.median(dt)) if fs_hz is None else float(fs_hz)
    if not np.all(np.abs(dt * fs - 1.0) < 1e-3):
        raise FormatError(f"{path}: column t must be evenly spaced (1/fs = {1 / fs:.6g} s)")
    return Log(r=data[:, 1:3], v=data[:, 3:5], u=data[:, 5:7], fs_hz=fs, source=str(path))


def scan_log(scan, stage) -> Log:
    """Return the :class:`Log` of a ``ScanResult`` (``nanoscan.scan.run.load_scan``), in sensor volts."""
    g = np.array([stage.sensor_gain(a) for a in AXES])
    return Log(r=np.asarray(scan.reference) / g, v=np.asarray(scan.measured) / g, u=np.asarray(scan.control),
               fs_hz=float(scan.raster.fs_hz), source=f"scan of {scan.stage_name}", line_rate_hz=float(scan.raster.rate_hz))


def write_csv_log(path, t, r, v, u) -> None:
    """Write the CSV log format of :func:`read_csv_log` (for tests and tools; the RT loop writes it too)."""
    arr = np.column_stack([np.asarray(t, float), r, v, u])
    np.savetxt(path, arr, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.10g")


def _line_rate(log: Log, f_lo: float) -> float:
    """Return the line rate [Hz]: the log's own, else the strongest reference bin below ``f_lo``."""
    if log.line_rate_hz:
        return log.line_rate_hz
    R = np.abs(np.fft.rfft(log.r[:, 0] - log.r[:, 0].mean()))
    f = np.fft.rfftfreq(log.r.shape[0], 1.0 / log.fs_hz)
    keep = (f > 0) & (f < f_lo)
    if not np.any(keep) or R[keep].max() == 0.0:
        raise FormatError(f"{log.source}: the X reference does not move: no scan to excite the stage")
    return float(f[keep][np.argmax(R[keep])])


def min_log_seconds(line_rate_hz: float) -> float:
    """Return the shortest log [s] that resolves the first resonance: ``MIN_LINES`` line periods."""
    return MIN_LINES / line_rate_hz


def _noise_floor(X: np.ndarray, keep: np.ndarray, width: int = 25) -> np.ndarray:
    """Return the per-bin noise level of spectrum X (N, 2): the median |X| of nearby bins not in ``keep``."""
    mag = np.abs(X).copy()
    mag[keep] = np.nan
    out = np.empty_like(mag)
    for k in range(mag.shape[0]):
        lo, hi = max(0, k - width), min(mag.shape[0], k + width + 1)
        out[k] = np.nanmedian(mag[lo:hi], axis=0)
    return out


def _spectra(log: Log, f1_hz: float):
    """Return (f, U, V, noise of V) at the fit's bins: the reference's harmonics within ``BAND``."""
    rate = _line_rate(log, BAND[0] * f1_hz)
    per = log.fs_hz / rate
    lines = int(log.r.shape[0] // per)
    if lines < MIN_LINES:
        need = min_log_seconds(rate)
        raise ConfigError(f"{log.source}: the log is {log.r.shape[0] / log.fs_hz:.3g} s ({lines} line periods at "
                          f"{rate:g} Hz); it must be at least {need:.3g} s ({MIN_LINES} line periods, "
                          f"{int(math.ceil(need * log.fs_hz))} samples) to resolve the first resonance")
    n = int(round(lines * per))
    fft = lambda x: np.fft.rfft(x[:n] - x[:n].mean(axis=0), axis=0)  # noqa: E731
    R, U, V = fft(log.r), fft(log.u), fft(log.v)
    f = np.fft.rfftfreq(n, 1.0 / log.fs_hz)
    band = (f >= BAND[0] * f1_hz) & (f <= min(BAND[1] * f1_hz, 0.45 * log.fs_hz))
    excited = np.zeros(f.size, bool)
    for a in range(2):                      # each axis's harmonics: well above its reference's floor
        ra = np.abs(R[:, a])
        floor = np.median(ra[band]) if np.any(band) else 0.0
        excited |= band & (ra > max(100.0 * floor, 1e-9 * ra.max()))
    pick = np.flatnonzero(excited)
    if pick.size < 8:
        raise ConfigError(f"{log.source}: the reference excites only {pick.size} bins near the first resonance "
                          f"({BAND[0] * f1_hz:.4g} .. {BAND[1] * f1_hz:.4g} Hz); at least 8 are needed")
    noise = _noise_floor(V, excited)
    return f[pick], U[pick], V[pick], noise[pick]


def _axis_modes(stage) -> dict:
    """Return {axis: name of its first mode} of ``stage``."""
    out = {}
    for ax in AXES:
        own = stage.modes_of(ax)
        if not own:
            raise ConfigError(f"stage {stage.name}: axis {ax} has no mode of its own to track")
        out[ax] = own[0].name
    return out


def varied_axes(stage, f1_scale: dict, damping_scale: dict, gain_scale: dict):
    """Return ``stage`` with each axis's first mode scaled in frequency and damping, and its input column's gain.

    ``f1_scale``, ``damping_scale``, ``gain_scale``: {axis: factor}.
    """
    st = vary_stage(stage, gain_x_scale=gain_scale["x"], gain_y_scale=gain_scale["y"])
    names = {v: k for k, v in _axis_modes(stage).items()}
    modes = tuple(dataclasses.replace(m, freq_hz=m.freq_hz * f1_scale[names[m.name]],
                                      damping=m.damping * damping_scale[names[m.name]]) if m.name in names else m
                  for m in st.modes)
    return dataclasses.replace(st, modes=modes)


def _model(stage, theta, f, delay: int) -> np.ndarray:
    s = np.exp(theta)
    st = varied_axes(stage, {"x": s[0], "y": s[1]}, {"x": s[2], "y": s[3]}, {"x": s[4], "y": s[5]})
    return discrete_frf(st, f) * np.exp(-2j * np.pi * f * delay / stage.fs)[:, None, None]


def _residual(theta, stage, f, U, V, noise, delay: int) -> np.ndarray:
    P = _model(stage, theta, f, delay)
    pred = np.einsum("kab,kb->ka", P, U)
    rel = (V - pred) / noise                     # in units of the bin's noise level
    return np.concatenate([rel.real.ravel(), rel.imag.ravel()])


def fit_first_modes(log: Log, stage) -> tuple:
    """Return (theta, bins): the fitted log-scales (f1 x, f1 y, damping x, y, gain x, y) of ``stage``."""
    f1 = min(m.freq_hz for m in stage.modes if m.name in _axis_modes(stage).values())
    f, U, V, noise = _spectra(log, f1)
    best = None
    for delay in (0, 1, 2):               # the log's u is the controller's output or the DAC's (0-2 samples)
        x0 = np.zeros(6)
        coarse = min((np.array([a, a, 0, 0, 0, 0]) for a in np.log(np.linspace(0.7, 1.4, 29))),
                     key=lambda t: float(np.sum(_residual(t, stage, f, U, V, noise, delay) ** 2)))
        x0[:2] = coarse[:2]
        sol = least_squares(_residual, x0, args=(stage, f, U, V, noise, delay), x_scale=0.05,
                            bounds=(np.log([0.5, 0.5, 0.1, 0.1, 0.3, 0.3]), np.log([2, 2, 10, 10, 3, 3])))
        if best is None or sol.cost < best.cost:
            best = sol
    return best.x, f.size


def drift_report(log: Log, controller, stage, *, min_margin_percent: float = DEFAULT_MIN_MARGIN_PERCENT) -> DriftReport:
    """Return the :class:`DriftReport` of ``log`` against the design ``stage`` and ``controller``'s f1 boundary.

    Raises
    ------
    ConfigError
        The log is too short (the message says how long it must be) or excites too few bins,
        or its sample rate is not the stage's.
    DesignError
        The controller's loop is unstable on the design stage (it has no boundary).
    """
    if not math.isclose(log.fs_hz, stage.fs, rel_tol=1e-6):
        raise ConfigError(f"{log.source}: sample rate {log.fs_hz:g} Hz; the design stage {stage.name} runs at {stage.fs:g} Hz")
    edges = _f1_edges(stage, controller)
    if edges is None:
        raise DesignError(f"the controller's loop is unstable on the design stage {stage.name}: no f1 boundary")
    theta, bins = fit_first_modes(log, stage)
    s = np.exp(theta)
    names = _axis_modes(stage)
    axes = {}
    for i, ax in enumerate(AXES):
        f_design = next(m.freq_hz for m in stage.modes if m.name == names[ax])
        margin = min(edges[1] - s[i], s[i] - edges[0]) * 100.0
        zeta = next(m.damping for m in stage.modes if m.name == names[ax]) * s[2 + i]
        axes[ax] = AxisDrift(ax, float(f_design * s[i]), float(f_design), float((s[i] - 1.0) * 100.0), float(margin),
                             float(zeta), float(s[4 + i]))
    return DriftReport(axes=axes, boundary=edges, min_margin_percent=float(min_margin_percent),
                       stage_name=stage.name, bins=bins)
