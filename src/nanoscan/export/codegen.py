"""C99 code generation for a ``Realization``: ``NAME.h`` and ``NAME.c``.

The generated code is allocation free, has no global mutable state (the caller owns the
``NAME_t`` struct), and follows the CMSIS-DSP manner: ``NAME_init`` loads the
coefficients and clears the state, ``NAME_reset`` clears the state, ``NAME_set_state``
loads a state, ``NAME_step`` runs one sample. The step is straight-line code (unrolled
over the modal blocks, structural zeros skipped), so its cost is O(n) and a compiler
can schedule it freely; the coefficients live in the struct so they can be inspected or
retuned at run time.
"""
from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass, replace

import numpy as np

from nanoscan.formats.c_names import check_c_prefix
from nanoscan.errors import ArgumentError


def _lit(x: float, single: bool) -> str:
    """Return a C literal that round-trips ``x`` (to float32 when ``single``)."""
    x = float(x)
    if not math.isfinite(x):
        raise ArgumentError(f"coefficient must be finite; got {x!r}")
    if single:
        s = repr(float(np.float32(x)))
        if "e" not in s and "." not in s and "inf" not in s:
            s += ".0"
        return s + "f"
    s = repr(x)
    if "e" not in s and "." not in s:
        s += ".0"
    return s


@dataclass(frozen=True)
class Generated:
    """The generated sources: ``header`` (NAME.h) and ``source`` (NAME.c) texts."""

    prefix: str
    header: str
    source: str
    single: bool
    form: str


def with_code_id(gen: Generated) -> Generated:
    """Return ``gen`` with ``#define PREFIX_CODE_ID "<16 hex digits>"`` in its header.

    The identity is a SHA-256 of the header and source texts without it: the exported test
    vectors carry it, and the generated checker refuses vectors written for other code.
    """
    digest = hashlib.sha256((gen.header + "\0" + gen.source).encode("utf-8")).hexdigest()[:16]
    PU = gen.prefix.upper()
    anchor = f"#define {PU}_ENONFINITE (-1)\n"
    if anchor not in gen.header:
        raise ArgumentError(f"generated header of {gen.prefix} has no {PU}_ENONFINITE line to put the code id after")
    line = f'#define {PU}_CODE_ID "{digest}"   /* identity of this code; the test vectors name it */\n'
    return replace(gen, header=gen.header.replace(anchor, anchor + line, 1))


def code_id(gen: Generated) -> str:
    """Return the ``PREFIX_CODE_ID`` string of a header made by ``with_code_id``."""
    m = re.search(rf'#define {gen.prefix.upper()}_CODE_ID "([0-9a-f]+)"', gen.header)
    if not m:
        raise ArgumentError(f"generated header of {gen.prefix} has no code id")
    return m.group(1)


_RECORD_KEYS = ["method", "gamma", "gamma_opt", "achieved_norm", "margins", "gain_margin_db", "phase_margin_deg",
                "delay_margin_s", "bandwidth_hz", "bandwidth", "s_bandwidth_hz", "t_bandwidth_hz", "s_peak_db",
                "t_peak_db", "controller_order", "weights", "design", "source"]


def _fmt_meta(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt_meta(x)}" for k, x in v.items()) + "}"
    return str(v)


def _meta_lines(meta: dict) -> list:
    """Return header lines of the design record: the known figures first, per axis when nested."""
    lines = []

    def add(prefix, d, only_known):
        items = []
        keys = _RECORD_KEYS + ([] if only_known else sorted(d))
        seen = set()
        for k in keys:
            if k in d and k not in seen and not (k in ("x", "y", "xy") and isinstance(d[k], dict)):
                seen.add(k)
                if isinstance(d[k], (list, dict)) and k not in _RECORD_KEYS:
                    continue                      # bulky sub-records (loops, riccati...) stay in the JSON
                items.append(f"{k} = {_fmt_meta(d[k])}".replace("*/", "* /"))
        cur = prefix
        for it in items:
            it = it if len(it) < 150 else it[:147] + "..."
            if len(cur) + len(it) + 2 > 100 and cur.strip() != prefix.strip():
                lines.append(cur.rstrip(", "))
                cur = " " * len(prefix)
            cur += it + ", "
        if cur.strip():
            lines.append(cur.rstrip(", "))
    add("", meta, False)
    for ax in ("x", "y", "xy"):
        if isinstance(meta.get(ax), dict):
            add(f"{ax}: ", meta[ax], True)
    return lines or ["(no design record in the controller file)"]


@dataclass(frozen=True)
class _Ctx:
    """What every part of the generated text needs: names, the C type, the literal writer."""

    P: str          # prefix
    PU: str         # PREFIX
    T: str          # C type
    single: bool

    def lit(self, x) -> str:
        """Return the C literal of ``x`` in this build's precision."""
        return _lit(x, self.single)


def _ctx(prefix: str, single: bool) -> _Ctx:
    check_c_prefix(prefix)
    return _Ctx(P=prefix, PU=prefix.upper(), T="float" if single else "double", single=single)


@dataclass(frozen=True)
class _Structure:
    """The structural nonzeros of B, C, D and the packed Ad entries of a ``Realization``."""

    b: np.ndarray       # (n, 2) bool
    c: np.ndarray       # (2, n) bool
    d: np.ndarray       # (2, 2) bool
    ad_off: list        # offset of each block's entries in ``packed``
    packed: list        # Ad block by block, row-major within a block


def _structure(real) -> _Structure:
    """Return the ``_Structure`` of ``real``; raise ValueError on a non-finite coefficient."""
    for name in ("Ad", "B", "C", "D"):
        if not np.all(np.isfinite(getattr(real, name))):
            raise ArgumentError(f"realization {name} has a non-finite coefficient")
    struct_b = np.abs(real.B) > 0
    struct_c = np.abs(real.C) > 0
    struct_d = np.ones((2, 2), bool) if real.mimo else np.eye(2, dtype=bool)
    if not real.mimo:
        for b in real.blocks:
            j = 0 if b.axis == "x" else 1
            for i in range(b.start, b.start + b.size):
                struct_b[i, j] = True
                struct_c[j, i] = True
    ad_off, packed = [], []
    for b in real.blocks:
        ad_off.append(len(packed))
        for r in range(b.size):
            for c in range(b.size):
                packed.append(real.Ad[b.start + r, b.start + c])
    return _Structure(b=struct_b, c=struct_c, d=struct_d, ad_off=ad_off, packed=packed)


def generate_ss(real, prefix: str, *, single: bool, u_min, u_max, sensor_gain_m_per_v=(None, None),
                source_name: str = "controller.json", error_bound=None) -> Generated:
    """Return the ``Generated`` C sources of the modal delta-form realization ``real``.

    Parameters
    ----------
    real : Realization
        The modal delta-form realization (``nanoscan.export.realize``).
    prefix : str
        C identifier prefix of every exported name.
    single : bool
        True: float32 arithmetic and API, compensated state accumulation; False: float64.
    u_min, u_max : sequence of 2 floats
        Output saturation limits [V] per axis.
    sensor_gain_m_per_v : pair of float or None
        Sensor gains [m/V], written to the header so users can convert a position reference
        to sensor volts.
    source_name : str
        The controller file named in the header.
    error_bound : FloatErrorBound or None
        Printed in the header (float32 only).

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
    st = _structure(real)
    header = "\n".join(_ss_header_doc(real, cx, u_min, u_max, sensor_gain_m_per_v, source_name, error_bound)
                       + _ss_header_api(real, cx, st, sensor_gain_m_per_v)) + "\n"
    c = _ss_tables(real, cx, st) + _ss_init(real, cx, st, u_min, u_max) + _ss_step(real, cx, st)
    return with_code_id(Generated(prefix=cx.P, header=header, source="\n".join(c) + "\n", single=single, form="ss"))


def _ss_header_doc(real, cx: _Ctx, u_min, u_max, sensor_gain_m_per_v, source_name, error_bound) -> list:
    """Return the header's opening comment: rate, realization, record, signals, equations, blocks."""
    P, PU, fs_hz, n = cx.P, cx.PU, real.fs_hz, real.n
    h = [f"/* {P}.h: discrete {'2x2 (MIMO)' if real.mimo else 'per-axis SISO'} controller for an XY nanopositioner,",
         f" * generated by `nanoscan export-c` from {source_name}. Do not edit: regenerate.",
         " *",
         f" * Sample rate {fs_hz:.10g} Hz (dt = {1e6 / fs_hz:.10g} us). Arithmetic: "
         f"{'float32 (IEEE single)' if cx.single else 'float64 (IEEE double)'}.",
         f" * Realization: block-diagonal (modal) state space in delta form, {n} states, basis {real.basis},",
         f" *   condition number of the transformation from the design's coordinates {real.cond_T:.3g}.",
         " *",
         " * Design record:"]
    h += [f" *   {line}" for line in _meta_lines(real.meta)]
    gx, gy = sensor_gain_m_per_v
    gtxt = "" if gx is None else f" (position [m] / sensor gain: x {gx:.6g} m/V, y {gy:.6g} m/V)"
    acc = "compensated (Kahan) summation, xc[] holds the rounding residue" if cx.single else "plain addition"
    h += [" *", " * Signals (all in volts):",
          f" *   r[2]  reference expressed in sensor volts{gtxt}",
          " *   v[2]  sensor (ADC) readings; u[2] amplifier-input (DAC) drives",
          " *"] + _SS_EQUATIONS + [f" *   x[k+1]   = x[k] + dx[k]                 ({acc})", " *",
                                   " * Blocks (poles of the controller):"]
    h += [f" *   states {b.start}..{b.start + b.size - 1}: {b.describe(fs_hz)}" for b in real.blocks]
    if not real.blocks:
        h.append(" *   (none: a static gain)")
    h += [f" * Anti-windup set: the integrators and the real poles below {real.antiwindup_hz:g} Hz (they wind up like",
          " *   integrators within a saturation of a few ms).",
          f" * Output limits [V]: u_x in [{u_min[0]:.6g}, {u_max[0]:.6g}], u_y in [{u_min[1]:.6g}, {u_max[1]:.6g}]."]
    if cx.single:
        h += _SS_FLOAT32_NOTE + ([f" *   {line}" for line in error_bound.lines()] if error_bound is not None else [])
    h += [" *", f" * Usage: {P}_t c; {P}_init(&c); every sample: {P}_step(&c, r, v, u);",
          f" *   {P}_step returns a bit mask of saturated outputs (1: u_x, 2: u_y), or",
          f" *   {PU}_ENONFINITE if r or v is NaN/inf (then u = 0 clipped to the limits, state kept).", " */"]
    return h


_SS_EQUATIONS = [
    " * Difference equation, sample k:",
    " *   e[k]     = r[k] - v[k]",
    " *   y[k]     = C x[k] + D e[k]",
    " *   u[k]     = min(max(y[k], u_min), u_max)                 output saturation",
    " *   dx[k]    = Ad x[k] + B e[k]          Ad = A - I, block diagonal: one block per pole or",
    " *                                        pole pair ([[s-1, w], [-w, s-1]] for z = s +- jw), or",
    " *                                        an upper-triangular block for poles closer than 0.05",
    " *   anti-windup (conditional integration): for the anti-windup states I of each block, if an",
    " *              output j is saturated and their error input sum_{i in I} C[j][i] (B e)_i would",
    " *              push y_j further past its limit, then dx_I[k] = (Ad x)_I only: these states stop",
    " *              receiving the error (an integrator holds, a slow lag relaxes); the rest runs on.",
]

_SS_FLOAT32_NOTE = [
    " *",
    " * float32 accuracy: coefficients are rounded to float32 (relative 2^-24 = 6.0e-8 each);",
    " *   delta form keeps slow poles' distance from z = 1 to that relative accuracy, and the",
    " *   compensated accumulation keeps the state rounding at ~2^-24 of the increment, not",
    " *   of the state. Compile WITHOUT -ffast-math (it would delete the compensation).",
]


def _ss_header_api(real, cx: _Ctx, st: _Structure, sensor_gain_m_per_v) -> list:
    """Return the header's declarations: constants, the struct and the four functions."""
    P, PU, T = cx.P, cx.PU, cx.T
    nalloc, nad = max(real.n, 1), max(len(st.packed), 1)
    gx, gy = sensor_gain_m_per_v
    h = [f"#ifndef {PU}_H", f"#define {PU}_H", "", "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
         f"#define {PU}_NX {real.n}            /* number of states */",
         f"#define {PU}_NAD {len(st.packed)}           /* packed block-diagonal entries of Ad */",
         f"#define {PU}_FS_HZ {_lit(real.fs_hz, False)}",
         f"#define {PU}_SINGLE {1 if cx.single else 0}          /* 1: float32, 0: float64 */",
         f"#define {PU}_ENONFINITE (-1)"]
    if gx is not None:
        h += [f"#define {PU}_SENSOR_GAIN_X_M_PER_V {_lit(gx, False)}   /* r_v = r_m / sensor gain */",
              f"#define {PU}_SENSOR_GAIN_Y_M_PER_V {_lit(gy, False)}"]
    h += ["", f"typedef {T} {P}_real_t;", "", "typedef struct {",
          "    /* coefficients: loaded by _init, may be changed between steps */",
          f"    {T} ad[{nad}];        /* Ad = A - I, block by block, row-major within a block */",
          f"    {T} b[{nalloc}][2];   /* B */",
          f"    {T} c[2][{nalloc}];   /* C */",
          f"    {T} d[2][2];          /* D */",
          f"    {T} u_min[2];         /* output limits [V] */",
          f"    {T} u_max[2];",
          "    /* state */",
          f"    {T} x[{nalloc}];"]
    if cx.single:
        h.append(f"    {T} xc[{nalloc}];     /* compensation (rounding residue) of x */")
    h += [f"}} {P}_t;", "",
          "/* Load the coefficients and limits, clear the state. */", f"void {P}_init({P}_t *s);",
          "/* Clear the state (keeps coefficients and limits). */", f"void {P}_reset({P}_t *s);",
          f"/* Load the state x[{PU}_NX] (realization coordinates); 0, or {PU}_ENONFINITE. */",
          f"int {P}_set_state({P}_t *s, const {T} x[]);",
          "/* One sample: u from r and v (see the difference equation above). */",
          f"int {P}_step({P}_t *s, const {T} r[2], const {T} v[2], {T} u[2]);", "",
          "#ifdef __cplusplus", "}", "#endif", "", f"#endif /* {PU}_H */"]
    return h


def _ss_tables(real, cx: _Ctx, st: _Structure) -> list:
    """Return the source's opening and the coefficient tables (static const)."""
    P, T, L = cx.P, cx.T, cx.lit
    n, nalloc, nad = real.n, max(real.n, 1), max(len(st.packed), 1)
    B, C, D = real.B, real.C, real.D
    c = [f"/* {P}.c: generated by `nanoscan export-c`; see {P}.h for the difference equation. */",
         f'#include "{P}.h"', "", "#include <math.h>", ""]
    if cx.single:
        c += ["#if defined(__FAST_MATH__)",
              '#error "compensated summation needs IEEE arithmetic: do not compile with -ffast-math"', "#endif", ""]
    c += [f"static const {T} {P}_ad0[{nad}] = {{",
          "    " + (", ".join(L(x) for x in st.packed) if st.packed else L(0.0)), "};",
          f"static const {T} {P}_b0[{nalloc}][2] = {{",
          ",\n".join([f"    {{{L(B[i, 0])}, {L(B[i, 1])}}}" for i in range(n)] or [f"    {{{L(0)}, {L(0)}}}"]),
          "};",
          f"static const {T} {P}_c0[2][{nalloc}] = {{",
          ",\n".join("    {" + (", ".join(L(C[j, i]) for i in range(n)) if n else L(0)) + "}" for j in range(2)),
          "};",
          f"static const {T} {P}_d0[2][2] = {{{{{L(D[0, 0])}, {L(D[0, 1])}}}, {{{L(D[1, 0])}, {L(D[1, 1])}}}}};", ""]
    return c


def _ss_init(real, cx: _Ctx, st: _Structure, u_min, u_max) -> list:
    """Return ``_reset``, ``_init`` and ``_set_state``."""
    P, PU, T, L = cx.P, cx.PU, cx.T, cx.lit
    nalloc, nad = max(real.n, 1), max(len(st.packed), 1)
    c = [f"void {P}_reset({P}_t *s)", "{", "    int i;", f"    for (i = 0; i < {nalloc}; i++) {{",
         f"        s->x[i] = {L(0)};"]
    if cx.single:
        c.append(f"        s->xc[i] = {L(0)};")
    c += ["    }", "}", "",
          f"void {P}_init({P}_t *s)", "{", "    int i, j;",
          f"    for (i = 0; i < {nad}; i++) s->ad[i] = {P}_ad0[i];",
          f"    for (i = 0; i < {nalloc}; i++) {{",
          f"        for (j = 0; j < 2; j++) {{ s->b[i][j] = {P}_b0[i][j]; s->c[j][i] = {P}_c0[j][i]; }}",
          "    }",
          f"    for (i = 0; i < 2; i++) for (j = 0; j < 2; j++) s->d[i][j] = {P}_d0[i][j];"]
    for j in range(2):
        c += [f"    s->u_min[{j}] = {L(u_min[j])};", f"    s->u_max[{j}] = {L(u_max[j])};"]
    c += [f"    {P}_reset(s);", "}", "",
          f"int {P}_set_state({P}_t *s, const {T} x[])", "{", "    int i;",
          f"    for (i = 0; i < {PU}_NX; i++) if (!isfinite(x[i])) return {PU}_ENONFINITE;",
          f"    for (i = 0; i < {PU}_NX; i++) {{", "        s->x[i] = x[i];"]
    if cx.single:
        c.append(f"        s->xc[i] = {L(0)};")
    c += ["    }", "    return 0;", "}", ""]
    return c


def _nonfinite_guard(cx: _Ctx) -> list:
    """Return the step's opening check: a non-finite error gives u = 0 clipped and ENONFINITE."""
    L = cx.lit
    c = ["    if (!isfinite(e0) || !isfinite(e1)) {"]
    for j in range(2):
        c.append(f"        u[{j}] = {L(0)} > s->u_max[{j}] ? s->u_max[{j}] : "
                 f"({L(0)} < s->u_min[{j}] ? s->u_min[{j}] : {L(0)});")
    return c + [f"        return {cx.PU}_ENONFINITE;", "    }"]


def _saturate(j: int) -> list:
    """Return the clipping of output ``j`` with its direction and mask bit."""
    return [f"    if (y{j} > s->u_max[{j}]) {{ u[{j}] = s->u_max[{j}]; dir{j} = 1; sat |= {1 << j}; }}",
            f"    else if (y{j} < s->u_min[{j}]) {{ u[{j}] = s->u_min[{j}]; dir{j} = -1; sat |= {1 << j}; }}",
            f"    else u[{j}] = y{j};"]


def _ss_step(real, cx: _Ctx, st: _Structure) -> list:
    """Return ``_step``: outputs, saturation, state increments with anti-windup, accumulation."""
    P, T, L, n = cx.P, cx.T, cx.lit, real.n
    c = [f"int {P}_step({P}_t *s, const {T} r[2], const {T} v[2], {T} u[2])", "{",
         f"    const {T} e0 = r[0] - v[0], e1 = r[1] - v[1];", f"    {T} y0, y1;"]
    if n:
        c.append(f"    {T} dx[{n}];")
    aw_states = [i for b in real.blocks for i in b.integrator_states]
    if aw_states:
        c.append(f"    {T} " + ", ".join(f"own{i}, in{i}" for i in aw_states) + ";")
    c.append("    int sat = 0, dir0 = 0, dir1 = 0;")
    c += _nonfinite_guard(cx)
    for j in range(2):
        terms = [f"s->d[{j}][{jj}] * {ev}" for jj, ev in ((0, "e0"), (1, "e1")) if st.d[j, jj]]
        terms += [f"s->c[{j}][{i}] * s->x[{i}]" for i in range(n) if st.c[j, i]]
        c.append(f"    y{j} = {_wrap(' + '.join(terms) if terms else L(0), 8)};")
    for j in range(2):
        c += _saturate(j)
    for b, off in zip(real.blocks, st.ad_off):
        c += _ss_block_increments(real, cx, st, b, off)
    c += _ss_accumulate(cx, n)
    return c + ["    (void)dir0;", "    (void)dir1;", "    return sat;", "}"]


def _ss_block_increments(real, cx: _Ctx, st: _Structure, b, off: int) -> list:
    """Return the increments dx of block ``b``; anti-windup states keep their input term apart."""
    L = cx.lit
    c = [f"    /* states {b.start}..{b.start + b.size - 1}: {b.describe(real.fs_hz)} */"]
    aw = set(b.integrator_states)
    for r in range(b.size):
        i = b.start + r
        own = [f"s->ad[{off + r * b.size + cc}] * s->x[{b.start + cc}]" for cc in range(b.size)]
        inp = [f"s->b[{i}][{jj}] * {ev}" for jj, ev in ((0, "e0"), (1, "e1")) if st.b[i, jj]]
        if i in aw:
            c += [f"    own{i} = {_wrap(' + '.join(own), 8)};",
                  f"    in{i} = {_wrap(' + '.join(inp) if inp else L(0), 8)};",
                  f"    dx[{i}] = own{i} + in{i};"]
        else:
            c.append(f"    dx[{i}] = {_wrap(' + '.join(own + inp), 8)};")
    if not b.integrator:
        return c
    c += ["    if (sat) {  /* anti-windup: stop feeding the error to these states while it pushes a",
          "                   saturated output further; their own (stable or integrating) dynamics run on */"]
    conds = []
    for j in range(2):
        cterms = [f"s->c[{j}][{i}] * in{i}" for i in b.integrator_states if st.c[j, i]]
        if cterms:
            c.append(f"        const {cx.T} du{j} = {' + '.join(cterms)};")
            conds.append(f"(dir{j} > 0 && du{j} > {L(0)}) || (dir{j} < 0 && du{j} < {L(0)})")
    if conds:
        c.append(f"        if ({' || '.join(conds)}) {{")
        c += [f"            dx[{i}] = own{i};" for i in b.integrator_states]
        c.append("        }")
    return c + ["    }"]


def _ss_accumulate(cx: _Ctx, n: int) -> list:
    """Return x += dx (compensated in float32)."""
    if not n:
        return []
    c = ["    {", "        int i;", f"        for (i = 0; i < {n}; i++) {{"]
    if cx.single:
        c += [f"            const {cx.T} yk = dx[i] - s->xc[i];", f"            const {cx.T} t = s->x[i] + yk;",
              "            s->xc[i] = (t - s->x[i]) - yk;", "            s->x[i] = t;"]
    else:
        c.append("            s->x[i] += dx[i];")
    return c + ["        }", "    }"]


def _wrap(expr: str, indent: int, width: int = 100) -> str:
    """Break a long ' + '-joined expression over lines."""
    if len(expr) <= width:
        return expr
    parts = expr.split(" + ")
    lines, cur = [], parts[0]
    for p in parts[1:]:
        if len(cur) + 3 + len(p) > width:
            lines.append(cur)
            cur = p
        else:
            cur += " + " + p
    lines.append(cur)
    return ("\n" + " " * indent + "+ ").join(lines)
