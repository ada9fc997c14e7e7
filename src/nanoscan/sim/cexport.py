"""Write the simulated stage's coefficients as a C header for in-process use of ``ns_stage``.

The header defines static const arrays and ``static void <prefix>_cfg(ns_stage_cfg *cfg)``
that fills an ``ns_stage_cfg`` (csrc/include/nanoscan/ns_stage.h), so a C program (the
reference real-time loop, a test, a benchmark) runs exactly the stage ``nanoscan.sim`` runs:

    #include "nanoscan/ns_stage.h"
    #include "stage_yong2009.h"
    ns_stage_cfg cfg;  ns_stage st;  double work[STAGE_YONG2009_WORK_LEN];
    stage_yong2009_cfg(&cfg);
    ns_stage_init(&st, &cfg, work, STAGE_YONG2009_WORK_LEN, seed, NS_FX_ALL);
"""
from __future__ import annotations

import math

import numpy as np

from nanoscan.formats.c_names import check_c_prefix

from nanoscan.formats.files import write_text_atomic
from nanoscan.sim.coeffs import StageCoefficients, stage_coefficients
from nanoscan.errors import ArgumentError

_AXIS_SCALARS = (
    "dac_range_v", "dac_lsb_v", "amp_gain", "amp_bias_v", "v_min", "v_max", "sensor_gain_m_per_v",
    "noise_sigma_v", "adc_range_v", "adc_lsb_v", "drift_rate_m_per_s", "drift_phi", "drift_sigma_m",
    "drift_innov_m",
)


def _num(x) -> str:
    """Return the C literal of a finite double (repr round-trips); ValueError otherwise."""
    x = float(x)
    if not math.isfinite(x):
        raise ArgumentError(f"stage coefficient must be finite; got {x!r}")
    return repr(x)


def _arr(name: str, a, ctype: str = "double") -> str:
    a = np.asarray(a).ravel()
    if a.size == 0:
        return f"/* {name}: empty */\n"
    if ctype == "double":
        items = ", ".join(_num(v) for v in a)
    else:
        items = ", ".join(str(int(v)) for v in a)
    return f"static const {ctype} {name}[{a.size}] = {{{items}}};\n"


def work_len(co: StageCoefficients) -> int:
    """Return the number of doubles ``ns_stage_work_len`` will ask for (mirrors ns_stage.c)."""
    nb = co.block_size
    ring = max(co.delay_sub) + 1
    n_play = sum(int(a["n_play"]) for a in co.axis)
    m = max(int(a["n_creep"]) for a in co.axis)
    n_creep = 6 * (m + (m & 1))                 # interleaved states + coefficients, an even count
    n1, n2 = int(np.sum(nb == 1)), int(np.sum(nb == 2))
    play_sums = sum(2 * (int(a["n_play"]) + 1) for a in co.axis)      # prefix sums (lazy hysteresis)
    return int(co.n_states + (nb.max() if nb.size else 0) + 2 * ring + 8 * n1 + 16 * n2 + n_play + n_creep
               + play_sums + 1)


_ARRAYS = ("block_size", "phi", "gamma", "c_v", "c_p")
_AXIS_ARRAYS = ("play_r", "play_w", "creep_a", "creep_alpha")


def cfg_source(co: StageCoefficients, p: str) -> str:
    """Return C text filling an ``ns_stage_cfg``: static const arrays and ``static void p_cfg(ns_stage_cfg *cfg)``.

    The one writer of ``ns_stage_cfg`` from Python: ``c_header`` and the real-time loop's
    simulated stage (``nanoscan.export.stagegen``) both embed this text.

    Parameters
    ----------
    co : StageCoefficients
        The simulator's coefficients (``nanoscan.sim.stage_coefficients``).
    p : str
        C identifier prefix of the arrays and of ``p_cfg``.

    Returns
    -------
    str
        The C text (no include guards, no includes).
    """
    out = [_arr(f"{p}_block_size", co.block_size, "int")]
    out += [_arr(f"{p}_{key}", getattr(co, key)) for key in _ARRAYS[1:]]
    for i, ax in enumerate(co.axis):
        out += [_arr(f"{p}_{key}_{i}", ax[key]) for key in _AXIS_ARRAYS]
    out.append(f"\nstatic void {p}_cfg(ns_stage_cfg *cfg) {{\n")
    out.append(f"    cfg->dt_s = {_num(co.dt_s)};\n    cfg->oversample = {co.oversample};\n")
    out.append(f"    cfg->n_states = {co.n_states};\n    cfg->n_blocks = {co.block_size.size};\n")
    has = co.n_states > 0
    for key in _ARRAYS:
        out.append(f"    cfg->{key} = {p + '_' + key if has else 'NULL'};\n")
    for key in ("d_v", "d_p"):
        for j, v in enumerate(getattr(co, key).ravel()):
            out.append(f"    cfg->{key}[{j}] = {_num(v)};\n")
    out.append(f"    cfg->delay_sub[0] = {co.delay_sub[0]};\n    cfg->delay_sub[1] = {co.delay_sub[1]};\n")
    out.append(f"    cfg->drift_decim = {co.drift_decim};\n")
    for i, ax in enumerate(co.axis):
        for key in _AXIS_SCALARS:
            out.append(f"    cfg->axis[{i}].{key} = {_num(ax[key])};\n")
        out.append(f"    cfg->axis[{i}].n_play = {int(ax['n_play'])};\n")
        out.append(f"    cfg->axis[{i}].n_creep = {int(ax['n_creep'])};\n")
        for key in _AXIS_ARRAYS:
            n = np.asarray(ax[key]).size
            out.append(f"    cfg->axis[{i}].{key} = {p + '_' + key + '_' + str(i) if n else 'NULL'};\n")
    out.append("}\n")
    return "".join(out)


def c_header(stage, *, prefix: str | None = None, oversample: int | None = None) -> str:
    """Return the text of a C header holding the ``ns_stage_cfg`` of ``stage``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage.
    prefix : str, optional
        C identifier prefix (default ``stage_<name>``).
    oversample : int, optional
        Simulator sub-steps per controller sample (default: the simulator's choice).

    Returns
    -------
    str
        The header text: ``PREFIX_WORK_LEN``, the arrays and ``static void prefix_cfg(ns_stage_cfg *)``.

    Raises
    ------
    ValueError
        ``prefix`` is not a C identifier.
    """
    p = check_c_prefix(prefix or f"stage_{stage.name}")
    co = stage_coefficients(stage, oversample=oversample)
    P = p.upper()
    return (f"/* Generated by nanoscan.sim.cexport from stage {stage.name!r}: do not edit.\n"
            f" * Controller rate {1 / co.dt_s:g} Hz, oversample {co.oversample}, {co.n_states} states in "
            f"{co.block_size.size} blocks. */\n"
            f"#ifndef {P}_H\n#define {P}_H\n\n#include \"nanoscan/ns_stage.h\"\n\n"
            f"#define {P}_WORK_LEN {work_len(co)}\n\n"
            + cfg_source(co, p) + "\n#endif\n")


def write_c_header(stage, path, *, prefix: str | None = None, oversample: int | None = None) -> None:
    """Write ``c_header(stage, ...)`` to ``path`` atomically."""
    write_text_atomic(path, c_header(stage, prefix=prefix, oversample=oversample))
