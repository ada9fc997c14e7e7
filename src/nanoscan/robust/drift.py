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
from nanoscan.sim.coeffs import stage_coefficients
from nanoscan.sim.guard import RHO_STABLE
from nanoscan.sim.loop import controller_ss, spectral_radius
from nanoscan.stage import load as load_stage

#: The CSV log's columns (sensor volts for r and v, DAC volts for u; t in seconds).
CSV_COLUMNS = ("t", "r_x", "r_y", "v_x", "v_y", "u_x", "u_y")
#: Band of the fit, as factors of the design's first resonance.
BAND = (0.4, 2.0)
#: Shortest log: this many line periods (the harmonics' bins must be clean of the record's ends).
MIN_LINES = 16
#: Default margin [% of the design f1] below which ``nanoscan check`` exits 1.
DEFAULT_MIN_MARGIN_PERCENT = 2.0
#: The dither's period [s] (its tones 1 / period apart) and the shortest dithered log, in periods.
DITHER_PERIOD_S = 0.1
MIN_DITHER_PERIODS = 5
#: The dither's default rms per axis [V] (20 mV: about 1 nm rms of motion at the first resonance).
DITHER_RMS_V = 0.02
#: A bin counts as excited when the drive there is this many times its median in the band.
EXCITED_FACTOR = 30.0
#: An axis whose f1 estimate is less certain than this (1 sigma, %) is not resolved by the log.
MAX_SIGMA_PERCENT = 0.25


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
    sigma_percent: float = 0.0
    bins: int = 0

    @property
    def resolved(self) -> bool:
        """True when the log pins f1 to ``MAX_SIGMA_PERCENT`` (1 sigma)."""
        return bool(self.sigma_percent <= MAX_SIGMA_PERCENT)

    def to_dict(self) -> dict:
        """Return the JSON record ``axes.<axis>`` (f1_hz, drift_percent, margin_percent None when not resolved)."""
        ok = self.resolved
        return {"f1_hz": self.f1_hz if ok else None, "design_f1_hz": self.design_f1_hz,
                "drift_percent": self.drift_percent if ok else None, "margin_percent": self.margin_percent if ok else None,
                "sigma_percent": self.sigma_percent, "resolved": ok, "damping": self.damping,
                "gain_scale": self.gain_scale, "bins": self.bins}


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
        """True when every axis is resolved and keeps at least ``min_margin_percent`` to the boundary."""
        return all(a.resolved and a.margin_percent >= self.min_margin_percent for a in self.axes.values())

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
    if design is not None and math.isclose(design.fs_hz, stage.fs_hz, rel_tol=1e-9):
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
    dt_s = np.diff(data[:, 0])
    fs_hz = 1.0 / float(np.median(dt_s)) if fs_hz is None else float(fs_hz)
    if not np.all(np.abs(dt_s * fs_hz - 1.0) < 1e-3):
        raise FormatError(f"{path}: column t must be evenly spaced (1/fs = {1 / fs_hz:.6g} s)")
    return Log(r=data[:, 1:3], v=data[:, 3:5], u=data[:, 5:7], fs_hz=fs_hz, source=str(path))


def scan_log(scan, stage) -> Log:
    """Return the :class:`Log` of a ``ScanResult`` (``nanoscan.scan.raster_scan.load_scan``), in sensor volts."""
    g = np.array([stage.sensor_gain(a) for a in AXES])
    return Log(r=np.asarray(scan.reference) / g, v=np.asarray(scan.measured) / g, u=np.asarray(scan.control),
               fs_hz=float(scan.raster.fs_hz), source=f"scan of {scan.stage_name}", line_rate_hz=float(scan.raster.rate_hz))


def write_csv_log(path, t, r, v, u) -> None:
    """Write the CSV log format of :func:`read_csv_log` (for tests and tools; the RT loop writes it too)."""
    arr = np.column_stack([np.asarray(t, float), r, v, u])
    np.savetxt(path, arr, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.10g")


def dither(n: int, fs_hz: float, f1_hz: float, *, rms_v: float = DITHER_RMS_V) -> np.ndarray:
    """Return the (n, 2) drive dither [V] that lets the monitor see both axes' first resonance.

    A multisine of period ``DITHER_PERIOD_S`` over ``BAND`` x ``f1_hz``: X on the even, Y on the
    odd multiples of 1 / period, Schroeder phases (phi_k = -pi k (k - 1) / K, low crest factor),
    ``rms_v`` per axis. Added to the controller's output (the logged u includes it); the RT loop's
    ``--dither-mv`` generates the same signal.
    """
    per = int(round(DITHER_PERIOD_S * fs_hz))
    k = np.arange(1, per // 2)
    f = k * fs_hz / per
    inb = (f >= BAND[0] * f1_hz) & (f <= min(BAND[1] * f1_hz, 0.45 * fs_hz))
    t = np.arange(int(n)) % per
    out = np.zeros((int(n), 2))
    for a in range(2):
        ks = k[inb & (k % 2 == a)]
        phase = -np.pi * np.arange(ks.size) * (np.arange(ks.size) - 1) / max(ks.size, 1)
        amp = rms_v * math.sqrt(2.0 / max(ks.size, 1))
        one = (amp * np.cos(2 * np.pi * np.outer(np.arange(per), ks) / per + phase)).sum(axis=1)
        out[:, a] = one[t]
    return out


def _record(log: Log, f1_hz: float) -> int:
    """Return the samples of the analysed record: whole dither periods, or whole line periods of a scan log."""
    n = log.r.shape[0]
    per = int(round(DITHER_PERIOD_S * log.fs_hz))
    if n >= MIN_DITHER_PERIODS * per:
        return (n // per) * per
    rate = log.line_rate_hz
    if rate is None:
        R = np.abs(np.fft.rfft(log.r[:, 0] - log.r[:, 0].mean()))
        f = np.fft.rfftfreq(n, 1.0 / log.fs_hz)
        keep = (f > 0) & (f < BAND[0] * f1_hz)
        rate = float(f[keep][np.argmax(R[keep])]) if np.any(keep) and R[keep].max() > 0 else None
    need = MIN_DITHER_PERIODS * per
    if rate is None or n * rate / log.fs_hz < MIN_LINES:
        raise ConfigError(f"{log.source}: the log is {n / log.fs_hz:.3g} s ({n} samples); it must be at least "
                          f"{need / log.fs_hz:.3g} s ({need} samples at {log.fs_hz:g} Hz, {MIN_DITHER_PERIODS} dither "
                          f"periods) to resolve the first resonance")
    return int(round(int(n * rate / log.fs_hz) * log.fs_hz / rate))


def _noise_floor(X: np.ndarray, keep: np.ndarray, width: int = 25) -> np.ndarray:
    """Return the per-bin noise level of spectrum X (N, 2): the median |X| of nearby bins not in ``keep``."""
    mag = np.abs(X).copy()
    mag[keep] = np.nan
    out = np.empty_like(mag)
    for k in range(mag.shape[0]):
        lo, hi = max(0, k - width), min(mag.shape[0], k + width + 1)
        out[k] = np.nanmedian(mag[lo:hi], axis=0)
    return np.where(np.isfinite(out) & (out > 0), out, np.nanmax(mag))


def _spectra(log: Log, f1_hz: float):
    """Return (f, U, V, noise of V, excited bins per axis, dither found per axis) at the bins where the drive u
    stands out in ``BAND``."""
    n = _record(log, f1_hz)
    fft = lambda x: np.fft.rfft(x[:n] - x[:n].mean(axis=0), axis=0)  # noqa: E731
    U, V = fft(log.u), fft(log.v)
    f = np.fft.rfftfreq(n, 1.0 / log.fs_hz)
    band = (f >= BAND[0] * f1_hz) & (f <= min(BAND[1] * f1_hz, 0.45 * log.fs_hz))
    excited, per_axis, dithered = np.zeros(f.size, bool), [], []
    step = n // int(round(DITHER_PERIOD_S * log.fs_hz))          # bins per dither tone (0: no dither record)
    k = np.arange(f.size)
    for a in range(2):
        ua = np.abs(U[:, a])
        hit = band & (ua > EXCITED_FACTOR * np.percentile(ua[band], 20)) if np.any(band) else band
        if step and n % int(round(DITHER_PERIOD_S * log.fs_hz)) == 0:   # the dither's tones of this axis
            grid = band & (k % step == 0) & ((k // max(step, 1)) % 2 == a)
            off = band & (k % step != 0)
            if np.any(grid) and np.median(ua[grid]) > 3.0 * np.median(ua[off]):
                hit = grid
        dithered.append(bool(step) and n % int(round(DITHER_PERIOD_S * log.fs_hz)) == 0 and hit is grid)
        per_axis.append(int(hit.sum()))
        excited |= hit
    pick = np.flatnonzero(excited)
    if pick.size < 8:
        raise ConfigError(f"{log.source}: the drive excites only {pick.size} bins near the first resonance "
                          f"({BAND[0] * f1_hz:.4g} .. {BAND[1] * f1_hz:.4g} Hz); at least 8 are needed: record the "
                          f"log with the dither (docs/safety.md)")
    noise = _noise_floor(V, excited)
    return f[pick], U[pick], V[pick], noise[pick], tuple(per_axis), tuple(dithered)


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


def _modal(stage):
    """Return (poles, [(C V, V^-1 Gamma, poles) per block], coefficients) of the ZOH stage (``sim.coeffs``)."""
    co = stage_coefficients(stage, oversample=1)
    blocks, off, poff = [], 0, 0
    for m in co.block_size:
        lam, vec = np.linalg.eig(co.phi[poff:poff + m * m].reshape(m, m))
        blocks.append((co.c_v[:, off:off + m] @ vec, np.linalg.solve(vec, co.gamma[off:off + m]), lam))
        off, poff = off + m, poff + m * m
    return np.concatenate([b[2] for b in blocks]), blocks, co


def _frf(stage, z) -> tuple:
    """Return (H (n, 2, 2), poles): ``nanoscan.sim.discrete_frf`` at z = exp(j w T), vectorized over the modes."""
    lam, blocks, co = _modal(stage)
    H = np.zeros((z.size, 2, 2), complex)
    for cv, vg, l in blocks:
        H += np.einsum("am,km,mb->kab", cv, 1.0 / (z[:, None] - l[None, :]), vg)
    H += co.d_v[None] / z[:, None, None]
    return H * (z[:, None, None] ** -np.array(co.delay_sub, float)[None, :, None]), lam


class _Fit:
    """The model V = P(theta) U + T at the picked bins (module docstring), P linear in the two first modes.

    The ZOH discretization is linear in the continuous system, so P(theta) = (P_rest + P_x1(theta)
    + P_y1(theta)) diag(gain): only the two single-mode stages are rebuilt per evaluation. T is
    the record's transient (its end state differs from its start: the Y staircase): per output,
    a combination of z / (z - lambda) over the stage's poles and z^-j, j < 4 (the delay line),
    projected out of the residual by linear least squares.
    """

    def __init__(self, stage, f, U, V, noise):
        self.stage, self.U, self.V, self.w = stage, U, V, 1.0 / noise
        self.z = np.exp(2j * np.pi * f / stage.fs_hz)
        names = _axis_modes(stage)
        self.m1 = [next(m for m in stage.modes if m.name == names[ax]) for ax in AXES]
        full, lam = _frf(stage, self.z)
        rest = [_frf(self._one(m), self.z) for m in self.m1]
        self.base = full - rest[0][0] - rest[1][0]
        keep = np.ones(lam.size, bool)
        for _, l1 in rest:                 # the first modes' poles move with theta; the others are fixed
            for p in l1:
                keep[np.argmin(np.abs(lam - p) + ~keep * 1e9)] = False
        self.fixed = np.column_stack([self.z / (self.z - p) for p in lam[keep]] + [self.z ** -j for j in range(4)])

    def _one(self, mode):
        return dataclasses.replace(self.stage, modes=(mode,), feedthrough=((0.0, 0.0), (0.0, 0.0)))

    def residual(self, theta) -> np.ndarray:
        s = np.exp(theta)
        P, cols = self.base.copy(), [self.fixed]
        for i, m in enumerate(self.m1):
            H, lam = _frf(self._one(dataclasses.replace(m, freq_hz=m.freq_hz * s[i], damping=m.damping * s[2 + i])), self.z)
            P += H
            cols.append(np.column_stack([self.z / (self.z - p) for p in lam]))
        P = P * s[None, None, 4:6]
        e = self.V - np.einsum("kab,kb->ka", P, self.U)
        B, out = np.hstack(cols), []
        for a in range(2):
            Bw, ew = B * self.w[:, a, None], e[:, a] * self.w[:, a]
            coef = np.linalg.lstsq(Bw, ew, rcond=None)[0]
            out.append(ew - Bw @ coef)
        r = np.concatenate(out)
        return np.concatenate([r.real, r.imag])


def fit_first_modes(log: Log, stage) -> tuple:
    """Return (theta, sigma, bins): fitted log-scales (f1 x, y, damping x, y, gain x, y), their 1-sigma, bins per axis."""
    f1 = min(m.freq_hz for m in stage.modes if m.name in _axis_modes(stage).values())
    f, U, V, noise, per_axis, dithered = _spectra(log, f1)
    fit = _Fit(stage, f, U, V, noise)
    cost = lambda t: float(np.sum(fit.residual(t) ** 2))  # noqa: E731
    start = min((np.array([a, a, 0, 0, 0, 0]) for a in np.log(np.linspace(0.7, 1.4, 15))), key=cost)
    # central differences: with the default forward ones the Jacobian is too coarse near a shifted mode and
    # the trust region crawls (yong2009 at f1 x1.05: 178 Jacobians, 5.4 s; central: 12, 1.5 s, the same f1 to 1e-5)
    sol = least_squares(fit.residual, start, x_scale=0.05, xtol=1e-7, jac="3-point",
                        bounds=(np.log([0.5, 0.5, 0.1, 0.1, 0.3, 0.3]), np.log([2, 2, 10, 10, 3, 3])))
    dof = max(sol.fun.size - sol.x.size, 1)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * (2.0 * sol.cost / dof)
        sigma = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        sigma = np.full(sol.x.size, np.inf)
    # an axis without the dither's tones is not resolved, however small the fit's own sigma: the other
    # bins (a raster's harmonics through the actuator's hysteresis) are not the linear response the fit
    # assumes (an undithered 64-line scan of the nominal yong2009 fitted f1 x0.75 with sigma 4e-7 %)
    for i, ok in enumerate(dithered):
        sigma[[i, 2 + i, 4 + i]] = sigma[[i, 2 + i, 4 + i]] if ok else np.inf
    return sol.x, sigma, per_axis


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
    if not math.isclose(log.fs_hz, stage.fs_hz, rel_tol=1e-6):
        raise ConfigError(f"{log.source}: sample rate {log.fs_hz:g} Hz; the design stage {stage.name} runs at {stage.fs_hz:g} Hz")
    edges = _f1_edges(stage, controller)
    if edges is None:
        raise DesignError(f"the controller's loop is unstable on the design stage {stage.name}: no f1 boundary")
    theta, sigma, per_axis = fit_first_modes(log, stage)
    bins = int(sum(per_axis))
    s = np.exp(theta)
    names = _axis_modes(stage)
    axes = {}
    for i, ax in enumerate(AXES):
        f_design = next(m.freq_hz for m in stage.modes if m.name == names[ax])
        margin = min(edges[1] - s[i], s[i] - edges[0]) * 100.0
        zeta = next(m.damping for m in stage.modes if m.name == names[ax]) * s[2 + i]
        axes[ax] = AxisDrift(ax, float(f_design * s[i]), float(f_design), float((s[i] - 1.0) * 100.0), float(margin),
                             float(zeta), float(s[4 + i]), sigma_percent=float(sigma[i] * 100.0), bins=per_axis[i])
    return DriftReport(axes=axes, boundary=edges, min_margin_percent=float(min_margin_percent),
                       stage_name=stage.name, bins=bins)
