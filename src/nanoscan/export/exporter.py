"""``export_c``: a controller file in, ``NAME.h`` / ``NAME.c`` (and test vectors) out."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nanoscan._io import write_text_atomic
from nanoscan.export.codegen import check_prefix, generate_ss
from nanoscan.export.realize import realize
from nanoscan.export.reference import run_reference

FORMS = ("ss", "sos")


@dataclass(frozen=True)
class ExportResult:
    """What ``export_c`` wrote and the numbers behind it."""

    header_path: Path
    source_path: Path
    vectors_path: Path | None
    stage_paths: tuple | None
    prefix: str
    single: bool
    form: str
    n_states: int
    u_min: tuple
    u_max: tuple
    realization: object
    error_bound: object | None


def output_limits(stage) -> tuple:
    """Return (u_min, u_max), each per axis [V]: the converter range cut to the actuator limits."""
    rng = float(stage.converters.range_v)
    lo, hi = [], []
    for ax in ("x", "y"):
        a, b = stage.axes[ax].amplifier.u_limits()
        lo.append(max(-rng, a))
        hi.append(min(rng, b))
        if not lo[-1] < hi[-1]:
            raise ValueError(f"stage axis {ax}: converter range +-{rng:g} V and actuator limits "
                             f"[{a:g}, {b:g}] V leave no output range")
    return tuple(lo), tuple(hi)


def check_sample_rate(ctrl, stage) -> None:
    """Raise ValueError when the controller's sample rate is not the stage's."""
    if not math.isclose(ctrl.fs_hz, stage.fs, rel_tol=1e-9):
        raise ValueError(f"controller fs_hz = {ctrl.fs_hz:g} Hz differs from the stage's sample rate "
                         f"{stage.fs:g} Hz (stage {stage.name}); re-discretize the controller at {stage.fs:g} Hz")


def vector_inputs(real, n_samples: int, u_min, u_max, *, seed: int = 7):
    """Return (r, v), each (n_samples, 2) [V]: random inputs for the exported test vectors.

    The first 90 % are white noise scaled so the linear output stays within 80 % of the
    smaller limit. The last 10 % add a large error of one sign, then of the other, sized
    to drive the outputs into both limits: saturation and the anti-windup are exercised.
    """
    rng = np.random.default_rng(seed)
    r = rng.standard_normal((n_samples, 2))
    v = rng.standard_normal((n_samples, 2))
    wide = (-np.inf, -np.inf), (np.inf, np.inf)
    n_lin = max(1, int(0.9 * n_samples))
    lin = run_reference(real, r[:n_lin], v[:n_lin], *wide).u
    peak = np.max(np.abs(lin), axis=0)
    room = 0.8 * np.minimum(np.abs(u_min), np.abs(u_max))
    scale = float(np.min(np.where(peak > 0, room / np.where(peak > 0, peak, 1.0), 1.0)))
    r *= scale
    v *= scale
    n_tail = n_samples - n_lin
    if n_tail >= 4:
        q = max(1, n_tail // 4)
        step = run_reference(real, np.ones((q, 2)), np.zeros((q, 2)), *wide).u[-1]
        span = max(np.max(np.abs(u_min)), np.max(np.abs(u_max)))
        g = float(np.min(np.abs(step)))
        big = 2.0 * span / g if g > 0 else 10.0 * scale
        half = n_tail // 2
        r[n_lin:n_lin + half] += big
        r[n_lin + half:] -= big
    return r, v


def write_vectors(path, real, prefix, u_min, u_max, n_samples: int, *, single: bool, tolerance: str) -> Path:
    """Write the test-vector CSV (inputs and expected outputs from reset); return its path."""
    r, v = vector_inputs(real, n_samples, u_min, u_max)
    ref = run_reference(real, r, v, u_min, u_max)
    lines = [
        f"# nanoscan export-c test vectors for {prefix} ({'float32' if single else 'float64'} build)",
        f"# run {prefix}_init once, then {prefix}_step(r, v) on each row in order; compare u (and the returned saturation mask)",
        f"# fs_hz = {real.fs_hz:.10g}; expected u: float64 reference of the exported step; tolerance: {tolerance}",
        "k,r_x,r_y,v_x,v_y,u_x,u_y,sat",
    ]
    rows = np.column_stack([r, v, ref.u]).tolist()      # Python floats: repr round-trips
    for k, row in enumerate(rows):
        lines.append(f"{k}," + ",".join(repr(x) for x in row) + f",{int(ref.sat[k])}")
    write_text_atomic(path, "\n".join(lines) + "\n")
    return Path(path)


def export_c(ctrl, out_dir, *, prefix: str = "ns_ctrl", single: bool = False, form: str = "ss",
             stage=None, integrator_hz: float = 0.5, vectors: int = 0, sim_stage: bool = False,
             source_name: str = "controller.json") -> ExportResult:
    """Return the ``ExportResult`` of writing ``out_dir/prefix.h`` and ``out_dir/prefix.c``.

    Parameters
    ----------
    ctrl : nanoscan.controller.Controller
        Discrete controller; its sample rate must be the stage's.
    out_dir : path
        Directory for the sources (created if missing).
    prefix : str
        C identifier prefix of every exported name.
    single : bool
        float32 arithmetic and API (True) or float64 (False).
    form : {"ss", "sos"}
        Modal delta-form state space, or second-order sections with the integrator separate.
    stage : nanoscan.stage.Stage or None
        The stage the controller runs on (default: preset ``yong2009``): sample rate check and
        output limits (converter range cut to the actuator limits).
    integrator_hz : float
        Real poles within this continuous-time frequency of z = 1 are integrators (anti-windup).
    vectors : int
        When > 0, also write ``prefix_vectors.csv`` with this many samples.
    sim_stage : bool
        Also write ``prefix_stage.h`` / ``prefix_stage.c``: the simulated stage for the
        reference real-time loop's in-process backend (csrc/rt).
    """
    check_prefix(prefix)
    if form not in FORMS:
        raise ValueError(f"form must be one of {', '.join(FORMS)}; got {form!r}")
    if isinstance(vectors, bool) or not isinstance(vectors, int) or not 0 <= vectors <= 10_000_000:
        raise ValueError(f"vectors must be an integer number of samples in [0, 1e7]; got {vectors!r}")
    if stage is None:
        from nanoscan import stage as st
        stage = st.load("yong2009")
    check_sample_rate(ctrl, stage)
    u_min, u_max = output_limits(stage)
    gains = (stage.sensor_gain("x"), stage.sensor_gain("y"))
    out_dir = Path(out_dir)
    if form == "sos":
        from nanoscan.export.sos import generate_sos, realize_sos
        real = realize_sos(ctrl, integrator_hz=integrator_hz)
        bound = None
        gen = generate_sos(real, prefix, single=single, u_min=u_min, u_max=u_max,
                           sensor_gain_m_per_v=gains, source_name=source_name)
        n_states = real.n_states
    else:
        real = realize(ctrl, integrator_hz=integrator_hz)
        bound = None
        if single:
            from nanoscan.export.bounds import float32_error_bound
            bound = float32_error_bound(real, u_min, u_max)
        gen = generate_ss(real, prefix, single=single, u_min=u_min, u_max=u_max,
                          sensor_gain_m_per_v=gains, source_name=source_name, error_bound=bound)
        n_states = real.n
    hp = out_dir / f"{prefix}.h"
    cp = out_dir / f"{prefix}.c"
    write_text_atomic(hp, gen.header)
    write_text_atomic(cp, gen.source)
    vp = None
    if vectors:
        rng_min = min(h - l for h, l in zip(u_max, u_min))
        tol = ("|du| <= 1e-4 x output range = %.3g V" % (1e-4 * rng_min)) if single else \
              "|du| <= 1e-12 x max|u| (relative)"
        if form == "sos":
            from nanoscan.export.sos import write_sos_vectors
            vp = write_sos_vectors(out_dir / f"{prefix}_vectors.csv", real, prefix, u_min, u_max, vectors,
                                   single=single, tolerance=tol)
        else:
            vp = write_vectors(out_dir / f"{prefix}_vectors.csv", real, prefix, u_min, u_max, vectors,
                               single=single, tolerance=tol)
    sp = None
    if sim_stage:
        from nanoscan.export.stagegen import generate_stage_c
        ss = generate_stage_c(stage, prefix)
        sp = (out_dir / f"{prefix}_stage.h", out_dir / f"{prefix}_stage.c")
        write_text_atomic(sp[0], ss.header)
        write_text_atomic(sp[1], ss.source)
    return ExportResult(header_path=hp, source_path=cp, vectors_path=vp, stage_paths=sp, prefix=prefix, single=single,
                        form=form, n_states=n_states, u_min=tuple(u_min), u_max=tuple(u_max),
                        realization=real, error_bound=bound)
