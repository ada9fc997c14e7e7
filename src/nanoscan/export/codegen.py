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

import math
import re
from dataclasses import dataclass

import numpy as np

#: C keywords and standard names a prefix must not collide with.
_C_RESERVED = {
    "auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else",
    "enum", "extern", "float", "for", "goto", "if", "inline", "int", "long", "register",
    "restrict", "return", "short", "signed", "sizeof", "static", "struct", "switch",
    "typedef", "union", "unsigned", "void", "volatile", "while", "_Bool", "_Complex",
    "_Imaginary", "main", "errno", "assert", "isfinite",
}
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def check_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is a usable C identifier prefix, else raise ValueError."""
    if not isinstance(prefix, str) or not _IDENT.match(prefix):
        raise ValueError(f"prefix must be a C identifier ([A-Za-z_][A-Za-z0-9_]*); got {prefix!r}")
    if prefix in _C_RESERVED:
        raise ValueError(f"prefix must not be a C keyword or standard name; got {prefix!r}")
    if prefix.startswith("__") or (prefix.startswith("_") and prefix[1:2].isupper()):
        raise ValueError(f"prefix must not start with '__' or '_' + capital (reserved in C); got {prefix!r}")
    if len(prefix) > 40:
        raise ValueError(f"prefix must be at most 40 characters; got {len(prefix)}")
    return prefix


def _lit(x: float, single: bool) -> str:
    """Return a C literal that round-trips ``x`` (to float32 when ``single``)."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"coefficient must be finite; got {x!r}")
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


def generate_ss(real, prefix: str, *, single: bool, u_min, u_max, sensor_gain_m_per_v=(None, None),
                source_name: str = "controller.json", error_bound=None) -> Generated:
    """Return the ``Generated`` C sources of the modal delta-form realization ``real``.

    Parameters
    ----------
    real : Realization
    prefix : str
        C identifier prefix of every exported name.
    single : bool
        True: float32 arithmetic and API, compensated state accumulation; False: float64.
    u_min, u_max : sequence of 2 floats
        Output saturation limits [V] per axis.
    sensor_gain_m_per_v : pair
        Written to the header so users can convert a position reference to sensor volts.
    error_bound : FloatErrorBound or None
        Printed in the header (float32 only).
    """
    check_prefix(prefix)
    P, PU = prefix, prefix.upper()
    T = "float" if single else "double"
    n = real.n
    nalloc = max(n, 1)
    L = lambda x: _lit(x, single)  # noqa: E731
    Ad, B, C, D = real.Ad, real.B, real.C, real.D
    for name, M in (("Ad", Ad), ("B", B), ("C", C), ("D", D)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"realization {name} has a non-finite coefficient")
    # structural pattern
    struct_b = np.abs(B) > 0
    struct_c = np.abs(C) > 0
    struct_d = np.ones((2, 2), bool) if real.mimo else np.eye(2, dtype=bool)
    if not real.mimo:
        for b in real.blocks:
            j = 0 if b.axis == "x" else 1
            for i in range(b.start, b.start + b.size):
                struct_b[i, j] = True
                struct_c[j, i] = True
    # packed Ad entries per block
    ad_off, packed = [], []
    for b in real.blocks:
        ad_off.append(len(packed))
        for r in range(b.size):
            for c in range(b.size):
                packed.append(Ad[b.start + r, b.start + c])
    nad = max(len(packed), 1)

    # ---------------------------------------------------------------- header
    fs = real.fs_hz
    h = []
    h.append(f"/* {P}.h: discrete {'2x2 (MIMO)' if real.mimo else 'per-axis SISO'} controller for an XY nanopositioner,")
    h.append(f" * generated by `nanoscan export-c` from {source_name}. Do not edit: regenerate.")
    h.append(" *")
    h.append(f" * Sample rate {fs:.10g} Hz (dt = {1e6 / fs:.10g} us). Arithmetic: {'float32 (IEEE single)' if single else 'float64 (IEEE double)'}.")
    h.append(f" * Realization: block-diagonal (modal) state space in delta form, {n} states, basis {real.basis},")
    h.append(f" *   condition number of the transformation from the design's coordinates {real.cond_T:.3g}.")
    h.append(" *")
    h.append(" * Design record:")
    for line in _meta_lines(real.meta):
        h.append(f" *   {line}")
    h.append(" *")
    h.append(" * Signals (all in volts):")
    gx, gy = sensor_gain_m_per_v
    gtxt = "" if gx is None else f" (position [m] / sensor gain: x {gx:.6g} m/V, y {gy:.6g} m/V)"
    h.append(f" *   r[2]  reference expressed in sensor volts{gtxt}")
    h.append(" *   v[2]  sensor (ADC) readings; u[2] amplifier-input (DAC) drives")
    h.append(" *")
    h.append(" * Difference equation, sample k:")
    h.append(" *   e[k]     = r[k] - v[k]")
    h.append(" *   y[k]     = C x[k] + D e[k]")
    h.append(" *   u[k]     = min(max(y[k], u_min), u_max)                 output saturation")
    h.append(" *   dx[k]    = Ad x[k] + B e[k]          Ad = A - I, block diagonal: one block per pole or")
    h.append(" *                                        pole pair ([[s-1, w], [-w, s-1]] for z = s +- jw), or")
    h.append(" *                                        an upper-triangular block for poles closer than 0.05")
    h.append(" *   anti-windup (conditional integration): for the anti-windup states I of each block, if an")
    h.append(" *              output j is saturated and their error input sum_{i in I} C[j][i] (B e)_i would")
    h.append(" *              push y_j further past its limit, then dx_I[k] = (Ad x)_I only: these states stop")
    h.append(" *              receiving the error (an integrator holds, a slow lag relaxes); the rest runs on.")
    acc = "compensated (Kahan) summation, xc[] holds the rounding residue" if single else "plain addition"
    h.append(f" *   x[k+1]   = x[k] + dx[k]                 ({acc})")
    h.append(" *")
    h.append(" * Blocks (poles of the controller):")
    for b in real.blocks:
        h.append(f" *   states {b.start}..{b.start + b.size - 1}: {b.describe(fs)}")
    if not real.blocks:
        h.append(" *   (none: a static gain)")
    h.append(f" * Anti-windup set: the integrators and the real poles below {real.antiwindup_hz:g} Hz (they wind up like")
    h.append(" *   integrators within a saturation of a few ms).")
    h.append(f" * Output limits [V]: u_x in [{u_min[0]:.6g}, {u_max[0]:.6g}], u_y in [{u_min[1]:.6g}, {u_max[1]:.6g}].")
    if single:
        h.append(" *")
        h.append(" * float32 accuracy: coefficients are rounded to float32 (relative 2^-24 = 6.0e-8 each);")
        h.append(" *   delta form keeps slow poles' distance from z = 1 to that relative accuracy, and the")
        h.append(" *   compensated accumulation keeps the state rounding at ~2^-24 of the increment, not")
        h.append(" *   of the state. Compile WITHOUT -ffast-math (it would delete the compensation).")
        if error_bound is not None:
            for line in error_bound.lines():
                h.append(f" *   {line}")
    h.append(" *")
    h.append(f" * Usage: {P}_t c; {P}_init(&c); every sample: {P}_step(&c, r, v, u);")
    h.append(f" *   {P}_step returns a bit mask of saturated outputs (1: u_x, 2: u_y), or")
    h.append(f" *   {PU}_ENONFINITE if r or v is NaN/inf (then u = 0 clipped to the limits, state kept).")
    h.append(" */")
    h.append(f"#ifndef {PU}_H")
    h.append(f"#define {PU}_H")
    h.append("")
    h.append("#ifdef __cplusplus")
    h.append('extern "C" {')
    h.append("#endif")
    h.append("")
    h.append(f"#define {PU}_NX {n}            /* number of states */")
    h.append(f"#define {PU}_NAD {len(packed)}           /* packed block-diagonal entries of Ad */")
    h.append(f"#define {PU}_FS_HZ {_lit(fs, False)}")
    h.append(f"#define {PU}_SINGLE {1 if single else 0}          /* 1: float32, 0: float64 */")
    h.append(f"#define {PU}_ENONFINITE (-1)")
    if gx is not None:
        h.append(f"#define {PU}_SENSOR_GAIN_X_M_PER_V {_lit(gx, False)}   /* r_v = r_m / sensor gain */")
        h.append(f"#define {PU}_SENSOR_GAIN_Y_M_PER_V {_lit(gy, False)}")
    h.append("")
    h.append(f"typedef {T} {P}_real_t;")
    h.append("")
    h.append("typedef struct {")
    h.append("    /* coefficients: loaded by _init, may be changed between steps */")
    h.append(f"    {T} ad[{nad}];        /* Ad = A - I, block by block, row-major within a block */")
    h.append(f"    {T} b[{nalloc}][2];   /* B */")
    h.append(f"    {T} c[2][{nalloc}];   /* C */")
    h.append(f"    {T} d[2][2];          /* D */")
    h.append(f"    {T} u_min[2];         /* output limits [V] */")
    h.append(f"    {T} u_max[2];")
    h.append("    /* state */")
    h.append(f"    {T} x[{nalloc}];")
    if single:
        h.append(f"    {T} xc[{nalloc}];     /* compensation (rounding residue) of x */")
    h.append(f"}} {P}_t;")
    h.append("")
    h.append(f"/* Load the coefficients and limits, clear the state. */")
    h.append(f"void {P}_init({P}_t *s);")
    h.append(f"/* Clear the state (keeps coefficients and limits). */")
    h.append(f"void {P}_reset({P}_t *s);")
    h.append(f"/* Load the state x[{PU}_NX] (realization coordinates); 0, or {PU}_ENONFINITE. */")
    h.append(f"int {P}_set_state({P}_t *s, const {T} x[]);")
    h.append(f"/* One sample: u from r and v (see the difference equation above). */")
    h.append(f"int {P}_step({P}_t *s, const {T} r[2], const {T} v[2], {T} u[2]);")
    h.append("")
    h.append("#ifdef __cplusplus")
    h.append("}")
    h.append("#endif")
    h.append("")
    h.append(f"#endif /* {PU}_H */")
    header = "\n".join(h) + "\n"

    # ---------------------------------------------------------------- source
    c = []
    c.append(f"/* {P}.c: generated by `nanoscan export-c`; see {P}.h for the difference equation. */")
    c.append(f'#include "{P}.h"')
    c.append("")
    c.append("#include <math.h>")
    c.append("")
    if single:
        c.append("#if defined(__FAST_MATH__)")
        c.append('#error "compensated summation needs IEEE arithmetic: do not compile with -ffast-math"')
        c.append("#endif")
        c.append("")
    c.append(f"static const {T} {P}_ad0[{nad}] = {{")
    c.append("    " + (", ".join(L(x) for x in packed) if packed else L(0.0)))
    c.append("};")
    c.append(f"static const {T} {P}_b0[{nalloc}][2] = {{")
    rows = [f"    {{{L(B[i, 0])}, {L(B[i, 1])}}}" for i in range(n)] or [f"    {{{L(0)}, {L(0)}}}"]
    c.append(",\n".join(rows))
    c.append("};")
    c.append(f"static const {T} {P}_c0[2][{nalloc}] = {{")
    c.append(",\n".join("    {" + (", ".join(L(C[j, i]) for i in range(n)) if n else L(0)) + "}" for j in range(2)))
    c.append("};")
    c.append(f"static const {T} {P}_d0[2][2] = {{{{{L(D[0, 0])}, {L(D[0, 1])}}}, {{{L(D[1, 0])}, {L(D[1, 1])}}}}};")
    c.append("")
    c.append(f"void {P}_reset({P}_t *s)")
    c.append("{")
    c.append("    int i;")
    c.append(f"    for (i = 0; i < {nalloc}; i++) {{")
    c.append(f"        s->x[i] = {L(0)};")
    if single:
        c.append(f"        s->xc[i] = {L(0)};")
    c.append("    }")
    c.append("}")
    c.append("")
    c.append(f"void {P}_init({P}_t *s)")
    c.append("{")
    c.append("    int i, j;")
    c.append(f"    for (i = 0; i < {nad}; i++) s->ad[i] = {P}_ad0[i];")
    c.append(f"    for (i = 0; i < {nalloc}; i++) {{")
    c.append(f"        for (j = 0; j < 2; j++) {{ s->b[i][j] = {P}_b0[i][j]; s->c[j][i] = {P}_c0[j][i]; }}")
    c.append("    }")
    c.append(f"    for (i = 0; i < 2; i++) for (j = 0; j < 2; j++) s->d[i][j] = {P}_d0[i][j];")
    for j in range(2):
        c.append(f"    s->u_min[{j}] = {L(u_min[j])};")
        c.append(f"    s->u_max[{j}] = {L(u_max[j])};")
    c.append(f"    {P}_reset(s);")
    c.append("}")
    c.append("")
    c.append(f"int {P}_set_state({P}_t *s, const {T} x[])")
    c.append("{")
    c.append("    int i;")
    c.append(f"    for (i = 0; i < {PU}_NX; i++) if (!isfinite(x[i])) return {PU}_ENONFINITE;")
    c.append(f"    for (i = 0; i < {PU}_NX; i++) {{")
    c.append("        s->x[i] = x[i];")
    if single:
        c.append(f"        s->xc[i] = {L(0)};")
    c.append("    }")
    c.append("    return 0;")
    c.append("}")
    c.append("")
    c.append(f"int {P}_step({P}_t *s, const {T} r[2], const {T} v[2], {T} u[2])")
    c.append("{")
    c.append(f"    const {T} e0 = r[0] - v[0], e1 = r[1] - v[1];")
    c.append(f"    {T} y0, y1;")
    if n:
        c.append(f"    {T} dx[{n}];")
    aw_states = [i for b in real.blocks for i in b.integrator_states]
    if aw_states:
        c.append(f"    {T} " + ", ".join(f"own{i}, in{i}" for i in aw_states) + ";")
    c.append("    int sat = 0, dir0 = 0, dir1 = 0;")
    c.append("    if (!isfinite(e0) || !isfinite(e1)) {")
    for j in range(2):
        c.append(f"        u[{j}] = {L(0)} > s->u_max[{j}] ? s->u_max[{j}] : ({L(0)} < s->u_min[{j}] ? s->u_min[{j}] : {L(0)});")
    c.append(f"        return {PU}_ENONFINITE;")
    c.append("    }")
    # outputs
    for j in range(2):
        terms = []
        for jj, ev in ((0, "e0"), (1, "e1")):
            if struct_d[j, jj]:
                terms.append(f"s->d[{j}][{jj}] * {ev}")
        for i in range(n):
            if struct_c[j, i]:
                terms.append(f"s->c[{j}][{i}] * s->x[{i}]")
        expr = " + ".join(terms) if terms else L(0)
        c.append(f"    y{j} = {_wrap(expr, 8)};")
    for j in range(2):
        c.append(f"    if (y{j} > s->u_max[{j}]) {{ u[{j}] = s->u_max[{j}]; dir{j} = 1; sat |= {1 << j}; }}")
        c.append(f"    else if (y{j} < s->u_min[{j}]) {{ u[{j}] = s->u_min[{j}]; dir{j} = -1; sat |= {1 << j}; }}")
        c.append(f"    else u[{j}] = y{j};")
    # state increments; anti-windup states keep their input term apart (own dynamics + input)
    for b, off in zip(real.blocks, ad_off):
        c.append(f"    /* states {b.start}..{b.start + b.size - 1}: {b.describe(fs)} */")
        aw = set(b.integrator_states)
        for r in range(b.size):
            i = b.start + r
            own = [f"s->ad[{off + r * b.size + cc}] * s->x[{b.start + cc}]" for cc in range(b.size)]
            inp = [f"s->b[{i}][{jj}] * {ev}" for jj, ev in ((0, "e0"), (1, "e1")) if struct_b[i, jj]]
            if i in aw:
                c.append(f"    own{i} = {_wrap(' + '.join(own), 8)};")
                c.append(f"    in{i} = {_wrap(' + '.join(inp) if inp else L(0), 8)};")
                c.append(f"    dx[{i}] = own{i} + in{i};")
            else:
                c.append(f"    dx[{i}] = {_wrap(' + '.join(own + inp), 8)};")
        if b.integrator:
            c.append("    if (sat) {  /* anti-windup: stop feeding the error to these states while it pushes a")
            c.append("                   saturated output further; their own (stable or integrating) dynamics run on */")
            conds = []
            for j in range(2):
                cterms = [f"s->c[{j}][{i}] * in{i}" for i in b.integrator_states if struct_c[j, i]]
                if cterms:
                    c.append(f"        const {T} du{j} = {' + '.join(cterms)};")
                    conds.append(f"(dir{j} > 0 && du{j} > {L(0)}) || (dir{j} < 0 && du{j} < {L(0)})")
            if conds:
                c.append(f"        if ({' || '.join(conds)}) {{")
                for i in b.integrator_states:
                    c.append(f"            dx[{i}] = own{i};")
                c.append("        }")
            c.append("    }")
    # accumulate
    if n:
        c.append(f"    {{")
        c.append("        int i;")
        c.append(f"        for (i = 0; i < {n}; i++) {{")
        if single:
            c.append(f"            const {T} yk = dx[i] - s->xc[i];")
            c.append(f"            const {T} t = s->x[i] + yk;")
            c.append("            s->xc[i] = (t - s->x[i]) - yk;")
            c.append("            s->x[i] = t;")
        else:
            c.append("            s->x[i] += dx[i];")
        c.append("        }")
        c.append("    }")
    c.append("    (void)dir0;")
    c.append("    (void)dir1;")
    c.append("    return sat;")
    c.append("}")
    source = "\n".join(c) + "\n"
    return Generated(prefix=P, header=header, source=source, single=single, form="ss")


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
