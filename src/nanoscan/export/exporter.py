"""``export_c``: a controller file in, ``NAME.h`` / ``NAME.c`` (and test vectors) out."""
from __future__ import annotations

import math
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

from nanoscan.formats import AXES, atomic_path, check_outputs
from nanoscan.export.bounds import float32_error_bound
from nanoscan.export.codegen import code_id, generate_ss
from nanoscan.formats.c_names import check_c_prefix
from nanoscan.export.realize import realize
from nanoscan.export.sos import generate_sos, realize_sos
from nanoscan.export.stagegen import generate_stage_c
from nanoscan.export.vectors import check_source, vector_inputs, vectors_text, write_check_source, write_vectors
from nanoscan.export.watchdog import add_watchdog, design_watchdog
from nanoscan.errors import ArgumentError, ConfigError
from nanoscan.sim.guard import options as guard_options, require_stable
from nanoscan.stage import load as load_stage

FORMS = ("ss", "sos")

__all__ = ["ExportResult", "FORMS", "check_sample_rate", "export_c", "export_files", "output_limits", "vector_inputs",
           "write_check_source", "write_file_set", "write_vectors"]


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
    watchdog: object = None          # nanoscan.export.watchdog.Watchdog, when generated
    loop: object = None              # nanoscan.sim.guard.LoopCheck of the controller on the stage


def output_limits(stage) -> tuple:
    """Return (u_min, u_max), each per axis [V]: the converter range cut to the actuator limits.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage the controller drives.

    Returns
    -------
    tuple
        ``(u_min, u_max)``, each a pair (x, y) [V].

    Raises
    ------
    ValueError
        The converter range and the actuator limits leave no output range on an axis.
    """
    rng = float(stage.converters.range_v)
    lo, hi = [], []
    for ax in AXES:
        a, b = stage.axes[ax].amplifier.u_limits()
        lo.append(max(-rng, a))
        hi.append(min(rng, b))
        if not lo[-1] < hi[-1]:
            raise ArgumentError(f"stage axis {ax}: converter range +-{rng:g} V and actuator limits "
                             f"[{a:g}, {b:g}] V leave no output range")
    return tuple(lo), tuple(hi)


def check_sample_rate(ctrl, stage) -> None:
    """Raise ValueError when the controller's sample rate is not the stage's."""
    if not math.isclose(ctrl.fs_hz, stage.fs_hz, rel_tol=1e-9):
        raise ArgumentError(f"controller fs_hz = {ctrl.fs_hz:g} Hz differs from the stage's sample rate "
                         f"{stage.fs_hz:g} Hz (stage {stage.name}); re-discretize the controller at {stage.fs_hz:g} Hz")


def _check_args(prefix, form, vectors) -> None:
    check_c_prefix(prefix)
    if form not in FORMS:
        raise ArgumentError(f"form must be one of {', '.join(FORMS)}; got {form!r}")
    if isinstance(vectors, bool) or not isinstance(vectors, int) or not 0 <= vectors <= 10_000_000:
        raise ArgumentError(f"vectors must be an integer number of samples in [0, 1e7]; got {vectors!r}")


def _tolerance(single: bool, u_min, u_max) -> tuple:
    """Return (tolerance [V], its description) of the test-vector check."""
    rng_min = min(h - l for h, l in zip(u_max, u_min))
    big = max(max(abs(x) for x in u_min), max(abs(x) for x in u_max))
    tol_abs = 1e-4 * rng_min if single else 1e-12 * big
    text = ("|du| <= 1e-4 x output range = %.3g V" % tol_abs) if single else \
           ("|du| <= 1e-12 x the largest limit = %.3g V" % tol_abs)
    return tol_abs, text


def _generate(ctrl, form, prefix, single, u_min, u_max, gains, antiwindup_hz, source_name) -> tuple:
    """Return (realization, Generated, float32 error bound or None, number of states) of one form."""
    if form == "sos":
        real = realize_sos(ctrl, antiwindup_hz=antiwindup_hz)
        gen = generate_sos(real, prefix, single=single, u_min=u_min, u_max=u_max,
                           sensor_gain_m_per_v=gains, source_name=source_name)
        return real, gen, None, real.n_states
    real = realize(ctrl, antiwindup_hz=antiwindup_hz)
    bound = float32_error_bound(real, u_min, u_max) if single else None
    gen = generate_ss(real, prefix, single=single, u_min=u_min, u_max=u_max,
                      sensor_gain_m_per_v=gains, source_name=source_name, error_bound=bound)
    return real, gen, bound, real.n


def _watchdog(ctrl, stage, u_min, u_max, loop, safe_state, e_max_v):
    """Return the derived ``Watchdog``; refuse one for a loop that is unstable on ``stage``."""
    if loop is not None and not loop.stable:
        raise ConfigError("the watchdog's thresholds come from the nominal loop on the stage, which is unstable "
                          f"(spectral radius {loop.spectral_radius:.5g}): export it with --no-watchdog")
    with guard_options(allow_unstable=False):
        return design_watchdog(ctrl, stage, u_min, u_max, safe_state=safe_state, e_max_v=e_max_v)


def export_files(prefix: str) -> dict:
    """Return ``{role: file name}`` of every file ``export_c`` may write for ``prefix``.

    Roles: ``header``, ``source``, ``vectors``, ``check`` (the vectors' checker),
    ``stage_header``, ``stage_source`` (``sim_stage``).
    """
    return {"header": f"{prefix}.h", "source": f"{prefix}.c", "vectors": f"{prefix}_vectors.csv",
            "check": f"{prefix}_check.c", "stage_header": f"{prefix}_stage.h", "stage_source": f"{prefix}_stage.c"}


def write_file_set(out_dir, texts: dict, stale=(), *, inputs=()) -> dict:
    """Write ``{name: text}`` into ``out_dir`` as one set; return ``{name: path}``.

    Every text is written to a temporary file beside its target first
    (``nanoscan.formats.atomic_path``: modes kept, links and special files refused); only
    when all are written are they renamed into place, after the files named in ``stale``
    (members of an earlier set that this one does not have) are removed, so the directory
    never shows new code beside old vectors. A failure before the renames leaves the
    directory as it was.

    Parameters
    ----------
    out_dir : path
        The directory (created if missing).
    texts : dict
        ``{file name: text}``.
    stale : iterable of str
        Names to remove when this set does not write them.
    inputs : iterable of paths
        Files the command read: an output that is one of them is refused.

    Raises
    ------
    OutputError
        ``out_dir`` is not a directory, an output is a link, special file or an input, or the
        directory cannot be written.
    """
    out_dir = Path(out_dir)
    paths = {name: out_dir / name for name in texts}
    check_outputs({f"--out {name}": p for name, p in paths.items()}, inputs=inputs)
    with ExitStack() as stack:
        tmps = {name: stack.enter_context(atomic_path(p, what="--out")) for name, p in paths.items()}
        for name, tmp in tmps.items():
            tmp.write_text(texts[name], encoding="utf-8")
        for name in stale:
            if name not in texts and (out_dir / name).is_file():
                (out_dir / name).unlink()
    return paths


def export_c(ctrl, out_dir, *, prefix: str = "ns_ctrl", single: bool = False, form: str = "ss",
             stage=None, antiwindup_hz: float = 10.0, vectors: int = 0, sim_stage: bool = False,
             source_name: str = "controller.json", watchdog: bool = False, safe_state: str = "ramp",
             watchdog_e_max_v=None, allow_unstable: bool = True) -> ExportResult:
    # One piece: over 60 lines only by its numpydoc docstring; the body is a short sequence of named steps.
    """Return the ``ExportResult`` of writing ``out_dir/prefix.h`` and ``out_dir/prefix.c``.

    Everything is generated before anything is written; the files are then replaced as one
    set, and a ``prefix_vectors.csv`` / ``prefix_check.c`` of an earlier export that this one
    does not write is removed (it would not match the new code).

    Parameters
    ----------
    ctrl : nanoscan.formats.Controller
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
    antiwindup_hz : float
        The anti-windup holds the integrators and the real poles below this frequency [Hz].
    vectors : int
        When > 0, also write ``prefix_vectors.csv`` with this many samples and ``prefix_check.c``.
    sim_stage : bool
        Also write ``prefix_stage.h`` / ``prefix_stage.c``: the simulated stage for the
        reference real-time loop's in-process backend (csrc/rt).
    source_name : str
        The controller file named in the generated header.
    watchdog : bool
        Wrap the step in the watchdog (``nanoscan.export.watchdog``): ``P_fault``,
        ``P_clear_fault``, thresholds derived from the nominal loop on ``stage``. False: the
        code is exactly the unsupervised one.
    safe_state : {"ramp", "hold"}
        The watchdog's safe state.
    watchdog_e_max_v : float or pair, optional
        The error envelope [V] instead of the derived one; refused if the nominal loop reaches it.
    allow_unstable : bool
        True (the library's default): a loop unstable on ``stage`` is exported and reported in
        ``ExportResult.loop``; False (the CLI without ``--allow-unstable``): it raises
        ``UnstableLoopError`` before anything is written.

    Returns
    -------
    ExportResult
        The paths written, the output limits, the realization and the float32 error bound.

    Raises
    ------
    ValueError
        A bad prefix, form or vector count; a controller sampled at another rate than the
        stage; a non-finite coefficient; a stage that leaves no output range.
    DesignError
        ``vectors`` > 0 and the controller's reference run diverges (no files are written).
    """
    _check_args(prefix, form, vectors)
    if stage is None:
        stage = load_stage("yong2009")
    check_sample_rate(ctrl, stage)
    u_min, u_max = output_limits(stage)
    loop = require_stable(stage, ctrl, allow_unstable=allow_unstable, controller_name=source_name)
    gains = (stage.sensor_gain("x"), stage.sensor_gain("y"))
    real, gen, bound, n_states = _generate(ctrl, form, prefix, single, u_min, u_max, gains, antiwindup_hz, source_name)
    wd = _watchdog(ctrl, stage, u_min, u_max, loop, safe_state, watchdog_e_max_v) if watchdog else None
    if wd is not None:
        gen = add_watchdog(gen, wd)
    names = export_files(prefix)
    texts = {names["header"]: gen.header, names["source"]: gen.source}
    if vectors:
        tol_abs, tol = _tolerance(single, u_min, u_max)
        texts[names["vectors"]] = vectors_text(real, prefix, u_min, u_max, vectors, single=single, tolerance=tol,
                                               form=form, code_id=code_id(gen), watchdog=wd)
        texts[names["check"]] = check_source(prefix, tol_abs, tol)
    if sim_stage:
        ss = generate_stage_c(stage, prefix)
        texts[names["stage_header"]], texts[names["stage_source"]] = ss.header, ss.source
    paths = write_file_set(out_dir, texts, stale=(names["vectors"], names["check"]))
    return ExportResult(header_path=paths[names["header"]], source_path=paths[names["source"]],
                        vectors_path=paths.get(names["vectors"]),
                        stage_paths=(paths[names["stage_header"]], paths[names["stage_source"]]) if sim_stage else None,
                        prefix=prefix, single=single, form=form, n_states=n_states, u_min=tuple(u_min),
                        u_max=tuple(u_max), realization=real, error_bound=bound, watchdog=wd, loop=loop)
