"""Second-order-section form of the exported controller (``--form sos``), integrator separate.

Each nonzero SISO channel K_ji (e_i -> u_j) is written

    K_ji(z) = z^-d * S(z) * 1 / (1 - z^-1)^m

* ``S``: a cascade of biquads (Direct Form II transposed, a0 = 1) from the channel's
  zeros, its non-integrator poles and its gain (``scipy.signal.zpk2sos``, pairing
  "nearest"); the channel is first reduced to its controllable and observable modes
  using the modal realization, so no pole-zero pair cancels inside a section;
* ``1 / (1 - z^-1)^m``: the m integrator poles as accumulators ``y[k] = w[k-1] + x[k]``,
  last in the cascade, so conditional integration acts on the accumulators that feed the
  output directly: while the output is saturated and the last accumulator's input pushes
  it further, ``w`` holds;
* ``z^-d``: the pure delay of a strictly proper channel (d = poles - zeros).

Zeros are the finite generalized eigenvalues of the channel's Rosenbrock pencil (never
polynomial roots). This form is what CMSIS-DSP's biquad cascade and most DSP libraries
expect; it is more sensitive to float32 rounding near z = 1 than the modal delta form
(a biquad stores ``a1 = -(p1 + p2)``, ``a2 = p1 p2``), which stays the default.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.signal as sps

from nanoscan.errors import ArgumentError, DesignError
from nanoscan.export.codegen import (Generated, _Ctx, _ctx, _lit, _meta_lines, _nonfinite_guard, _saturate,
                                     with_code_id)
from nanoscan.export.realize import realize
from nanoscan.export.reference import ReferenceRun, check_inputs, sample_loop


@dataclass(frozen=True)
class SosChannel:
    """One SISO channel e_i -> u_j: biquads ``sos`` (k, 6), ``n_int`` accumulators, delay ``delay``."""

    out: int
    inp: int
    sos: np.ndarray
    n_int: int
    delay: int
    gain: float


@dataclass(frozen=True)
class SosRealization:
    """The channels of the controller in second-order sections, plus the direct term per output."""

    fs_hz: float
    channels: tuple
    mimo: bool
    antiwindup_hz: float
    meta: dict = field(default_factory=dict)
    tf_error64: float = 0.0   # max relative deviation of the sections' response from the design's, 1 Hz..0.475 fs
    tf_error32: float = 0.0   # the same with every coefficient rounded to float32

    @property
    def n_states(self) -> int:
        """Number of state variables (2 per biquad, 1 per accumulator and per delay)."""
        return sum(2 * c.sos.shape[0] + c.n_int + c.delay for c in self.channels)


def _channel_zpk(real, j, i):
    """Return (zeros, poles, gain, n_int) of channel (j, i) from the modal realization."""
    keep, poles = [], []
    # a block takes part in the channel when both its input and output couplings are
    # nonzero beyond rounding (the modal transform leaves ~1e-17 where the design has 0)
    weight = [np.linalg.norm(real.B[b.start:b.start + b.size, i]) * np.linalg.norm(real.C[j, b.start:b.start + b.size])
              for b in real.blocks]
    top = max(weight, default=0.0)
    for b, wb in zip(real.blocks, weight):
        if wb > 1e-14 * top and wb > 0:
            keep.extend(range(b.start, b.start + b.size))
            poles.extend(b.poles)
    keep = np.array(keep, dtype=int)
    A = real.A[np.ix_(keep, keep)] if keep.size else np.zeros((0, 0))
    B = real.B[keep, i:i + 1]
    C = real.C[j:j + 1, keep]
    D = real.D[j, i]
    n = keep.size
    if n == 0:
        return np.zeros(0), np.zeros(0), float(D), 0, (A, B, C, D)
    M = np.block([[A, B], [C, np.array([[D]])]])
    N = np.zeros_like(M)
    N[:n, :n] = np.eye(n)
    w = sla.eigvals(M, N)
    zeros = w[np.isfinite(w) & (np.abs(w) < 1e8)]
    zeros = np.where(np.abs(zeros.imag) <= 1e-12 * np.maximum(1, np.abs(zeros)), zeros.real + 0j, zeros)
    # cancel pole-zero pairs that coincide to rounding: modes of a shared block that this
    # channel neither excites nor sees (2x2 designs), which would otherwise become sections
    poles = list(poles)
    zl = list(zeros)
    kept_p = []
    for p in poles:
        d = [abs(z - p) for z in zl]
        if d and min(d) <= 1e-7 * max(1.0, abs(p)):
            zl.pop(int(np.argmin(d)))
        else:
            kept_p.append(p)
    return np.array(zl, dtype=complex), np.array(kept_p, dtype=complex), None, 0, (A, B, C, D)


def _h(A, B, C, D, z):
    n = A.shape[0]
    return (C @ np.linalg.solve(z * np.eye(n) - A, B))[0, 0] + D if n else D


def _channel_gain(abcd, zeros, poles, j, i) -> float:
    """Return the real gain k of K_ji = k prod(z - zeros) / prod(z - poles), matched away from both."""
    for z0 in (np.exp(1j * 2.0), -1.0 + 0j, np.exp(1j * 1.0), np.exp(1j * 2.8)):
        den = np.prod(z0 - poles)
        num = np.prod(z0 - zeros) if zeros.size else 1.0
        if abs(num) > 1e-12 and abs(den) > 1e-12:
            break
    k = _h(*abcd, z0) * den / num
    if abs(k.imag) > 1e-6 * abs(k):
        raise DesignError(f"channel u{'xy'[j]}/e{'xy'[i]}: complex gain {k:.3g} (zeros not in conjugate pairs)")
    return float(k.real)


def realize_sos(ctrl, *, antiwindup_hz: float = 10.0) -> SosRealization:
    """Return the ``SosRealization`` of a per-axis ``nanoscan.formats.Controller``.

    Parameters
    ----------
    ctrl : nanoscan.formats.Controller
        Discrete per-axis (x, y) controller.
    antiwindup_hz : float
        As ``realize`` [Hz].

    Returns
    -------
    SosRealization
        The channels' sections, accumulators and delays, with the float64/float32 deviation of
        their response from the design's.

    Raises
    ------
    ValueError
        A 2x2 controller (see below).
    DesignError
        A channel's zeros are not in conjugate pairs or it is improper.

    A 2x2 controller is refused: its four channels share modes, and splitting them into
    SISO cascades needs pole-zero cancellations that cost ~1e-9 relative accuracy (measured);
    the modal form (``--form ss``) has no such step.
    """
    if ctrl.is_mimo:
        raise ArgumentError("--form sos supports per-axis (x, y) controllers only; a 2x2 controller's channels "
                         "share modes: use --form ss")
    real = realize(ctrl, antiwindup_hz=antiwindup_hz)
    pairs = [(0, 0), (1, 1)] + ([(0, 1), (1, 0)] if real.mimo else [])
    chans = []
    # channel sizes on a frequency grid (off z = 1): a channel zero up to rounding is left out
    zgrid = np.exp(1j * np.linspace(0.05, 3.1, 16))
    An = real.A
    size = {}
    for j, i in pairs:
        size[(j, i)] = max(abs(_h(An, real.B[:, i:i + 1], real.C[j:j + 1], real.D[j, i], z)) for z in zgrid)
    top = max(size.values())
    for j, i in pairs:
        if size[(j, i)] <= 1e-12 * top:
            continue
        zeros, poles, k0, n_int, (A, B, C, D) = _channel_zpk(real, j, i)
        if poles.size == 0:
            if k0:
                chans.append(SosChannel(j, i, np.array([[k0, 0, 0, 1, 0, 0]], float), 0, 0, float(k0)))
            continue
        # the accumulators are the exact integrators (stored at z = 1); every other pole,
        # slow or not, goes into the biquads
        integ = np.array([p == 1.0 for p in poles])
        rest = poles[~integ]
        k = _channel_gain((A, B, C, D), zeros, poles, j, i)
        d = poles.size - zeros.size
        if d < 0:
            raise DesignError(f"channel u{'xy'[j]}/e{'xy'[i]} has more zeros than poles (improper)")
        if rest.size == 0 and zeros.size == 0:
            sos = np.array([[k, 0.0, 0.0, 1.0, 0.0, 0.0]])
        else:
            sos = sps.zpk2sos(zeros, rest, k, pairing="nearest")
        # zpk2sos pads to equal length with roots at the origin: S = R z^(len(rest) - len(zeros)),
        # so K = S z^-(len(rest) - len(zeros)) z^-m / (1 - z^-1)^m = S z^-d / (1 - z^-1)^m
        chans.append(SosChannel(out=j, inp=i, sos=np.asarray(sos, float), n_int=int(integ.sum()), delay=int(d),
                                gain=k))
        for name, M in (("sos", sos),):
            if not np.all(np.isfinite(M)):
                raise DesignError(f"channel u{'xy'[j]}/e{'xy'[i]}: non-finite {name} coefficient")
    out = SosRealization(fs_hz=real.fs_hz, channels=tuple(chans), mimo=real.mimo, antiwindup_hz=antiwindup_hz,
                         meta=dict(ctrl.meta))
    e64, e32 = _tf_errors(out, real)
    return SosRealization(fs_hz=out.fs_hz, channels=out.channels, mimo=out.mimo, antiwindup_hz=antiwindup_hz,
                          meta=out.meta, tf_error64=e64, tf_error32=e32)


def sos_response(ch: SosChannel, z: np.ndarray, single: bool = False) -> np.ndarray:
    """Return the channel's frequency response at points z (coefficients rounded to float32 if ``single``)."""
    sos = ch.sos.astype(np.float32).astype(float) if single else ch.sos
    zi = 1.0 / z
    H = np.ones_like(z, dtype=complex)
    for b0, b1, b2, _, a1, a2 in sos:
        H *= (b0 + b1 * zi + b2 * zi**2) / (1 + a1 * zi + a2 * zi**2)
    return H * zi**ch.delay / (1 - zi) ** ch.n_int


def _tf_errors(sreal: SosRealization, real) -> tuple:
    """Return the (float64, float32) max relative response deviation of the sections from the design."""
    f = np.geomspace(1.0, 0.475 * real.fs_hz, 300)
    z = np.exp(2j * np.pi * f / real.fs_hz)
    worst64 = worst32 = 0.0
    for ch in sreal.channels:
        H = np.array([_h(real.A, real.B[:, ch.inp:ch.inp + 1], real.C[ch.out:ch.out + 1], real.D[ch.out, ch.inp], zk)
                      for zk in z])
        scale = np.abs(H).max()
        if scale == 0:
            continue
        worst64 = max(worst64, float(np.abs(sos_response(ch, z) - H).max() / scale))
        worst32 = max(worst32, float(np.abs(sos_response(ch, z, True) - H).max() / scale))
    return worst64, worst32


def run_sos_reference(real: SosRealization, r, v, u_min, u_max) -> ReferenceRun:
    """Return the ``ReferenceRun`` of the generated SOS step modelled in float64 Python.

    Parameters
    ----------
    real : SosRealization
        The channels in second-order sections.
    r, v : array_like, shape (N, 2)
        Reference and sensor readings [V].
    u_min, u_max : sequence of 2 floats
        Output limits [V] (``-inf``/``inf`` for none).

    Returns
    -------
    ReferenceRun
        Outputs and saturation masks (``x`` is empty: the state is spread over the sections).
    """
    r, v = check_inputs(r, v)
    st = [np.zeros((c.sos.shape[0], 2)) for c in real.channels]
    acc = [np.zeros(c.n_int) for c in real.channels]
    dl = [np.zeros(c.delay) for c in real.channels]
    pending = []

    def output(e):
        y = np.zeros(2)
        pending.clear()
        for ci, c in enumerate(real.channels):
            x = e[c.inp]
            if c.delay:
                xd = dl[ci][-1]
                dl[ci][1:] = dl[ci][:-1]
                dl[ci][0] = x
                x = xd
            for q, (b0, b1, b2, _, a1, a2) in enumerate(c.sos):
                s1, s2 = st[ci][q]
                yq = b0 * x + s1
                st[ci][q] = (b1 * x - a1 * yq + s2, b2 * x - a2 * yq)
                x = yq
            # accumulators without delay: y[k] = w[k-1] + x[k]; w[k] = y[k] unless held
            incs = []
            for m in range(c.n_int):
                incs.append(x)
                x = acc[ci][m] + x
            pending.append((ci, incs))
            y[c.out] += x
        return y

    def update(e, direction):
        for ci, incs in pending:
            if not incs:
                continue
            c = real.channels[ci]
            last = incs[-1]
            hold = (direction[c.out] > 0 and last > 0) or (direction[c.out] < 0 and last < 0)
            if not hold:
                acc[ci] += np.array(incs)

    U, S = sample_loop(r, v, u_min, u_max, output, update)
    return ReferenceRun(u=U, sat=S, x=np.zeros(0))


def generate_sos(real: SosRealization, prefix: str, *, single: bool, u_min, u_max, sensor_gain_m_per_v=(None, None),
                 source_name: str = "controller.json") -> Generated:
    """Return the ``Generated`` C sources of the second-order-section realization ``real``.

    Parameters
    ----------
    real : SosRealization
        The channels in second-order sections (``realize_sos``).
    prefix : str
        C identifier prefix of every exported name.
    single : bool
        True: float32 arithmetic and API; False: float64.
    u_min, u_max : sequence of 2 floats
        Output saturation limits [V] per axis.
    sensor_gain_m_per_v : pair of float or None
        Sensor gains [m/V], written to the header.
    source_name : str
        The controller file named in the header.

    Returns
    -------
    Generated
        The header and source texts.

    Raises
    ------
    ValueError
        A bad prefix or a non-finite coefficient.
    """
    cx = _ctx(prefix, single)
    header = "\n".join(_sos_header_doc(real, cx, u_min, u_max, sensor_gain_m_per_v, source_name)
                       + _sos_header_api(real, cx, sensor_gain_m_per_v))
    c = _sos_tables_init(real, cx, u_min, u_max) + _sos_step(real, cx)
    return with_code_id(Generated(prefix=cx.P, header=header, source="\n".join(c) + "\n", single=single, form="sos"))


def _sizes(real: SosRealization) -> tuple:
    """Return (biquads, accumulators, delay samples) over all channels."""
    return (sum(c.sos.shape[0] for c in real.channels), sum(c.n_int for c in real.channels),
            sum(c.delay for c in real.channels))


def _sos_header_doc(real, cx: _Ctx, u_min, u_max, sensor_gain_m_per_v, source_name) -> list:
    """Return the header's opening comment: rate, realization, record, equations, channels."""
    P, PU, fs_hz = cx.P, cx.PU, real.fs_hz
    nsec, nacc, ndl = _sizes(real)
    gx, gy = sensor_gain_m_per_v
    h = [f"/* {P}.h: discrete {'2x2 (MIMO)' if real.mimo else 'per-axis SISO'} controller for an XY nanopositioner,",
         f" * generated by `nanoscan export-c --form sos` from {source_name}. Do not edit: regenerate.",
         " *",
         f" * Sample rate {fs_hz:.10g} Hz (dt = {1e6 / fs_hz:.10g} us). Arithmetic: {'float32' if cx.single else 'float64'}.",
         " * Realization: per channel e_i -> u_j, z^-d * (biquad cascade, Direct Form II transposed)",
         " *   * 1/(1 - z^-1)^m (integrators as accumulators, last); "
         f"{nsec} biquads, {nacc} accumulators, {ndl} delays.",
         " *", " * Design record:"]
    h += [f" *   {line}" for line in _meta_lines(real.meta)]
    gtxt = "" if gx is None else f" (position [m] / sensor gain: x {gx:.6g} m/V, y {gy:.6g} m/V)"
    h += [" *", " * Signals (volts): r[2] reference in sensor volts" + gtxt + ", v[2] sensor readings,",
          " *   u[2] amplifier-input drives.", " *"] + _SOS_EQUATIONS
    for c in real.channels:
        h.append(f" *   u_{'xy'[c.out]} <- e_{'xy'[c.inp]}: {c.sos.shape[0]} biquads, {c.n_int} integrator(s), "
                 f"delay {c.delay}, gain {c.gain:.6g}")
    h.append(f" * Output limits [V]: u_x in [{u_min[0]:.6g}, {u_max[0]:.6g}], u_y in [{u_min[1]:.6g}, {u_max[1]:.6g}].")
    if cx.single:
        h += [" *", " * float32: biquads near z = 1 are sensitive to coefficient rounding (a1 = -(p1 + p2));",
              " *   prefer --form ss (modal delta form) when the controller has slow poles. The",
              " *   accumulators use compensated (Kahan) summation: compile WITHOUT -ffast-math."]
    h += [" *", f" * Usage: {P}_t c; {P}_init(&c); every sample: {P}_step(&c, r, v, u); returns the mask of",
          f" *   saturated outputs (1: u_x, 2: u_y) or {PU}_ENONFINITE (u = 0 clipped, state kept).", " */"]
    return h


_SOS_EQUATIONS = [
    " * Difference equations, sample k, for each channel (x = e_i = r_i - v_i):",
    " *   delay:      x <- x[k - d]",
    " *   biquad q:   y = b0 x + s1;  s1 = b1 x - a1 y + s2;  s2 = b2 x - a2 y;  x <- y",
    " *   accumulator: y = w + x (w: sum of past inputs);  x <- y",
    " *   u_j += x over the channels of output j;  u = min(max(u, u_min), u_max)",
    " *   anti-windup (conditional integration): w += (accumulator input) unless output j is",
    " *   saturated and the last accumulator's input pushes it further (then w holds).",
    " *", " * Channels:",
]


def _sos_header_api(real, cx: _Ctx, sensor_gain_m_per_v) -> list:
    """Return the header's declarations: constants, the struct and the four functions."""
    P, PU, T = cx.P, cx.PU, cx.T
    nsec, nacc, ndl = _sizes(real)
    gx, gy = sensor_gain_m_per_v
    h = [f"#ifndef {PU}_H", f"#define {PU}_H", "", "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
         f"#define {PU}_NSEC {nsec}", f"#define {PU}_NACC {nacc}", f"#define {PU}_NDELAY {ndl}",
         f"#define {PU}_NX {2 * nsec + nacc + ndl}            /* state variables */",
         f"#define {PU}_FS_HZ {_lit(real.fs_hz, False)}", f"#define {PU}_SINGLE {1 if cx.single else 0}",
         f"#define {PU}_ENONFINITE (-1)"]
    if gx is not None:
        h += [f"#define {PU}_SENSOR_GAIN_X_M_PER_V {_lit(gx, False)}",
              f"#define {PU}_SENSOR_GAIN_Y_M_PER_V {_lit(gy, False)}"]
    h += ["", f"typedef {T} {P}_real_t;", "", "typedef struct {",
          f"    {T} sos[{max(nsec, 1)}][5];   /* b0 b1 b2 a1 a2 per biquad (a0 = 1) */",
          f"    {T} u_min[2];", f"    {T} u_max[2];",
          f"    {T} s[{max(nsec, 1)}][2];     /* biquad states */",
          f"    {T} w[{max(nacc, 1)}];        /* accumulators */"]
    if cx.single:
        h.append(f"    {T} wc[{max(nacc, 1)}];       /* accumulator compensation */")
    h += [f"    {T} dl[{max(ndl, 1)}];       /* delay lines */", f"}} {P}_t;", "",
          f"void {P}_init({P}_t *s);", f"void {P}_reset({P}_t *s);",
          f"/* Load the state: x = [s (2 per biquad), w (accumulators), dl (delays)], {PU}_NX values. */",
          f"int {P}_set_state({P}_t *s, const {T} x[]);",
          f"int {P}_step({P}_t *s, const {T} r[2], const {T} v[2], {T} u[2]);", "",
          "#ifdef __cplusplus", "}", "#endif", "", f"#endif /* {PU}_H */", ""]
    return h


def _sos_tables_init(real, cx: _Ctx, u_min, u_max) -> list:
    """Return the source's opening, the coefficient table, ``_reset``, ``_init`` and ``_set_state``."""
    P, PU, T, L = cx.P, cx.PU, cx.T, cx.lit
    nsec, nacc, ndl = _sizes(real)
    wc = f" s->wc[i] = {L(0)};" if cx.single else ""
    c = [f"/* {P}.c: generated by `nanoscan export-c --form sos`; see {P}.h. */", f'#include "{P}.h"', "",
         "#include <math.h>", ""]
    if cx.single:
        c += ["#if defined(__FAST_MATH__)",
              '#error "compensated summation needs IEEE arithmetic: do not compile with -ffast-math"', "#endif", ""]
    rows = [f"    {{{L(q[0])}, {L(q[1])}, {L(q[2])}, {L(q[4])}, {L(q[5])}}}" for ch in real.channels for q in ch.sos]
    c += [f"static const {T} {P}_sos0[{max(nsec, 1)}][5] = {{", ",\n".join(rows) if rows else f"    {{{L(0)}}}", "};", ""]
    c += [f"void {P}_reset({P}_t *s)", "{", "    int i;",
          f"    for (i = 0; i < {max(nsec, 1)}; i++) s->s[i][0] = s->s[i][1] = {L(0)};",
          f"    for (i = 0; i < {max(nacc, 1)}; i++) {{ s->w[i] = {L(0)};" + wc + " }",
          f"    for (i = 0; i < {max(ndl, 1)}; i++) s->dl[i] = {L(0)};", "}", "",
          f"void {P}_init({P}_t *s)", "{", "    int i, j;",
          f"    for (i = 0; i < {max(nsec, 1)}; i++) for (j = 0; j < 5; j++) s->sos[i][j] = {P}_sos0[i][j];"]
    for j in range(2):
        c += [f"    s->u_min[{j}] = {L(u_min[j])};", f"    s->u_max[{j}] = {L(u_max[j])};"]
    c += [f"    {P}_reset(s);", "}", "",
          f"int {P}_set_state({P}_t *s, const {T} x[])", "{", "    int i;",
          f"    for (i = 0; i < {PU}_NX; i++) if (!isfinite(x[i])) return {PU}_ENONFINITE;",
          f"    for (i = 0; i < {nsec}; i++) {{ s->s[i][0] = x[2 * i]; s->s[i][1] = x[2 * i + 1]; }}",
          f"    for (i = 0; i < {nacc}; i++) {{ s->w[i] = x[{2 * nsec} + i];" + wc + " }",
          f"    for (i = 0; i < {ndl}; i++) s->dl[i] = x[{2 * nsec + nacc} + i];", "    return 0;", "}", ""]
    return c


def _sos_step(real, cx: _Ctx) -> list:
    """Return ``_step``: every channel's cascade, saturation, then the accumulators' anti-windup."""
    P, T, L = cx.P, cx.T, cx.lit
    c = [f"int {P}_step({P}_t *s, const {T} r[2], const {T} v[2], {T} u[2])", "{",
         f"    const {T} e0 = r[0] - v[0], e1 = r[1] - v[1];",
         f"    {T} y0 = {L(0)}, y1 = {L(0)}, x, y;",
         "    int sat = 0, dir0 = 0, dir1 = 0;"]
    for ci, ch in enumerate(real.channels):
        if ch.n_int:
            c.append(f"    {T} " + ", ".join(f"inc{ci}_{m}" for m in range(ch.n_int)) + ";")
    c += _nonfinite_guard(cx)
    acc_incs = []
    qoff = aoff = doff = 0
    for ci, ch in enumerate(real.channels):
        c += _sos_channel(ch, ci, qoff, aoff, doff)
        acc_incs.append((ci, ch, aoff))
        qoff += ch.sos.shape[0]
        aoff += ch.n_int
        doff += ch.delay
    for j in range(2):
        c += _saturate(j)
    for ci, ch, a0 in acc_incs:
        c += _sos_accumulate(cx, ch, ci, a0)
    return c + ["    (void)dir0;", "    (void)dir1;", "    (void)x;", "    (void)y;", "    return sat;", "}"]


def _sos_channel(ch: SosChannel, ci: int, qoff: int, aoff: int, doff: int) -> list:
    """Return one channel's delay line, biquads and accumulator inputs, adding into its output."""
    c = [f"    /* channel u_{'xy'[ch.out]} <- e_{'xy'[ch.inp]} */", f"    x = e{ch.inp};"]
    if ch.delay:
        c.append(f"    y = s->dl[{doff + ch.delay - 1}];")
        for m in range(ch.delay - 1, 0, -1):
            c.append(f"    s->dl[{doff + m}] = s->dl[{doff + m - 1}];")
        c += [f"    s->dl[{doff}] = x;", "    x = y;"]
    for q in range(ch.sos.shape[0]):
        k = qoff + q
        c += [f"    y = s->sos[{k}][0] * x + s->s[{k}][0];",
              f"    s->s[{k}][0] = s->sos[{k}][1] * x - s->sos[{k}][3] * y + s->s[{k}][1];",
              f"    s->s[{k}][1] = s->sos[{k}][2] * x - s->sos[{k}][4] * y;",
              "    x = y;"]
    for m in range(ch.n_int):
        c += [f"    inc{ci}_{m} = x;", f"    x = s->w[{aoff + m}] + x;"]
    return c + [f"    y{ch.out} += x;"]


def _sos_accumulate(cx: _Ctx, ch: SosChannel, ci: int, a0: int) -> list:
    """Return the accumulator updates of one channel, held while they push a saturated output."""
    if not ch.n_int:
        return []
    T, L = cx.T, cx.lit
    last = f"inc{ci}_{ch.n_int - 1}"
    d = f"dir{ch.out}"
    c = [f"    if (!(({d} > 0 && {last} > {L(0)}) || ({d} < 0 && {last} < {L(0)}))) {{  /* anti-windup */"]
    for m in range(ch.n_int):
        if cx.single:
            c += ["        {", f"            const {T} yk = inc{ci}_{m} - s->wc[{a0 + m}];",
                  f"            const {T} t = s->w[{a0 + m}] + yk;",
                  f"            s->wc[{a0 + m}] = (t - s->w[{a0 + m}]) - yk;", f"            s->w[{a0 + m}] = t;", "        }"]
        else:
            c.append(f"        s->w[{a0 + m}] += inc{ci}_{m};")
    return c + ["    }"]


