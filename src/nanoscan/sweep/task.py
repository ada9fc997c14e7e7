"""One sweep point as a task: build its stage and controller, scan, return one table row.

Tasks run in dask worker processes; the stage, the controller file and designs are cached per
process (a design is made once per distinct set of design settings, and per stage point with
``design.on = "point"``). Every failure of a point (bad values, design error, simulator error)
becomes the row's ``error``; nothing a point does stops the sweep.
"""
from __future__ import annotations

import functools
import math
import time
import traceback

from nanoscan.formats import controller_json as controller_file
from nanoscan.design import design_stage
from nanoscan.robust.montecarlo import METRICS, scan_point
from nanoscan.sim.loop import controller_ss
from nanoscan.robust.vary import vary_stage
from nanoscan.stage import load as load_stage
from nanoscan.sweep.spec import Spec, point_values


@functools.lru_cache(maxsize=8)
def _stage(path: str, digest):
    return load_stage(path)


@functools.lru_cache(maxsize=8)
def _controller_file(path: str, digest):
    ctrl = controller_file.load(path)
    return ctrl, controller_ss(ctrl)


@functools.lru_cache(maxsize=32)
def _designed(stage_path: str, digest, stage_values: tuple, settings: tuple):
    stage = vary_stage(_stage(stage_path, digest), **dict(stage_values))
    ctrl = design_stage(stage, **dict(settings)).controller
    return ctrl, controller_ss(ctrl)


def _split(doc: dict, values: dict) -> tuple:
    stage_v, scan_v, design_v = {}, dict(doc["scan"]), {}
    for k, v in values.items():
        kind = doc["parameters"][k]["kind"]
        if kind == "stage":
            stage_v[k] = v
        elif kind == "scan":
            scan_v[k] = v
        else:
            design_v[k[len("design."):]] = v
    return stage_v, scan_v, design_v


def _controller(doc: dict, stage_v: dict, design_v: dict):
    if doc["controller"] is not None:
        return _controller_file(doc["controller"], doc["controller_sha256"])
    settings = {k: v for k, v in (doc["design"] or {}).items() if k != "on"}
    settings.update(design_v)
    on_point = (doc["design"] or {}).get("on", "nominal") == "point"
    stage_key = tuple(sorted(stage_v.items())) if on_point else ()
    return _designed(doc["stage"], doc["stage_sha256"], stage_key, tuple(sorted(settings.items())))


def _flag(v):
    """True/False, or None for a point that never got that far (NaN)."""
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else bool(v)


def run_point(doc: dict, index: int) -> dict:
    """Return the table row of point ``index`` of the spec ``doc`` (a ``Spec.doc``).

    Parameters
    ----------
    doc : dict
        The canonical spec.
    index : int
        Point number (0-based).

    Returns
    -------
    dict
        ``point``, the parameter values, ``METRICS`` (NaN on error), ``error`` ("" if none),
        ``time_s`` (wall time of the point) and ``spec_hash``.
    """
    spec = Spec(doc)
    t0 = time.perf_counter()
    values = point_values(spec, index)
    row = {"point": int(index), **values, **dict.fromkeys(METRICS, math.nan), "error": ""}
    try:
        stage_v, scan_v, design_v = _split(doc, values)
        stage = _stage(doc["stage"], doc["stage_sha256"])
        ctrl, ctrl_ss = _controller(doc, stage_v, design_v)
        m = scan_point(stage, ctrl, stage_v, rate_hz=float(scan_v["rate_hz"]), lines=int(scan_v["lines"]),
                       range_m=float(scan_v["range_m"]), seed=int(scan_v["seed"]), ctrl=ctrl_ss)
        row.update(m)
    except Exception as exc:  # noqa: BLE001 -- a point's failure is data: recorded, never raised
        last = traceback.extract_tb(exc.__traceback__)[-1]
        row["error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''} ({last.name})"
    row["diverged"] = _flag(row["diverged"])
    row["loop_stable"] = _flag(row["loop_stable"])
    row["time_s"] = time.perf_counter() - t0
    row["spec_hash"] = spec.hash
    return row


def run_batch(doc: dict, indices) -> list:
    """Return the rows of the points ``indices`` (a list of ints), in order."""
    return [run_point(doc, int(i)) for i in indices]
