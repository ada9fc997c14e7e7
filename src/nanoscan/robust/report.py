"""``report_section``: the robustness figures of a design for ``reproduce``'s report and metrics.json."""
from __future__ import annotations

import time

from nanoscan.formats import jsonable
from nanoscan.robust.boundary import boundary
from nanoscan.robust.margins import disk_margins
from nanoscan.robust.montecarlo import Distribution, monte_carlo
from nanoscan.sim.loop import controller_ss


#: the parameters a tolerance statement names, with their words
TOLERANCE_PARAMETERS = {"f1_scale": "f1", "gain_x_scale": "the X gain", "gain_y_scale": "the Y gain"}


def _percent(iv, side: str) -> str:
    """Return the edge of ``iv`` as a signed percentage, with 'beyond' where the search bracket ended still stable."""
    v, limited = (iv.low, iv.low_limited) if side == "low" else (iv.high, iv.high_limited)
    text = f"{100.0 * (v - 1.0):+.1f} %"
    return (("below " if side == "low" else "beyond ") + text) if limited else text


def keeps_words(intervals: dict) -> str:
    """Return "this controller keeps the loop for f1 from A % to B % (the X gain from ...)" of boundary intervals."""
    parts = [f"{TOLERANCE_PARAMETERS[n]} from {_percent(iv, 'low')} to {_percent(iv, 'high')}"
             for n, iv in intervals.items() if n in TOLERANCE_PARAMETERS]
    if not parts:
        return ""
    head, rest = parts[0], parts[1:]
    return f"this controller keeps the loop for {head}" + (f" ({'; '.join(rest)})" if rest else "")


def tolerance_record(stage, controller, *, K=None) -> dict:
    """Return the tolerance of ``controller`` on ``stage``: multiloop disk margins, boundaries and their words.

    Returns
    -------
    dict
        ``disk_margin.{input,output}.{gain_db,phase_deg,freq_hz}`` (multiloop, the 2x2 loop),
        ``boundary.{f1_scale,gain_x_scale,gain_y_scale}.{low,high,low_limited,high_limited}``
        (``nanoscan.robust.boundary``: the stability edges alone), ``words`` (``keeps_words``),
        ``intervals`` (the Interval objects, not JSON).
    """
    K = controller_ss(controller) if K is None else K
    dm = disk_margins(stage, controller)
    disk = {side: {"gain_db": d["multiloop"].gain_db, "phase_deg": d["multiloop"].phase_deg,
                   "freq_hz": d["multiloop"].freq_hz} for side, d in dm.items()}
    ivs = {p: boundary(stage, controller, p, ctrl=K) for p in TOLERANCE_PARAMETERS}
    return {"disk_margin": disk, "intervals": ivs, "words": keeps_words(ivs),
            "boundary": {p: {"low": iv.low, "high": iv.high, "low_limited": iv.low_limited,
                             "high_limited": iv.high_limited} for p, iv in ivs.items()}}


def report_section(stage, controller, *, points: int = 200, spread: float = 0.1, rate_hz: float = 100.0,
                   lines: int = 64, seed: int = 0) -> dict:
    """Return the ``robust.*`` record of ``controller`` on ``stage`` (issue 14 item 7).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
    controller : nanoscan.formats.Controller
    points : int
        Stages of the Monte Carlo (default 200: about 5 s of scans on one core).
    spread : float
        Half-width of the uniform spread of the first-mode frequency and both input gains (0.1: +-10 %).
    rate_hz, lines : float, int
        The Monte Carlo's scans (Table 1's 100 Hz; 64 lines keep it short, the Y line RMS per line
        is the same statistic as in 256-line scans).
    seed : int
        Seed of the draws (the simulator's seed is 0 for every point).

    Returns
    -------
    dict
        ``disk_margin.{input,output}.{gain_db,phase_deg}`` (multiloop),
        ``boundary.{f1_scale,gain_x_scale,gain_y_scale}.{low,high}``,
        ``montecarlo.{points,spread,rate_hz,lines,fraction_unstable,fraction_diverged,y_line_rms_nm,x_rms_nm}``,
        ``text`` (lines for the HTML report) and ``time_s``; JSON values only.
    """
    t0 = time.perf_counter()
    tol = tolerance_record(stage, controller)
    disk, ivs = tol["disk_margin"], tol["intervals"]
    dists = [Distribution(p, 1.0, spread, "uniform") for p in ivs]
    mc = monte_carlo(stage, controller, dists, points, seed=seed, rate_hz=rate_hz, lines=lines)
    s = mc.summary
    text = [f"disk margin (2x2 loop, plant input): {disk['input']['gain_db']:.2f} dB, {disk['input']['phase_deg']:.1f} deg"]
    text += [iv.text() for iv in ivs.values()]
    text.append(tol["words"][0].upper() + tol["words"][1:] + ".")
    y = s["y_line_rms_nm"] or {}
    text.append(f"Monte Carlo, {points} stages, f1 and gains +-{spread * 100:g} % uniform, {rate_hz:g} Hz: "
                f"{s['fraction_diverged'] * 100:.1f} % lose the loop; Y line RMS median "
                f"{y.get('median', float('nan')):.2f} nm, p95 {y.get('p95', float('nan')):.2f} nm")
    return jsonable({
        "disk_margin": disk,
        "boundary": tol["boundary"],
        "montecarlo": {"points": points, "spread": spread, "law": "uniform", "rate_hz": rate_hz, "lines": lines,
                       "seed": seed, **{k: v for k, v in s.items() if k != "points"}},
        "text": text, "time_s": time.perf_counter() - t0})
