"""The stability guard: the discrete closed loop of a controller on a stage, checked before it is closed.

``check_loop(stage, controller)`` computes the spectral radius of the loop the simulator closes
(``nanoscan.sim.loop``: ZOH plant, sensor delays, computation delay; nonlinear effects off) and
its growth over one raster line (``rho ** (fs / rate_hz)``, the factor an unstable mode grows
by per line at that line rate). ``require_stable`` raises :class:`~nanoscan.errors.UnstableLoopError`
with the one line of issue 22:

    the loop is unstable on STAGE with C.json: spectral radius 1.0045 (x2.3 per line);
    this controller keeps f1 within x0.749..1.068

The last clause (what the controller tolerates) comes from ``nanoscan.robust`` (a higher layer):
callers above it pass ``tolerance`` (a string, or a callable ``(stage, controller) -> str``,
e.g. ``nanoscan.robust.drift.tolerance_text``); without it the line ends after the growth.
"""
from __future__ import annotations

import contextlib
import contextvars
import math
from dataclasses import dataclass

from nanoscan.errors import ArgumentError, UnstableLoopError
from nanoscan.sim.loop import controller_ss, spectral_radius

#: Spectral radius below which the loop counts as stable (``nanoscan.robust.boundary.RHO_STABLE``).
RHO_STABLE = 1.0 - 1e-12
#: Line rate [Hz] of the growth figure when the caller names none (the paper's slowest scan).
DEFAULT_RATE_HZ = 100.0

# What a command sets once for every loop it closes (``options``): library functions deep in a
# call (an image's raster scan, a pipeline's scans) see it without an argument of their own.
_OPTIONS = contextvars.ContextVar("nanoscan_guard_options", default={})


@contextlib.contextmanager
def options(*, allow_unstable: bool | None = None, controller_name: str | None = None, tolerance=None):
    """Within the block, :func:`require_stable` uses these unless its caller passes its own.

    ``allow_unstable=True`` lets every loop closed inside run unstable (``--allow-unstable``);
    ``controller_name`` (e.g. the file name ``C.json``) and ``tolerance`` (see
    :func:`require_stable`) make the message the issue's one line.
    """
    new = dict(_OPTIONS.get())
    new.update({k: v for k, v in (("allow_unstable", allow_unstable), ("controller_name", controller_name),
                                  ("tolerance", tolerance)) if v is not None})
    token = _OPTIONS.set(new)
    try:
        yield
    finally:
        _OPTIONS.reset(token)


@dataclass(frozen=True)
class LoopCheck:
    """The verdict of :func:`check_loop`.

    Attributes
    ----------
    stable : bool
        spectral_radius < 1 (to 1e-12).
    spectral_radius : float
        Largest closed-loop eigenvalue modulus.
    growth_per_line : float
        rho ** (fs / rate_hz): how much the slowest-decaying (or fastest-growing) mode changes
        over one line period.
    rate_hz : float
        The line rate of that figure [Hz].
    stage_name, controller_name : str
        For the message.
    """

    stable: bool
    spectral_radius: float
    growth_per_line: float
    rate_hz: float
    stage_name: str = ""
    controller_name: str = ""

    def to_dict(self) -> dict:
        """Return ``{"stable", "spectral_radius", "growth_per_line", "rate_hz"}`` (JSON's ``loop``)."""
        return {"stable": bool(self.stable), "spectral_radius": float(self.spectral_radius),
                "growth_per_line": float(self.growth_per_line), "rate_hz": float(self.rate_hz)}

    def message(self, tolerance: str = "") -> str:
        """Return the one-line verdict (issue 22's wording for an unstable loop)."""
        word = "stable" if self.stable else "unstable"
        text = (f"the loop is {word} on {self.stage_name or 'the stage'} with {self.controller_name or 'the controller'}: "
                f"spectral radius {self.spectral_radius:.5g} (x{_fmt_growth(self.growth_per_line)} per line)")
        return text + (f"; {tolerance}" if tolerance else "")


def _fmt_growth(g: float) -> str:
    if not math.isfinite(g):
        return "inf"
    return f"{g:.2g}" if g < 1e3 else f"{g:.1e}"


def _controller_name(controller) -> str:
    meta = getattr(controller, "meta", None) or {}
    src = meta.get("file") or meta.get("path")
    return str(src) if src else "the controller"


def check_loop(stage, controller, *, rate_hz: float | None = None, ctrl=None, controller_name: str | None = None) -> LoopCheck:
    """Return the :class:`LoopCheck` of ``controller`` closing the loop on ``stage``.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage as given (delays included).
    controller : nanoscan.formats.Controller
        Sampled at ``stage.fs_hz``.
    rate_hz : float, optional
        Line rate of the growth figure (default 100 Hz), > 0.
    ctrl : tuple, optional
        ``controller_ss(controller)``, if already built.
    controller_name : str, optional
        How the message names the controller (e.g. its file name).

    Returns
    -------
    LoopCheck

    Raises
    ------
    ValueError
        ``rate_hz`` not > 0, or the controller's sample rate is not the stage's.
    """
    rate = DEFAULT_RATE_HZ if rate_hz is None else float(rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise ArgumentError(f"rate_hz must be > 0; got {rate_hz!r}")
    fs_hz = getattr(controller, "fs_hz", None)
    if fs_hz is not None and not math.isclose(fs_hz, stage.fs_hz, rel_tol=1e-9):
        raise ArgumentError(f"controller fs_hz must equal the stage's sample rate {stage.fs_hz:g} Hz; got {fs_hz:g}")
    rho = spectral_radius(stage, ctrl if ctrl is not None else controller_ss(controller))
    with_line = stage.fs_hz / rate
    growth = math.exp(min(700.0, with_line * math.log(rho))) if rho > 0 else 0.0
    return LoopCheck(stable=bool(rho < RHO_STABLE), spectral_radius=rho, growth_per_line=growth, rate_hz=rate,
                     stage_name=getattr(stage, "name", "") or "the stage",
                     controller_name=controller_name or _controller_name(controller))


def require_stable(stage, controller, *, allow_unstable: bool | None = None, rate_hz: float | None = None,
                   tolerance=None, ctrl=None, controller_name: str | None = None) -> LoopCheck:
    """Return the :class:`LoopCheck`; raise when the loop is unstable unless ``allow_unstable``.

    Parameters
    ----------
    stage, controller, rate_hz, ctrl, controller_name
        As :func:`check_loop`. A ``controller`` of None (open loop) or one that is not a
        ``Controller`` (a bare StateSpace) is not checked: returns None.
    allow_unstable : bool, optional
        Return the (unstable) check instead of raising, for studies (default: as set by
        :func:`options`, else False).
    tolerance : str or callable, optional
        What the controller tolerates, the message's last clause; a callable is called as
        ``tolerance(stage, controller)`` only when the loop is unstable.

    Raises
    ------
    UnstableLoopError
        The loop is unstable and ``allow_unstable`` is False; the message is one line.
    """
    if controller is None or not hasattr(controller, "is_mimo"):
        return None                  # open loop, or a bare StateSpace the simulator checks itself
    opt = _OPTIONS.get()
    allow = bool(opt.get("allow_unstable", False)) if allow_unstable is None else bool(allow_unstable)
    tolerance = opt.get("tolerance") if tolerance is None else tolerance
    chk = check_loop(stage, controller, rate_hz=rate_hz, ctrl=ctrl,
                     controller_name=controller_name or opt.get("controller_name"))
    if chk.stable or allow:
        return chk
    tol = tolerance(stage, controller) if callable(tolerance) else (tolerance or "")
    raise UnstableLoopError(f"{chk.message(tol)} (--allow-unstable runs it anyway)", check=chk)
