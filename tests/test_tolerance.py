"""``pipeline --tolerance`` (issue 22 item 5): a lab's stage designed for a declared drift by default.

Quick: the syntax and its one-line refusals, the words of a tolerance, the CLI's default kept
equal to the library's. Slow: whole pipeline runs, checked against independent figures (a
scan with every effect on at the box's weakest vertices, the nominal design recomputed by
``design_stage``, the boundary recomputed by ``nanoscan.robust.boundary``).
"""
from __future__ import annotations

import itertools
import json

import pytest
from _cli import run_nanoscan

from nanoscan.cli import experiments as cli_experiments
from nanoscan.errors import ConfigError
from nanoscan.experiments.tolerance import DEFAULT_TOLERANCE, describe_box, parse_tolerance
from nanoscan.robust.boundary import Interval
from nanoscan.robust.report import keeps_words


def test_the_default_is_f1_15_percent_and_gains_10_percent():
    box = parse_tolerance(DEFAULT_TOLERANCE)
    assert box == {"f1_scale": pytest.approx((0.85, 1.15)), "gain_x_scale": pytest.approx((0.9, 1.1)),
                   "gain_y_scale": pytest.approx((0.9, 1.1))}
    assert cli_experiments.DEFAULT_TOLERANCE == DEFAULT_TOLERANCE       # the CLI's help and default, without numpy
    assert parse_tolerance("none") is None and parse_tolerance(" None ") is None
    # the --robust syntax (scales) is the same box
    assert parse_tolerance("f1=0.85:1.15,gain=0.9:1.1") == box
    assert parse_tolerance("f1=-80%:+400%") == {"f1_scale": (0.2, 5.0)}          # the bracket's ends exactly
    assert describe_box(box) == "f1 -15 % to +15 %, X gain -10 % to +10 %, Y gain -10 % to +10 %"


@pytest.mark.parametrize("text,words", [
    ("f1=-15%:+15", "both ends as percentages"),
    ("f1=-15%", "NAME=LOW%:HIGH%"),
    ("f1=-150%:+15%", "> -100 %"),
    ("f1=+5%:+15%", "contain the nominal"),
    ("mass=-5%:+5%", "unknown parameter"),
    ("f1=-15%:+15%,f1=-5%:+5%", "given twice"),
    ("f1=-x%:+15%", "not a percentage"),
    ("delay=0:1", "an extra delay"),
    ("", "at least one"),
    ("f1=-81%:+15%", "'f1=-81%:+15%': f1_scale must lie within [0.2, 5]"),
])
def test_a_bad_tolerance_is_refused_in_one_line(text, words):
    with pytest.raises(ConfigError, match="--tolerance") as exc:
        parse_tolerance(text)
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_the_words_of_a_tolerance_are_the_interval_edges_in_percent():
    ivs = {"f1_scale": Interval("f1_scale", 0.749, 1.068),
           "gain_x_scale": Interval("gain_x_scale", 0.01, 2.1, low_limited=True)}
    assert keeps_words(ivs) == ("this controller keeps the loop for f1 from -25.1 % to +6.8 % "
                                "(the X gain from below -99.0 % to +110.0 %)")


def test_the_cli_refuses_a_bad_tolerance_before_any_work(tmp_path):
    out = tmp_path / "run"
    p = run_nanoscan("pipeline", "yong2009", "--tolerance", "f1=-15%:+15", "--out", out, "--quiet")
    assert p.returncode == 2, p.stderr
    last = p.stderr.strip().splitlines()
    assert len(last) == 1 and last[0].startswith("nanoscan pipeline: error: --tolerance") and not out.exists()


# -- whole runs (slow) ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tolerant_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tol") / "yong"
    p = run_nanoscan("pipeline", "yong2009", "--fast", "--rates", "2%", "--out", out, "--quiet")
    return out, p


@pytest.mark.slow
def test_the_default_pipeline_designs_for_the_tolerance_and_says_its_cost(tolerant_run):
    from nanoscan.design import design_stage
    from nanoscan.formats import controller_json as ctl
    from nanoscan.robust.margins import disk_margins
    from nanoscan.robust.vary import vary_stage
    from nanoscan.scan import run_scan
    from nanoscan.sim.loop import controller_ss, spectral_radius
    from nanoscan.stage import load

    out, p = tolerant_run
    assert p.returncode == 0, p.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    ctrl = ctl.load(out / "controller.json")
    stage = load("yong2009")
    nominal = design_stage(out / "model.json", weights="auto", stage=stage).controller     # --tolerance none's design
    for ax in "xy":
        t = m["design"][ax]["tolerance"]
        assert t["spec"] == DEFAULT_TOLERANCE and t["box"]["f1_scale"] == pytest.approx([0.85, 1.15])
        assert t["nominal_s_bandwidth_hz"] == pytest.approx(nominal.meta[ax]["s_bandwidth_hz"], rel=1e-9)
        assert t["s_bandwidth_hz"] == pytest.approx(m["design"][ax]["s_bandwidth_hz"], rel=1e-12)
        assert t["bandwidth_cost_percent"] == pytest.approx(
            100 * (1 - t["s_bandwidth_hz"] / t["nominal_s_bandwidth_hz"]), rel=1e-9)
        assert 0 < t["bandwidth_cost_percent"] < 100 and t["worst_vertex_disk_margin_db"] >= 3.0
    # every vertex of the box: the discrete closed loop's spectral radius below 1, and, as a witness
    # independent of that linear loop, a scan with every effect on (the C simulator's own supervision)
    # that neither diverges nor saturates at the two vertices of the lowest disk margin
    vertices = []
    for f1, gx, gy in itertools.product((0.85, 1.15), (0.9, 1.1), (0.9, 1.1)):
        st = vary_stage(stage, f1_scale=f1, gain_x_scale=gx, gain_y_scale=gy)
        assert spectral_radius(st, controller_ss(ctrl)) < 1.0
        vertices.append((disk_margins(st, ctrl)["input"]["multiloop"].gain_db, st))
    for gm, st in sorted(vertices, key=lambda v: v[0])[:2]:
        assert gm >= 3.0
        r = run_scan(st, ctrl, rate_hz=100.0, lines=16)
        # supervised (a diverging run raises DivergenceError); X stays within half the 10 um span of its
        # reference (an unstable vertex runs to ~15 um: docs/simulator.md), and no sample saturates
        assert r.saturated_samples.sum() == 0 and r.metrics.to_dict_nm()["x_rms_true_nm"] < 5000.0
    # the boundary the report states contains the box, and the words say it
    b = m["robust"]["boundary"]["f1_scale"]
    assert b["low"] <= 0.85 and b["high"] >= 1.15
    assert m["robust"]["keeps"].startswith(f"this controller keeps the loop for f1 from {100 * (b['low'] - 1):+.1f} %")
    assert m["inputs"]["tolerance"] == {"value": DEFAULT_TOLERANCE, "source": m["inputs"]["tolerance"]["source"],
                                        "default": True}
    html = (out / "report.html").read_text()
    assert "Tolerance: the stage drifting from its model" in html and m["robust"]["keeps"][1:] in html
    assert "tolerance f1=-15%:+15%,gain=-10%:+10%: this controller keeps the loop for f1" in p.stdout


@pytest.mark.slow
def test_the_nominal_pipeline_is_the_design_of_before_and_states_its_tolerance(tmp_path):
    from nanoscan.robust.boundary import boundary
    from nanoscan.formats import controller_json as ctl
    from nanoscan.stage import load

    out = tmp_path / "nominal"
    p = run_nanoscan("pipeline", "yong2009", "--fast", "--rates", "2%", "--tolerance", "none", "--out", out,
                     "--quiet")
    assert p.returncode == 0, p.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    ctrl = ctl.load(out / "controller.json")
    assert "robust" not in ctrl.meta                          # no box: the nominal design, as before
    iv = boundary(load("yong2009"), ctrl, "f1_scale")
    assert m["robust"]["boundary"]["f1_scale"]["high"] == pytest.approx(iv.high, rel=1e-9)
    assert iv.high < 1.15                                     # the nominal design does not meet the default box
    for ax in "xy":
        t = m["design"][ax]["tolerance"]
        assert t["box"] is None and t["bandwidth_cost_percent"] == 0.0


@pytest.mark.slow
def test_a_tolerance_no_controller_meets_is_one_line_exit_1_and_nothing_written(tmp_path):
    out = tmp_path / "run"
    p = run_nanoscan("pipeline", "yong2009", "--fast", "--rates", "2%", "--tolerance", "gain=-99%:+9900%",
                     "--out", out, "--quiet")
    assert p.returncode == 1, p.stderr[-3000:]
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "no controller tried keeps the loop" in lines[0], p.stderr
    assert "the nominal design: this controller keeps the loop for f1 from" in lines[0] and not out.exists()


def test_the_loop_figures_disk_margin_is_python_controls(yong2009, paper_design):
    # design.verification.disk_gain_margin_db (the vertex check of the tolerance search) against
    # python-control's disk_margins (skew 0) on the same grid, for the paper design's X loop
    import control as ct
    import numpy as np

    from nanoscan.design.verification import disk_gain_margin_db
    from nanoscan.sim.loop import controller_ss, discrete_plant

    A, B, C, D = discrete_plant(yong2009)
    Ak, Bk, Ck, Dk = controller_ss(paper_design.controller)
    T = 1.0 / yong2009.fs_hz
    L = ct.ss(Ak[:1, :1], Bk[:1, :1], Ck[:1, :1], Dk[:1, :1], T) * ct.ss(A, B[:, :1], C[:1], D[:1, :1], T)
    f = np.geomspace(1.0, yong2009.fs_hz / 2 * 0.999, 4000)
    Lf = np.squeeze(L(np.exp(2j * np.pi * f * T)))
    _, gm_db, _ = ct.disk_margins(L, 2 * np.pi * f, skew=0.0)
    ours = disk_gain_margin_db(1.0 / (1.0 + Lf))
    assert ours == pytest.approx(float(gm_db), rel=1e-9) and 3.0 < ours < 20.0


def test_verify_box_checks_the_f1_range_inside_the_box_not_only_its_corners(yong2009, paper_design, monkeypatch):
    # the loop is not monotone in f1 (examples/lab: every corner of the default box held, f1 x1.03 did
    # not), so verify_box checks search_stages' points too; an unstable one inside is named
    import numpy as np

    import nanoscan.robust.design as rd

    grid = np.linspace(0.9, 1.02, rd.SEARCH_F1_POINTS)
    seen, real = [], rd.spectral_radius
    f1_0 = min(m.freq_hz for m in yong2009.modes_of("x"))

    def rho(bad):
        def f(st, K):
            f1 = min(m.freq_hz for m in st.modes_of("x")) / f1_0
            seen.append(f1)
            return 1.5 if bad is not None and abs(f1 - bad) < 1e-9 else real(st, K)
        return f

    monkeypatch.setattr(rd, "spectral_radius", rho(None))
    ok, why, _, _ = rd.verify_box(yong2009, paper_design.controller, {"f1_scale": (0.9, 1.02)})
    assert ok, why
    assert all(any(abs(f - g) < 1e-9 for f in seen) for g in grid)                 # every point checked
    monkeypatch.setattr(rd, "spectral_radius", rho(grid[1]))                       # pretend f1 x0.92 loses the loop
    ok, why, vertices, _ = rd.verify_box(yong2009, paper_design.controller, {"f1_scale": (0.9, 1.02)})
    assert [v["spectral_radius"] < 1 for v in vertices] == [True, True]          # the corners hold
    assert not ok and why == f"box point f1_scale {grid[1]:.4g}: unstable (inside the box)"
