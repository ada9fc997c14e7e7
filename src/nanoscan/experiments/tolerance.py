"""``pipeline --tolerance``: a lab's stage designed for a declared drift from its model.

A stage drifts from the model it was designed on (a mounted sample adds mass, the temperature
shifts the piezo's stiffness and gain). ``pipeline`` therefore designs, by default, for the box
``DEFAULT_TOLERANCE`` through the machinery of ``design --robust`` (``nanoscan.robust.design.
robust_design``): every vertex of the box stable with a multiloop disk margin of at least 3 dB,
each parameter's stability interval containing its range. ``--tolerance none`` gives the nominal
design. Either way the report and metrics say what the controller tolerates ("this controller
keeps the loop for f1 from A % to B %", ``robust.boundary.*``, disk margins) and what the tolerance
cost in |S| bandwidth (``design.<axis>.tolerance``).

Where the default comes from (an assumption with its reason, not a figure of the paper): f1 +-15 %
covers a sample of up to ~30 % of the moving mass (f1 ~ 1/sqrt(m): x0.88) and a piezo stiffness
drift with temperature of a few % (both directions: a sample taken off, a stiffer stack cold);
gains +-10 % cover the piezo coefficient's drift with temperature and ageing and an amplifier's
gain tolerance. The paper's own design keeps f1 within x0.749 .. 1.068 on yong2009
(``nanoscan robust``), so it does not meet the default (+15 %).
"""
from __future__ import annotations

import dataclasses
import math
import re

from nanoscan.design import design_stage
from nanoscan.errors import ConfigError, DesignError
from nanoscan.experiments.reproduce import _nested_set, record_design, step_design
from nanoscan.formats import AXES
from nanoscan.robust.design import parse_box, robust_design
from nanoscan.robust.report import tolerance_record
from nanoscan.robust.vary import vary_stage

#: The tolerance ``pipeline`` designs for unless told (module docstring: where the numbers come from).
DEFAULT_TOLERANCE = "f1=-15%:+15%,gain=-10%:+10%"
#: The multiloop disk gain margin every vertex of the box must keep [dB] (``robust_design``'s default).
MIN_DISK_MARGIN_DB = 3.0
_PCT = re.compile(r"^\s*([-+]?[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*%\s*$")


def _scale(text: str, item: str) -> str:
    """Return the scale of one end of a range: ``-15%`` -> ``0.85``; a plain number is a scale already."""
    m = _PCT.match(text)
    if m is None:
        if "%" in text:
            raise ConfigError(f"--tolerance {item!r}: {text.strip()!r} is not a percentage like -15% or +15%")
        return text
    v = float(m.group(1))
    if not (math.isfinite(v) and v > -100.0):
        raise ConfigError(f"--tolerance {item!r}: a percentage must be a finite number > -100 %; got {text.strip()!r}")
    return repr(round(1.0 + v / 100.0, 12))      # -80 % is the scale 0.2, not 0.19999999999999996


def parse_tolerance(text) -> dict | None:
    """Return the box of ``--tolerance`` (``{parameter: (low, high)}`` scales), or None for ``none``.

    Parameters
    ----------
    text : str
        ``NAME=LOW%:HIGH%`` items, comma-separated (``f1=-15%:+15%,gain=-10%:+10%``), with the
        names of ``design --robust`` (f1, gain, gain_x, gain_y, damping); plain numbers are
        scales as in ``--robust`` (``f1=0.85:1.15``). ``none``: the nominal design.

    Raises
    ------
    ConfigError
        One line naming the bad item (``parse_box``'s checks: known name, low <= 0 % <= high, ...).
    """
    spec = str(text).strip()
    if spec.lower() == "none":
        return None
    items = []
    for item in (t for t in spec.split(",") if t.strip()):
        name, eq, rng = item.partition("=")
        lo, colon, hi = rng.partition(":")
        if not eq or not colon:
            raise ConfigError(f"--tolerance {item.strip()!r}: must be NAME=LOW%:HIGH% (e.g. f1=-15%:+15%), or none")
        if name.strip() == "delay":
            raise ConfigError(f"--tolerance {item.strip()!r}: give f1, gain, gain_x, gain_y or damping "
                              "(an extra delay is checked by nanoscan robust, not designed for here)")
        if ("%" in lo) != ("%" in hi):
            raise ConfigError(f"--tolerance {item.strip()!r}: give both ends as percentages (f1=-15%:+15%) or both "
                              "as scales (f1=0.85:1.15)")
        items.append((item.strip(), f"{name.strip()}={_scale(lo, item.strip())}:{_scale(hi, item.strip())}"))
    for given, scales in items:                 # each item's refusal names the item as the user wrote it
        try:
            parse_box(scales)
        except ConfigError as exc:
            raise ConfigError(str(exc).replace("--robust", "--tolerance", 1).replace(repr(scales), repr(given))) from None
    try:
        return parse_box(",".join(scales for _, scales in items))
    except ConfigError as exc:
        raise ConfigError(str(exc).replace("--robust", "--tolerance", 1)) from None


def describe_box(box: dict) -> str:
    """Return ``f1 -15 % to +15 %, gain_x_scale -10 % to +10 %, ...`` of a box of scales."""
    words = {"f1_scale": "f1", "gain_x_scale": "X gain", "gain_y_scale": "Y gain", "damping_scale": "damping"}
    return ", ".join(f"{words.get(n, n)} {100 * (lo - 1):+g} % to {100 * (hi - 1):+g} %" for n, (lo, hi) in box.items())


def _no_design(st, spec: str, exc: DesignError):
    """The DesignError of a tolerance no controller met: what was tried, and what the nominal design keeps."""
    try:
        nominal = design_stage(st.dir / "model.json", weights=st.settings.weights, stage=st.data["stage"]).controller
        kept = f"; the nominal design: {tolerance_record(st.data['stage'], nominal)['words']}"
    except DesignError:
        kept = ""
    return DesignError(f"--tolerance {spec}: no controller tried keeps the loop over the box with "
                       f"{MIN_DISK_MARGIN_DB:g} dB of disk margin at every vertex ({exc}){kept}; give a smaller "
                       f"tolerance, or --tolerance none for the nominal design")


def design_for_tolerance(st, box: dict, spec: str):
    """Return (DesignResult with the robust controller, RobustDesign) of the run's model over ``box``."""
    stage = st.data["stage"]
    try:
        r = robust_design(stage, box, weights=st.settings.weights, source=st.dir / "model.json",
                          min_disk_margin_db=MIN_DISK_MARGIN_DB)
    except DesignError as exc:
        raise _no_design(st, spec, exc) from exc
    res = r.design
    if res is None:              # the damping/W_u knobs: the same design again, for the report's figures
        res = design_stage(vary_stage(stage, damping_scale=r.design_damping_scale), weights=st.settings.weights,
                           wu=r.wu)
    return dataclasses.replace(res, controller=r.controller), r


def _axis_record(spec, box, r, ctrl, ax) -> dict:
    """Return ``design.<axis>.tolerance``: the box, the method, the bandwidth it cost on this axis."""
    bw = ctrl.meta[ax].get("s_bandwidth_hz")
    bw0 = r.nominal.meta[ax].get("s_bandwidth_hz") if r is not None else bw
    cost = 100.0 * (1.0 - bw / bw0) if bw and bw0 else None
    return {"spec": spec, "box": None if box is None else {k: list(v) for k, v in box.items()},
            "method": "nominal (--tolerance none)" if r is None else ctrl.meta["robust"]["method"],
            "min_disk_margin_db": None if r is None else MIN_DISK_MARGIN_DB,
            "s_bandwidth_hz": bw, "nominal_s_bandwidth_hz": bw0, "bandwidth_cost_percent": cost,
            "worst_vertex_disk_margin_db": None if r is None else min(v["disk_margin_db"] for v in r.vertices)}


def record_tolerance(st, spec: str, box, r) -> str:
    """Write ``design.<axis>.tolerance``, ``robust.{boundary,disk_margin,keeps}`` and the report's tolerance section."""
    ctrl = st.data["design"].controller
    tol = tolerance_record(st.data["stage"], ctrl)
    recs = {ax: _axis_record(spec, box, r, ctrl, ax) for ax in AXES}
    for ax in AXES:
        _nested_set(st.metrics, f"design.{ax}.tolerance", recs[ax])
    st.metrics.setdefault("robust", {}).update({"boundary": tol["boundary"], "disk_margin": tol["disk_margin"],
                                                "keeps": tol["words"]})
    sec = st.report.section("Tolerance: the stage drifting from its model")
    dm = tol["disk_margin"]["input"]
    cost = "; ".join(f"{ax}: |S| bandwidth {recs[ax]['s_bandwidth_hz']:.1f} Hz (nominal "
                     f"{recs[ax]['nominal_s_bandwidth_hz']:.1f} Hz, {recs[ax]['bandwidth_cost_percent']:.0f} % less)"
                     for ax in AXES if recs[ax]["bandwidth_cost_percent"] is not None)
    if box is None:
        sec.text("Designed for the model alone (--tolerance none): nothing is paid in bandwidth, nothing is "
                 "guaranteed off the model.")
    else:
        sec.text(f"Designed for a tolerance of {describe_box(box)} (--tolerance {spec}) by {recs['x']['method']}: "
                 f"every vertex of the box stable with a multiloop disk margin of at least {MIN_DISK_MARGIN_DB:g} dB "
                 f"(worst vertex {recs['x']['worst_vertex_disk_margin_db']:.2f} dB). The tolerance cost {cost}.")
        sec.table(["vertex", "spectral radius", "disk margin [dB]"],
                  [[", ".join(f"{k} {v:g}" for k, v in e["values"].items()), f"{e['spectral_radius']:.5f}",
                    f"{e['disk_margin_db']:.2f}"] for e in r.vertices], caption="The closed loop at each vertex of the box")
    sec.text(tol["words"][0].upper() + tol["words"][1:] + f" (each alone, the others nominal). Disk margin of the "
             f"2x2 loop at the plant input: {dm['gain_db']:.2f} dB, {dm['phase_deg']:.1f} deg.")
    return tol["words"]


def step_design_tolerant(st) -> str:
    """The pipeline's design step: for ``st.data["tolerance"]`` (a box, or None: nominal), then its tolerance record."""
    spec, box = st.data["tolerance"]
    if box is None:
        detail = step_design(st)
        r = None
    else:
        res, r = design_for_tolerance(st, box, spec)
        detail = record_design(st, res)
    return f"{detail}; {record_tolerance(st, spec, box, r)}"


__all__ = ["DEFAULT_TOLERANCE", "MIN_DISK_MARGIN_DB", "describe_box", "design_for_tolerance", "parse_tolerance",
           "record_tolerance", "step_design_tolerant"]
