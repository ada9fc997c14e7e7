"""benchmarks/bench_anystage.py's evaluation checked against independent computations (issue 11 item 7).

* loop figures on the true stage against python-control's ``stability_margins`` (FRD method on a
  dense grid of python-control's own frequency response) and closed-loop poles, on another
  realization of the digital plant (``sim.loop.discrete_plant``: exact sampled sensor delays
  instead of the design's Pade + ZOH), on seeds 11 and 36 too, where the library's modal FRF
  evaluation was wrong;
* the |S| bandwidth against python-control's frequency response of 1 / (1 + L) on that plant;
* the noise floor by linearity: doubling the sensor noise doubles it;
* the lab's settings file read back by ``tomllib``; the scan verdict on hand-made figures;
* the harness on one stage through the stage route: its closed-loop scan figure equals the
  pipeline's own ``scans.<rate>.closed_loop.y_line_rms_true_nm``.

Every check that designs a controller is marked slow (about 2 min on a loaded 2-core machine).
"""
from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
from pathlib import Path

import control as ct
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import _anystage_eval as ev  # noqa: E402
import bench_anystage as bench  # noqa: E402

from nanoscan.formats import controller_json as ctl  # noqa: E402
from nanoscan.sim.loop import discrete_plant  # noqa: E402
from nanoscan.stage.family import random_stage  # noqa: E402

SEEDS = (1, 2)
#: Seeds where the library's modal FRF evaluation was wrong (11: the 2x2 coupling channel; 36: the Y loop).
HARD = (11, 36)


@pytest.fixture(autouse=True)
def _python_control_without_slycot(monkeypatch):
    """The oracle is python-control's own frequency response: with slycot importable (CI installs it)
    StateSpace.__call__ goes through slycot's TB05AD, which is wrong on these loops (seed 1's
    loop-at-a-time GM came out -0.25 dB against 7.78 dB; DESIGN.md's traps, last session's note). A
    blocked import sends python-control to its own evaluation; the designs do not use slycot
    (tests/test_design_reliability.py)."""
    monkeypatch.setitem(sys.modules, "slycot", None)


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """Return design(seed) -> (stage, controller.json path) of the model route, each seed designed once."""
    cache = {}

    def design(seed):
        if seed not in cache:
            stage = random_stage(seed)
            r = ev.run_route("model", stage, tmp_path_factory.mktemp(f"s{seed}"), seed=seed)
            assert r["ok"], r.get("error")
            cache[seed] = (stage, r["controller_json"])
        return cache[seed]
    return design


def _exact_channel(stage, i: int):
    """Return the discrete plant u_i -> v_i of the exact sampled chain (python-control StateSpace)."""
    A, B, C, D = discrete_plant(stage)
    return ct.ss(A, B[:, [i]], C[[i], :], D[[i]][:, [i]], 1.0 / stage.fs_hz)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS + HARD)
def test_margins_match_python_control_on_exact_plant(designed, seed):
    stage, path = designed(seed)
    lp = ev.loop_figures(stage, ctl.load(path))
    K = ctl.load(path)
    for i, ax in enumerate("xy"):
        L = ct.series(K.x if ax == "x" else K.y, _exact_channel(stage, i))
        # python-control's 'poly' method is inaccurate at this order (it warns and falls back to a
        # coarse grid): its FRD method on a dense grid of the exact loop instead.
        w = 2 * np.pi * np.geomspace(1.0, 0.4999 * stage.fs_hz, 5000)
        gm, pm, *_ = ct.stability_margins(ct.frd(L(np.exp(1j * w / stage.fs_hz)), w))
        assert lp[ax]["gm_db"] == pytest.approx(20 * math.log10(gm), abs=0.1)
        assert lp[ax]["pm_deg"] == pytest.approx(abs(pm), abs=0.5)
        cl = ct.feedback(L, 1)
        assert lp[ax]["stable"] == bool(np.max(np.abs(cl.poles())) < 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", (1,) + HARD)
def test_loop_at_a_time_margins_match_python_control(designed, seed):
    stage, path = designed(seed)
    K = ctl.load(path)
    lp = ev.loop_figures(stage, K)
    A, B, C, D = discrete_plant(stage)
    P = ct.ss(A, B, C, D, 1.0 / stage.fs_hz)
    zero = ct.ss([], [], [], [[0.0]], 1.0 / stage.fs_hz)
    w = 2 * np.pi * np.geomspace(1.0, 0.4999 * stage.fs_hz, 5000)
    z = np.exp(1j * w / stage.fs_hz)
    for i, ax in enumerate("xy"):
        other = ct.append(zero, K.y) if ax == "x" else ct.append(K.x, zero)
        closed = ct.feedback(P, other)                         # the other loop closed, this one open
        Kc = K.x if ax == "x" else K.y
        L = np.asarray(Kc(z)).ravel() * np.asarray(closed(z))[i, i]
        gm, pm, *_ = ct.stability_margins(ct.frd(L, w))
        assert lp[ax]["gm_lat_db"] == pytest.approx(20 * math.log10(gm), abs=0.2)
        assert lp[ax]["pm_lat_deg"] == pytest.approx(abs(pm), abs=1.0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_mimo_stability_matches_closed_loop_poles(designed, seed):
    stage, path = designed(seed)
    K = ctl.load(path)
    lp = ev.loop_figures(stage, K)
    A, B, C, D = discrete_plant(stage)
    P = ct.ss(A, B, C, D, 1.0 / stage.fs_hz)
    cl = ct.feedback(ct.series(ct.append(K.x, K.y), P), np.eye(2))
    rho = float(np.max(np.abs(cl.poles())))
    assert lp["mimo"]["stable"] == (rho < 1.0)
    assert lp["verified"] == (lp["mimo"]["stable"] and all(
        lp[ax]["stable"] and abs(lp[ax]["achieved_norm"] / lp[ax]["gamma"] - 1) <= 0.01 for ax in "xy"))


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS + HARD)
def test_s_bandwidth_matches_frequency_response(designed, seed):
    stage, path = designed(seed)
    K = ctl.load(path)
    lp = ev.loop_figures(stage, K)
    for i, ax in enumerate("xy"):
        L = ct.series(K.x if ax == "x" else K.y, _exact_channel(stage, i))
        f = np.geomspace(1.0, 0.45 * stage.fs_hz, 20000)
        S = np.abs(1.0 / (1.0 + L(np.exp(2j * np.pi * f / stage.fs_hz))))
        k = int(np.argmax(S >= 10 ** (-3 / 20)))
        assert lp[ax]["s_bw_hz"] == pytest.approx(f[k], rel=0.02)
        assert lp[ax]["bw_over_f1"] == pytest.approx(f[k] / min(m.freq_hz for m in stage.modes_of(ax)), rel=0.02)


@pytest.mark.slow
def test_noise_floor_scales_with_sensor_noise(designed):
    stage, path = designed(1)
    K = ctl.load(path)
    axes = {ax: dataclasses.replace(a, sensor=dataclasses.replace(a.sensor, noise_m_per_rthz=2 * a.sensor.noise_m_per_rthz))
            for ax, a in stage.axes.items()}
    loud = dataclasses.replace(stage, axes=axes)
    f1 = ev.scan_figures(stage, K, lines=16, seed=3)
    f2 = ev.scan_figures(loud, K, lines=16, seed=3)
    assert f2["floor_nm"] / f1["floor_nm"] == pytest.approx(2.0, rel=0.05)
    assert 0 < f1["floor_nm"] < f1["closed"]["y_line_rms_nm"]


def test_lab_settings_read_back_by_tomllib():
    stage = random_stage(5)
    s = ev.lab_settings(stage)
    assert tomllib.loads(ev.settings_toml(s)) == s
    assert s["converters"]["sample_rate_hz"] == stage.fs_hz
    assert s["axes"]["y"]["amplifier"]["gain"] == stage.axes["y"].amplifier.gain


def test_scan_verdict_exempts_only_open_loop_below_the_floor():
    def sc(ol_line, cl_line, floor, ol_ref=100.0, cl_ref=10.0):
        return {"open": {"y_line_rms_nm": ol_line, "y_ref_rms_nm": ol_ref, "x_rms_nm": 1.0},
                "closed": {"y_line_rms_nm": cl_line, "y_ref_rms_nm": cl_ref, "x_rms_nm": 2.0}, "floor_nm": floor}
    v = ev.scan_verdict(sc(0.5, 1.2, 1.0))
    assert v["exempt"] and v["y_line_win"] is None and v["ok"]
    v = ev.scan_verdict(sc(1.1, 1.2, 1.0))
    assert not v["exempt"] and v["y_line_win"] is False and not v["ok"]
    v = ev.scan_verdict(sc(5.0, 1.2, 1.0, ol_ref=1.0, cl_ref=1.2))
    assert v["y_line_win"] and not v["y_ref_win"] and not v["ok"] and not v["x_win"]


@pytest.mark.slow
def test_harness_stage_route_agrees_with_the_pipelines_scan(tmp_path):
    out = bench.run(["--n", "1", "--seed", "1", "--routes", "stage", "--fast", "--keep-metrics", "--no-paper",
                     "--work", str(tmp_path)])
    row = out["rows"][0]
    r = row["routes"]["stage"]
    assert r["ok"], r.get("error")
    sc = r["eval"]["scans"]
    (rate, m), = r["metrics"]["scans"].items()
    assert float(rate) == sc["rate_hz"]
    assert sc["closed"]["y_line_rms_nm"] == pytest.approx(m["closed_loop"]["y_line_rms_true_nm"], rel=1e-9)
    assert sc["open"]["x_rms_nm"] == pytest.approx(m["open_loop"]["x_rms_true_nm"], rel=1e-9)
    assert out["summary"]["stage"]["designed"] == 1
