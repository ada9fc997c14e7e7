"""Both axes on the yong2009 stage: acceptance of issue #5, the controller file, baselines, the CLI."""
import json

import numpy as np
import pytest
import control as ct

from nanoscan.formats import controller_json as ctl
from nanoscan.formats import lti_json as lti
from nanoscan import paper
from nanoscan.design import design_stage, DesignResult
from nanoscan.design.stage_design import siso_of
from nanoscan.design.verification import siso_loop
from nanoscan.errors import DesignError
from nanoscan.stage import load as load_stage


@pytest.fixture(scope="module")
def stage():
    return load_stage("yong2009")


@pytest.fixture(scope="module")
def result(stage):
    return design_stage(stage, weights="paper", method="hinf")


def test_acceptance_on_yong2009_with_paper_weights(result, stage):
    assert isinstance(result, DesignResult)
    # Stable on the true 2x2 stage with ZOH and the one-sample delay.
    assert result.mimo_loops["true stage"]["stable"]
    for ax in ("x", "y"):
        rec = result.axes[ax]
        assert abs(rec["achieved_norm"] / rec["gamma"] - 1) < 0.01
        assert rec["s_bandwidth_hz"] >= 250.0
        assert rec["loops"]["true stage"]["stable"]
    # Off-diagonal closed loop >= 20 dB below the DC-normalized open-loop coupling at the first resonance.
    for key in ("xy", "yx"):
        assert result.coupling[key]["reduction_db"] >= 20.0
        assert 2500 < result.coupling[key]["freq_hz"] < 2900


def test_true_stage_stability_recomputed_independently(result, stage):
    # The stage's sensor delay as a Pade approximant of another order (8 instead of 6), discretized
    # and closed outside design_stage: still stable, same bandwidth.
    G2 = stage.linear(pade_order=8)
    for i, ax in enumerate(("x", "y")):
        K = getattr(result.controller, ax)
        fig = siso_loop(siso_of(G2, i, i), K, fs_hz=stage.fs_hz, delay_samples=stage.converters.computation_delay_samples,
                        name="pade 8")
        assert fig.stable
        assert fig.s_bandwidth_hz == pytest.approx(result.axes[ax]["s_bandwidth_hz"], rel=0.05)


def test_controller_file_round_trips_with_design_record(result, tmp_path):
    path = tmp_path / "controller.json"
    ctl.save(result.controller, path)
    doc = json.loads(path.read_text())
    assert doc["format"] == "nanoscan.controller/1" and doc["fs_hz"] == 40000
    for ax in ("x", "y"):
        assert doc["meta"][ax]["gamma"] > 0 and doc["meta"][ax]["achieved_norm"] > 0
        assert doc["meta"][ax]["w_u"] > 0
        assert doc[ax]["dt"] == pytest.approx(1 / 40000)
    back = ctl.load(path)
    f = np.logspace(1, 4, 50)
    z = np.exp(2j * np.pi * f / 40e3)
    for ax in ("x", "y"):
        a, b = getattr(result.controller, ax), getattr(back, ax)
        assert np.allclose([a(zz) for zz in z], [b(zz) for zz in z], rtol=1e-12)


def test_wu_rule_picks_the_most_aggressive_passing_candidate(result):
    for ax in ("x", "y"):
        table = result.wu_rule[ax]["candidates"]
        chosen = result.wu_rule[ax]["chosen"]
        passing = sorted(float(k) for k, v in table.items() if v["passes"])
        failing = sorted(float(k) for k, v in table.items() if not v["passes"])
        assert passing and float(f"{chosen:.4g}") == passing[0]
        assert all(w < passing[0] for w in failing)
        rec = table[f"{chosen:.4g}"]
        assert rec["drive_peak_v"] <= rec["drive_limit_v"]


def test_model_json_with_design_models_designs_on_them(tmp_path, stage):
    # A nanoscan.lti/1 MODEL.json: the 2x2 model plus the paper's Eq. (2)/(3) as design models.
    G2 = stage.linear(pade_order=4)
    meta = {"design_models": {"x": lti.to_dict(ct.ss(paper.gxx())), "y": lti.to_dict(ct.ss(paper.gyy()))}}
    path = tmp_path / "model.json"
    lti.save(G2, path, meta=meta)
    res = design_stage(path, weights="paper", wu=1e-3, stage=stage)
    # Eq. (2) with W_u = 1e-3: gamma about 2.5 (issue #5).
    assert 2.0 < res.axes["x"]["gamma"] < 3.2
    assert "high-order model" in res.mimo_loops and "true stage" in res.mimo_loops
    assert res.axes["x"]["loops"]["high-order model"]["stable"]


@pytest.mark.parametrize("method", ["pi", "notch-pi"])
def test_baselines_meet_their_phase_margin_target_and_are_verified(method, stage):
    res = design_stage(stage, method=method, wu=3e-4)
    for ax in ("x", "y"):
        rec = res.axes[ax]
        target = rec["target_phase_margin_deg"]
        assert rec["phase_margin_deg"] >= target - 0.5
        assert rec["gain_margin_db"] >= 6.0 - 0.3
        assert rec["loops"]["true stage"]["stable"]
    assert res.mimo_loops["true stage"]["stable"]


def test_hinf_beats_integral_baseline_on_bandwidth(result, stage):
    pi = design_stage(stage, method="pi", wu=result.axes["x"]["w_u"])
    for ax in ("x", "y"):
        assert result.axes[ax]["s_bandwidth_hz"] > 2 * pi.axes[ax]["s_bandwidth_hz"]


def test_mimo_design_is_verified_and_decouples(stage):
    res = design_stage(stage, method="hinf-mimo", wu=3e-4)
    assert res.controller.is_mimo
    assert abs(res.axes["x"]["achieved_norm"] / res.axes["x"]["gamma"] - 1) < 0.01
    assert res.mimo_loops["true stage"]["stable"]
    for key in ("xy", "yx"):
        assert res.coupling[key]["reduction_db"] >= 20.0


def test_reduced_controller_is_reverified(stage):
    res = design_stage(stage, wu=1e-3, controller_order=8)
    for ax in ("x", "y"):
        assert res.controller.__dict__[ax].nstates <= 9
        assert res.axes[ax]["reduced_from"] > res.controller.__dict__[ax].nstates
        assert res.axes[ax]["loops"]["true stage"]["stable"]


def test_rejects_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="method must be one of"):
        design_stage("yong2009", method="lqg")
    with pytest.raises(ValueError, match="wu must be a finite constant > 0"):
        design_stage("yong2009", wu=0.0)
    one = tmp_path / "siso.json"
    lti.save(ct.ss(paper.gxx()), one)
    with pytest.raises(ValueError, match="2x2"):
        design_stage(one)


def test_cli_writes_controller_and_prints_figures(run_cli, tmp_path):
    out = tmp_path / "c.json"
    proc = run_cli("design", "yong2009", "--wu", "3e-4", "--out", out, "--figures", tmp_path / "fig")
    assert proc.returncode == 0, proc.stderr
    for name in ("design_weights.png", "design_controllers.png", "design_closed_loop.png"):
        assert (tmp_path / "fig" / name).stat().st_size > 10_000
    assert "gamma" in proc.stdout and "|S| crosses -3 dB" in proc.stdout and "reduction" in proc.stdout
    c = ctl.load(out)
    assert c.meta["x"]["gamma"] > 0 and c.meta["y"]["achieved_norm"] > 0


def test_cli_bad_input_exits_with_one_line(run_cli, tmp_path):
    proc = run_cli("design", "yong2009", "--wu", "0", "--out", tmp_path / "c.json")
    assert proc.returncode == 2 and "--wu must be a finite number in (0, 1e+09]; got 0.0" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = run_cli("design", tmp_path / "missing.json", "--out", tmp_path / "c.json")
    assert proc.returncode == 2 and "not found" in proc.stderr


def test_zoh_discretized_design_is_verified_too(stage):
    res = design_stage(stage, wu=3e-4, discretization="zoh")
    for ax in ("x", "y"):
        assert res.axes[ax]["discretization"] == "zoh"
        assert res.axes[ax]["loops"]["true stage"]["stable"]
    assert res.mimo_loops["true stage"]["stable"]


def test_reduction_that_costs_the_margins_is_refused(stage):
    # W_u = 3.16e-4 leaves 6.3 dB of gain margin on X; 8 states lose 0.8 dB of it.
    with pytest.raises(DesignError, match="margins after reduction.*ask for a higher order"):
        design_stage(stage, wu=3.16e-4, controller_order=8)
    res = design_stage(stage, wu=3.16e-4, controller_order=10)
    assert res.axes["x"]["gain_margin_db"] >= 5.5
