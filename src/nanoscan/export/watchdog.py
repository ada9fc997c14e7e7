"""The watchdog of the exported C: a supervised step that trips a diverging loop to a safe state.

Each sample, after the controller's step (O(1): two counters per axis, no allocation, no libm):

- **saturation**: a leaky counter per output, +1 on a saturated sample, -1 otherwise (floor 0);
  it trips at ``sat_trip`` (2.5 ms: the simulator's supervision stops a loop that spends half of
  a 5 ms block saturated, ``nanoscan.sim``);
- **error envelope**: |e_j| = |r_j - v_j| above ``e_max_v[j]`` on ``env_trip`` consecutive samples.
  ``e_max_v`` = 2 x the nominal loop's peak |e| on the design raster (``scan_rate_hz``,
  ``scan_range_m``, every effect on, seed 0) + 6 x the error's noise sigma (the noise analysis:
  the closed loop's H2 response to the sensor noise and the DAC's quantization, ``nanoscan.noise``).
  With the drift monitor's drive dither on (the RT loop's ``--dither-mv``, at most
  ``drift.DITHER_RMS_V``) the loop runs with ``e_max_dither_v``: the same rule on the nominal
  raster with the dither added (the dither alone moves |e| to 3.5 x the scan's peak on X).

A trip latches a fault code (1/2: saturation x/y, 3/4: envelope x/y) read by ``P_fault`` and
cleared only by ``P_clear_fault`` (which also resets the controller's state). From the trip on,
``P_step`` returns ``P_EFAULT`` and drives the safe state: ``ramp`` (default) moves each output
linearly to 0 V over at most ``ramp_s`` (its magnitude never grows); ``hold`` switches bumplessly
(from the output at the trip) to the low-gain integral holding loop of ``nanoscan.track.holding``
(u += k_i T e, crossover 40 Hz on the stage's DC gain, clipped to the limits).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

import numpy as np

from nanoscan.errors import ArgumentError, ConfigError
from nanoscan.export.codegen import Generated, _lit, with_code_id
from nanoscan.formats import AXES
from nanoscan.noise.analysis import h2_sigma, noise_model
from nanoscan.robust.drift import DITHER_RMS_V, dither
from nanoscan.scan.raster_scan import lead_in, make_raster, run_scan
from nanoscan.sim.core import simulate
from nanoscan.sim.coeffs import discrete_frf

SAFE_STATES = ("ramp", "hold")
SAT_TRIP_S = 2.5e-3          # half of the simulator supervision's 5 ms block
ENV_TRIP_SAMPLES = 3         # consecutive samples beyond the envelope
RAMP_S = 5e-3                # ramp to zero; the issue's bound is 10 ms
HOLD_CROSSOVER_HZ = 40.0     # nanoscan.track.holding's default crossover
FAULT_NAMES = {0: "none", 1: "saturation x", 2: "saturation y", 3: "envelope x", 4: "envelope y"}


@dataclass(frozen=True)
class Watchdog:
    """Thresholds of the generated watchdog and where they come from (all in volts and samples)."""

    e_max_v: tuple
    sat_trip: int
    env_trip: int
    ramp_step_v: tuple
    ramp_samples: int
    safe_state: str
    hold_ki: tuple
    nominal_peak_v: tuple
    noise_sigma_v: tuple
    fs_hz: float
    e_max_dither_v: tuple = None
    dither_peak_v: tuple = None

    def lines(self) -> list:
        """Return the derivation, as comment lines."""
        return [f"e_max = 2 x nominal peak |e| + 6 sigma_noise: x 2 x {self.nominal_peak_v[0]:.4g} + 6 x "
                f"{self.noise_sigma_v[0]:.3g} = {self.e_max_v[0]:.4g} V, y 2 x {self.nominal_peak_v[1]:.4g} + 6 x "
                f"{self.noise_sigma_v[1]:.3g} = {self.e_max_v[1]:.4g} V",
                f"with the dither ({DITHER_RMS_V * 1e3:g} mV rms, --dither-mv): e_max = 2 x {self.dither_peak_v[0]:.4g} + 6 x "
                f"{self.noise_sigma_v[0]:.3g} = {self.e_max_dither_v[0]:.4g} V, y 2 x {self.dither_peak_v[1]:.4g} + 6 x "
                f"{self.noise_sigma_v[1]:.3g} = {self.e_max_dither_v[1]:.4g} V",
                f"sat_trip = {SAT_TRIP_S * 1e3:g} ms x fs = {self.sat_trip} samples (leaky count); env_trip = "
                f"{self.env_trip} consecutive samples",
                f"ramp: |u| falls by the larger limit / {self.ramp_samples} samples ({self.ramp_samples / self.fs_hz * 1e3:g} ms)"
                f" per sample; safe state {self.safe_state}"]


def _noise_sigma_v(stage, controller) -> np.ndarray:
    """Return the error's noise sigma per axis [V]: the loop's H2 response to white sensor noise and DAC LSB."""
    model = noise_model(stage, controller)
    sig = [stage.axes[a].sensor.noise_m_per_rthz * math.sqrt(stage.fs_hz / 2.0) / stage.sensor_gain(a) for a in AXES]
    q = stage.converters.lsb_v / math.sqrt(12.0)
    out = h2_sigma(model, np.array(sig + [q, q]))
    g = np.array([stage.sensor_gain(a) for a in AXES])
    return np.asarray(out[2:4]) / g                     # the reading y (noise included), in sensor volts


def _dither_peak_v(controller, stage, rate_hz: float, range_m: float, lines: int) -> np.ndarray:
    """Return the nominal loop's peak |e| per axis [V] on ``run_scan``'s raster with the drive dither added."""
    r = make_raster(range_m=range_m, lines=lines, rate_hz=rate_hz, fs_hz=stage.fs_hz)
    ref = np.vstack([lead_in(r.reference[0], stage.fs_hz, 0.05), r.reference])
    d = dither(ref.shape[0], stage.fs_hz, stage.modes_of("x")[0].freq_hz, rms_v=DITHER_RMS_V)
    sim = simulate(stage, ref, controller, seed=0, u_ff=d)
    g = np.array([stage.sensor_gain(a) for a in AXES])
    return np.max(np.abs(ref - sim.measured), axis=0) / g


def design_watchdog(controller, stage, u_min, u_max, *, safe_state: str = "ramp", e_max_v=None,
                    scan_rate_hz: float = 100.0, scan_range_m: float = 10e-6, lines: int = 16) -> Watchdog:
    """Return the :class:`Watchdog` of ``controller`` on ``stage`` (module docstring).

    Raises
    ------
    ConfigError
        A bad safe state, or an ``e_max_v`` the nominal loop already reaches (names the figure).
    """
    if safe_state not in SAFE_STATES:
        raise ConfigError(f"watchdog safe_state must be one of {', '.join(SAFE_STATES)}; got {safe_state!r}")
    res = run_scan(stage, controller, rate_hz=scan_rate_hz, lines=lines, range_m=scan_range_m, seed=0)
    g = np.array([stage.sensor_gain(a) for a in AXES])
    peak = np.max(np.abs(res.reference - res.measured), axis=0) / g
    sigma = _noise_sigma_v(stage, controller)
    floor = peak + 6.0 * sigma
    if e_max_v is None:
        e_max = 2.0 * peak + 6.0 * sigma
    else:
        e_max = np.broadcast_to(np.asarray(e_max_v, dtype=float), (2,))
        for j, ax in enumerate(AXES):
            if not e_max[j] > floor[j]:
                raise ConfigError(f"watchdog error limit {ax}: {e_max[j]:.4g} V; the nominal loop already reaches "
                                  f"{floor[j]:.4g} V (peak |e| {peak[j]:.4g} V on the {scan_rate_hz:g} Hz raster + "
                                  f"6 sigma noise {6 * sigma[j]:.3g} V)")
    dpeak = _dither_peak_v(controller, stage, scan_rate_hz, scan_range_m, lines)
    e_dither = np.maximum(e_max, 2.0 * dpeak + 6.0 * sigma)
    n_ramp = max(1, int(math.floor(RAMP_S * stage.fs_hz)))
    big = max(max(abs(x) for x in u_min), max(abs(x) for x in u_max))
    dc = discrete_frf(stage, [0.0])[0].real
    ki = tuple(2 * math.pi * HOLD_CROSSOVER_HZ / dc[j, j] for j in range(2))
    return Watchdog(e_max_v=tuple(float(x) for x in e_max), sat_trip=int(round(SAT_TRIP_S * stage.fs_hz)),
                    env_trip=ENV_TRIP_SAMPLES, ramp_step_v=(big / n_ramp, big / n_ramp), ramp_samples=n_ramp,
                    safe_state=safe_state, hold_ki=ki, nominal_peak_v=tuple(float(x) for x in peak),
                    noise_sigma_v=tuple(float(x) for x in sigma), fs_hz=float(stage.fs_hz),
                    e_max_dither_v=tuple(float(x) for x in e_dither), dither_peak_v=tuple(float(x) for x in dpeak))


def _c_header_part(PU: str, P: str, wd: Watchdog, L) -> list:
    return ([f"#define {PU}_WATCHDOG 1            /* the step is supervised: {P}_fault, {P}_clear_fault */",
             f"#define {PU}_EFAULT (-2)           /* {P}_step's return once the watchdog has tripped */",
             f"#define {PU}_FAULT_SAT_X 1", f"#define {PU}_FAULT_SAT_Y 2",
             f"#define {PU}_FAULT_ENV_X 3", f"#define {PU}_FAULT_ENV_Y 4",
             "/* Watchdog thresholds, derived at export (nanoscan.export.watchdog):"]
            + [f" *   {line}" for line in wd.lines()]
            + [f" * It trips within {PU}_WD_ENV_TRIP samples of |e| leaving its envelope, or {PU}_WD_SAT_TRIP samples",
               " * of an output held saturated; after a trip the drive magnitude never grows. */",
               f"#define {PU}_WD_E_MAX_X {L(wd.e_max_v[0])}   /* [V] error envelope */",
               f"#define {PU}_WD_E_MAX_Y {L(wd.e_max_v[1])}",
               f"#define {PU}_WD_E_MAX_DITHER_X {L(wd.e_max_dither_v[0])}   /* [V] the envelope with the dither on */",
               f"#define {PU}_WD_E_MAX_DITHER_Y {L(wd.e_max_dither_v[1])}",
               f"#define {PU}_WD_DITHER_RMS_V {_lit(DITHER_RMS_V, False)}   /* the largest dither it admits [V rms] */",
               f"#define {PU}_WD_SAT_TRIP {wd.sat_trip}", f"#define {PU}_WD_ENV_TRIP {wd.env_trip}",
               f"#define {PU}_WD_RAMP_STEP_X {L(wd.ramp_step_v[0])}   /* [V per sample] */",
               f"#define {PU}_WD_RAMP_STEP_Y {L(wd.ramp_step_v[1])}",
               f"#define {PU}_WD_RAMP_SAMPLES {wd.ramp_samples}   /* outputs at 0 V within this many samples */",
               f"#define {PU}_WD_HOLD {1 if wd.safe_state == 'hold' else 0}   /* safe state: 1 holding loop, 0 ramp */",
               f"#define {PU}_WD_HOLD_KIT_X {L(wd.hold_ki[0] / wd.fs_hz)}   /* k_i T of the holding loop */",
               f"#define {PU}_WD_HOLD_KIT_Y {L(wd.hold_ki[1] / wd.fs_hz)}"])


def _c_source_part(P: str, PU: str, T: str, L) -> list:
    z = L(0)
    return [
        "", "/* The watchdog (see the header): counters, the latch, the safe state. */",
        f"static int {P}_safe({P}_t *s, const {T} r[2], const {T} v[2], {T} u[2])", "{",
        "    int j;", "    for (j = 0; j < 2; j++) {",
        f"        if ({PU}_WD_HOLD) {{", f"            {T} h = s->wd_u[j] + s->wd_kit[j] * (r[j] - v[j]);",
        "            if (!(h == h)) h = s->wd_u[j];     /* a NaN input holds the drive */",
        "            h = h > s->u_max[j] ? s->u_max[j] : (h < s->u_min[j] ? s->u_min[j] : h);",
        "            s->wd_u[j] = h;", "        } else {",
        f"            {T} m = s->wd_u[j];",
        f"            if (m > s->wd_step[j]) m -= s->wd_step[j];",
        f"            else if (m < -s->wd_step[j]) m += s->wd_step[j];", f"            else m = {z};",
        "            s->wd_u[j] = m;", "        }", "        u[j] = s->wd_u[j];", "    }",
        f"    return {PU}_EFAULT;", "}", "",
        f"int {P}_step({P}_t *s, const {T} r[2], const {T} v[2], {T} u[2])", "{",
        "    int sat, j, fault = 0;",
        f"    if (s->wd_fault) return {P}_safe(s, r, v, u);",
        f"    sat = {P}_step_ctrl(s, r, v, u);", "    if (sat < 0) return sat;",
        "    for (j = 0; j < 2; j++) {",
        f"        const {T} e = r[j] - v[j], ae = e < {z} ? -e : e;",
        "        if (sat & (1 << j)) s->wd_sat[j]++;", "        else if (s->wd_sat[j] > 0) s->wd_sat[j]--;",
        "        s->wd_env[j] = ae > s->wd_e_max[j] ? s->wd_env[j] + 1 : 0;",
        f"        if (!fault && s->wd_sat[j] >= {PU}_WD_SAT_TRIP) fault = {PU}_FAULT_SAT_X + j;",
        f"        if (!fault && s->wd_env[j] >= {PU}_WD_ENV_TRIP) fault = {PU}_FAULT_ENV_X + j;", "    }",
        "    if (fault) {", "        s->wd_fault = fault;", "        s->wd_u[0] = u[0];", "        s->wd_u[1] = u[1];",
        "    }", "    return sat;", "}", "",
        f"int {P}_fault(const {P}_t *s)", "{", "    return s->wd_fault;", "}", "",
        f"static void {P}_wd_init({P}_t *s)", "{",
        "    int j;", "    s->wd_fault = 0;", "    for (j = 0; j < 2; j++) {",
        f"        s->wd_sat[j] = s->wd_env[j] = 0;", f"        s->wd_u[j] = {z};", "    }",
        f"    s->wd_e_max[0] = {PU}_WD_E_MAX_X;", f"    s->wd_e_max[1] = {PU}_WD_E_MAX_Y;",
        f"    s->wd_step[0] = {PU}_WD_RAMP_STEP_X;", f"    s->wd_step[1] = {PU}_WD_RAMP_STEP_Y;",
        f"    s->wd_kit[0] = {PU}_WD_HOLD_KIT_X;", f"    s->wd_kit[1] = {PU}_WD_HOLD_KIT_Y;", "}", "",
        f"void {P}_clear_fault({P}_t *s)", "{", f"    {P}_reset(s);", f"    {P}_wd_init(s);", "}"]


def _replace_once(text: str, old: str, new: str, what: str) -> str:
    if text.count(old) != 1:
        raise ArgumentError(f"generated {what} has no single {old.strip()[:40]!r} to attach the watchdog to")
    return text.replace(old, new, 1)


def add_watchdog(gen: Generated, wd: Watchdog) -> Generated:
    """Return ``gen`` with the watchdog (module docstring) wrapped around its step; a new code id."""
    P, PU = gen.prefix, gen.prefix.upper()
    T = "float" if gen.single else "double"
    L = lambda x: _lit(x, gen.single)  # noqa: E731
    header = re.sub(rf'#define {PU}_CODE_ID "[0-9a-f]+".*\n', "", gen.header)
    source = gen.source
    anchor = f"#define {PU}_ENONFINITE (-1)\n"
    header = _replace_once(header, anchor, anchor + "\n".join(_c_header_part(PU, P, wd, L)) + "\n", "header")
    fields = (f"    /* watchdog */\n    int wd_fault, wd_sat[2], wd_env[2];\n"
              f"    {T} wd_u[2], wd_e_max[2], wd_step[2], wd_kit[2];\n}} {P}_t;")
    header = _replace_once(header, f"}} {P}_t;", fields, "header")
    decl = f"int {P}_step({P}_t *s, const {T} r[2], const {T} v[2], {T} u[2]);\n"
    header = _replace_once(header, decl, decl + (
        f"/* The latched watchdog fault (0: none; {PU}_FAULT_*). */\nint {P}_fault(const {P}_t *s);\n"
        f"/* Clear the fault and the controller's state (the only way out of the safe state). */\n"
        f"void {P}_clear_fault({P}_t *s);\n"), "header")
    source = _replace_once(source, f"int {P}_step({P}_t *s, const {T} r[2]",
                           f"static int {P}_step_ctrl({P}_t *s, const {T} r[2]", "source")
    source = _replace_once(source, "\nvoid " + f"{P}_reset({P}_t *s)",
                           f"\nstatic void {P}_wd_init({P}_t *s);\n\nvoid {P}_reset({P}_t *s)", "source")
    source = _replace_once(source, f"    {P}_reset(s);\n}}\n", f"    {P}_reset(s);\n    {P}_wd_init(s);\n}}\n", "source")
    source = source.rstrip("\n") + "\n" + "\n".join(_c_source_part(P, PU, T, L)) + "\n"
    return with_code_id(replace(gen, header=header, source=source))


def reference_watchdog(wd: Watchdog, r, v, u, sat, u_min, u_max) -> tuple:
    """Return (u, ret, fault, trip_k): the supervised step's outputs over the unsupervised reference run.

    ``u``, ``sat``: the controller's own outputs and masks from reset (``export.reference``);
    after the trip the controller is not stepped, so the rows past it are replaced by the safe
    state. ``ret`` is what ``P_step`` returns (the mask, or -2 after the trip); ``trip_k`` the
    trip sample (None without one).
    """
    r, v = np.asarray(r, float), np.asarray(v, float)
    u, ret = np.array(u, dtype=float), np.array(sat, dtype=int)
    cnt_s, cnt_e, fault, trip = [0, 0], [0, 0], 0, None
    held = np.zeros(2)
    for k in range(u.shape[0]):
        if fault:
            for j in range(2):
                if wd.safe_state == "hold":
                    h = held[j] + wd.hold_ki[j] / wd.fs_hz * (r[k, j] - v[k, j])
                    held[j] = min(max(h, u_min[j]), u_max[j])
                else:
                    m, st = held[j], wd.ramp_step_v[j]
                    held[j] = m - st if m > st else (m + st if m < -st else 0.0)
            u[k], ret[k] = held, -2
            continue
        if ret[k] < 0:
            continue
        for j in range(2):
            cnt_s[j] = cnt_s[j] + 1 if ret[k] & (1 << j) else max(cnt_s[j] - 1, 0)
            cnt_e[j] = cnt_e[j] + 1 if abs(r[k, j] - v[k, j]) > wd.e_max_v[j] else 0
            if not fault and cnt_s[j] >= wd.sat_trip:
                fault = 1 + j
            if not fault and cnt_e[j] >= wd.env_trip:
                fault = 3 + j
        if fault:
            held, trip = u[k].copy(), k
    return u, ret, fault, trip
