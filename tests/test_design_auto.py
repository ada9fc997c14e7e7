"""``--weights auto`` (issue 11): the W_p crossover searched on the stage, targets, warnings; the
random stage family it is tested on."""
import re

import control as ct
import numpy as np
import pytest

from nanoscan import cli, paper
from nanoscan.design import design_stage
from nanoscan.design.auto import MarginTargets, crossover_of_paper_w_p, w_p_for_crossover
from nanoscan.stage import loads
from nanoscan.stage.family import FamilySpec, family, random_stage, stage_toml


def _frf(sys, f):
    s = ct.ss(sys)
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (s.A, s.B, s.C, s.D))
    return np.array([(C @ np.linalg.solve(2j * np.pi * fk * np.eye(A.shape[0]) - A, B) + D)[0, 0] for fk in f])


def test_w_p_of_the_search_is_eq6_at_its_crossover():
    # Eq. (6): W_p = (0.3162 s + 6283)/(s + 19.87); its |W_p| = 1 where (0.3162 w)^2 + 6283^2 = w^2 + 19.87^2.
    fc = np.sqrt((6283.0 ** 2 - 19.87 ** 2) / (1 - 0.3162 ** 2)) / (2 * np.pi)
    assert crossover_of_paper_w_p() == pytest.approx(fc, rel=1e-6)
    f = np.array([1.0, 100.0, 1000.0, 1e4, 1e5])
    got = _frf(w_p_for_crossover(fc, inv_m=0.3162), f)
    np.testing.assert_allclose(got, _frf(paper.w_p(), f), rtol=1e-6)
    assert abs(_frf(w_p_for_crossover(321.0, inv_m=0.5), [321.0])[0]) == pytest.approx(1.0, rel=1e-9)


@pytest.mark.parametrize("bad", [dict(gain_margin_db=-1.0), dict(phase_margin_deg=90.0), dict(s_peak_db=0.0),
                                 dict(gain_margin_db=float("nan"))])
def test_margin_targets_name_the_bad_value(bad):
    key = next(iter(bad))
    with pytest.raises(ValueError, match=f"margin target {key} must be in"):
        MarginTargets(**bad)


# ---- the family --------------------------------------------------------------------------------

def test_family_stages_are_valid_stage_files_within_the_documented_ranges():
    spec = FamilySpec()
    stages = family(25, seed=100)
    near = 0
    for st in stages:
        again = loads(stage_toml(st))                      # a valid stage file, read back by the loader
        f = np.array([0.0, 100.0, 1000.0])
        np.testing.assert_allclose(again.frf(f), st.frf(f), rtol=1e-6)
        fs = st.fs_hz
        assert 20e3 <= fs <= 100e3
        for ax in ("x", "y"):
            modes = [m for m in st.modes if m.name.startswith(ax)]
            assert 1 <= len(modes) <= 4
            f1 = modes[0]
            assert 500 * 0.98 <= f1.freq_hz <= fs / 10 * 1.0001
            assert all(0.002 <= m.damping <= 0.05 for m in modes)
            a = "xy".index(ax)
            o = 1 - a
            coup = 20 * np.log10(abs(f1.gain[o][a] / f1.gain[a][a]))      # other sensor / own, at mode 1
            assert -50.0 - 1e-9 <= coup <= -15.0 + 1e-9
            d = st.axes[ax].sensor.delay_s * fs
            assert 0.0 <= d <= 3.0 + 1e-9
            assert st.axes[ax].amplifier.drive in ("charge", "voltage")
        fx, fy = (next(m for m in st.modes if m.name == n).freq_hz for n in ("x1", "y1"))
        near += abs(fy / fx - 1) <= spec.near_degenerate_spread + 1e-9
    signs = {np.sign(st.dc_gain()[a, a]) for st in stages for a in (0, 1)}
    assert signs == {-1.0, 1.0}                            # either gain sign occurs
    assert near >= 5                                       # near-degenerate X/Y pairs occur
    assert random_stage(7).frf([1e3]).tolist() == random_stage(7).frf([1e3]).tolist()   # seeded


# ---- auto designs on a fixed handful of family stages -----------------------------------------

def _true_stage_oracle(stage, res):
    """Closed-loop stability and margins of each axis on the true stage, by python-control alone."""
    G = ct.ss(stage.linear())
    Gd = ct.c2d(G, 1 / stage.fs_hz, method="zoh")
    d = stage.converters.computation_delay_samples
    z = ct.tf([1.0], [1.0] + [0.0] * d, 1 / stage.fs_hz) if d else 1
    out = {}
    for i, ax in enumerate(("x", "y")):
        Gaa = ct.ss(Gd.A, Gd.B[:, [i]], Gd.C[[i], :], Gd.D[[i]][:, [i]], 1 / stage.fs_hz)
        L = ct.series(ct.ss(z), Gaa, res.designs[ax].controller_d)
        cl = ct.feedback(L, 1)
        # Margins from python-control's own state-space frequency response (its tf-based
        # stability_margins is ill-conditioned at 40 states), crossings found on a dense grid.
        f = np.logspace(0, np.log10(0.4999 * stage.fs_hz), 12000)
        Lf = np.squeeze(ct.frequency_response(L, 2 * np.pi * f).complex)
        mag, ph = np.abs(Lf), np.unwrap(np.angle(Lf))
        k = np.floor((ph + np.pi) / (2 * np.pi))
        pc = np.flatnonzero(np.diff(k) != 0)
        gm_db = min((abs(20 * np.log10(mag[i])) for i in pc), default=np.inf)
        gc = np.flatnonzero(np.diff(np.sign(mag - 1.0)) != 0)
        pm = min((abs(np.degrees(np.angle(np.exp(1j * (ph[i] + np.pi))))) for i in gc), default=np.inf)
        out[ax] = {"stable": bool(np.all(np.abs(cl.poles()) < 1)), "gm_db": gm_db, "pm_deg": pm}
    return out


@pytest.fixture(scope="module", params=[0, pytest.param(3, marks=pytest.mark.slow)])
def auto_design(request):
    stage = random_stage(request.param)
    return stage, design_stage(stage, weights="auto")


def test_auto_design_is_verified_with_margins_on_the_true_stage(auto_design):
    stage, res = auto_design
    assert res.mimo_loops["true stage"]["stable"]
    oracle = _true_stage_oracle(stage, res)
    for ax in ("x", "y"):
        rec = res.axes[ax]
        assert abs(rec["achieved_norm"] / rec["gamma"] - 1) <= 0.01
        assert oracle[ax]["stable"]
        # Targets of issue 11 on the true stage; python-control's margins agree with ours.
        assert oracle[ax]["gm_db"] >= 6.0 - 0.1 and oracle[ax]["pm_deg"] >= 40.0
        assert rec["loops"]["true stage"]["phase_margin_deg"] == pytest.approx(oracle[ax]["pm_deg"], abs=1.0)
        assert rec["loops"]["true stage"]["gain_margin_db"] == pytest.approx(oracle[ax]["gm_db"], abs=0.2)
        assert rec["controller_stable"]


def test_auto_design_records_the_search_and_reaches_the_bandwidth(auto_design):
    stage, res = auto_design
    for ax in ("x", "y"):
        wa = res.controller.meta[ax]["weights_auto"]
        assert set(wa) >= {"bandwidth_hz", "fraction_of_f1", "trace"}
        assert wa["bandwidth_hz"] == pytest.approx(wa["fraction_of_f1"] * wa["first_resonance_hz"], rel=1e-9)
        assert any(t["passes"] and t["bandwidth_hz"] == pytest.approx(wa["bandwidth_hz"]) for t in wa["trace"])
        f1 = min(m.freq_hz for m in stage.modes_of(ax))
        assert res.axes[ax]["loops"]["true stage"]["s_bandwidth_hz"] >= 0.08 * f1      # issue 11: none under 8 %
        assert res.axes[ax]["loops"]["true stage"]["s_peak_db"] <= 6.0 + 0.2


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_a_target_that_cannot_be_met_is_named_and_the_best_design_returned(tmp_path, capsys):
    out = tmp_path / "c.json"
    assert cli.main(["design", "yong2009", "--weights", "auto", "--pm-deg", "89", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    warn = [ln for ln in cap.err.splitlines() if ln.startswith("nanoscan design: warning:")]
    assert warn and all("phase margin" in w and "< 89 deg" in w for w in warn)
    assert out.exists()
    import json
    meta = json.loads(out.read_text())["meta"]
    # Each axis either meets 89 deg on every verification loop (the notch variant can, on x) or
    # returns the fallback with a warning that names the phase margin as what binds.
    missed = 0
    for ax in ("x", "y"):
        wa = meta[ax]["weights_auto"]
        pms = [v["phase_margin_deg"] for v in meta[ax]["loops"].values()]
        if wa["binding"] is None:
            assert min(pms) >= 89.0
        else:
            missed += 1
            assert "phase margin" in wa["binding"] and any(f"axis {ax}:" in w for w in warn)
    assert missed >= 1 and len(warn) == missed


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_a_stricter_phase_margin_target_is_met(tmp_path):
    res = design_stage("yong2009", weights="auto", margin_targets=MarginTargets(phase_margin_deg=55.0))
    for ax in ("x", "y"):
        assert res.axes[ax]["loops"]["true stage"]["phase_margin_deg"] >= 55.0
        assert res.axes[ax]["weights_auto"]["binding"] is None


# ---- misplaced paper weights -------------------------------------------------------------------

def test_paper_weights_on_another_stage_warn_in_one_line():
    # Family stage 14: first modes at 1336 Hz (x) and 1659 Hz (y); Eq. (4)/(5) centre at
    # sqrt(2.878e8)/(2 pi) = 2700 Hz. (Seed chosen as the first family stage with both first modes
    # in 1.2-1.9 kHz on which the paper's weights still design.)
    st = random_stage(14)
    res = design_stage(st, weights="paper")
    warn = [w for w in res.warnings if w.startswith("paper weights")]
    assert len(warn) == 1 and "\n" not in warn[0] and "--weights auto" in warn[0]
    assert re.search(r"x: centre 2700 Hz", warn[0]) and re.search(r"y: centre 2700 Hz", warn[0])
    peaks = [float(v) for v in re.findall(r"peak (\d+) Hz", warn[0])]
    # The first coupling peak of both channels is the stage's lowest mode, x1 at 1336.486 Hz (the
    # stage file): each mode couples both channels (rank-one gains), and x1 is within 20 dB of the largest.
    x1 = next(m for m in st.modes if m.name == "x1").freq_hz
    assert x1 == pytest.approx(1336.486)
    np.testing.assert_allclose(peaks, [x1, x1], rtol=0.01)


def test_paper_weights_on_the_paper_stage_do_not_warn():
    res = design_stage("yong2009", weights="paper", wu=3e-4)
    assert not any(w.startswith("paper weights") for w in res.warnings)


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
@pytest.mark.parametrize("seed", [12, 15])
def test_the_notch_variant_lifts_an_axis_whose_resonance_the_plain_weights_cannot_hold(seed):
    # Family seeds 12 and 15, axis x: lightly damped first modes at fs/11 and fs/16. The plain weights
    # give a conditionally stable loop there (a downward gain margin) unless W_u is so large that the
    # design collapses to ~2 % of f1 (issue 11). The notch variant's T weight keeps |T| <= 1/2 over the
    # modes; the chosen design must be the notch one, reach >= 8 % of f1 with GM >= 6 dB and PM >= 40 deg
    # on the true stage, and beat every plain candidate of the trace.
    stage = random_stage(seed)
    res = design_stage(stage, weights="auto")
    wa = res.controller.meta["x"]["weights_auto"]
    assert wa["t_weight"] is True and "w_t" in res.controller.meta["x"]["weights_tf"]
    loop = res.axes["x"]["loops"]["true stage"]
    f1 = min(m.freq_hz for m in stage.modes_of("x"))
    assert loop["s_bandwidth_hz"] >= 0.08 * f1
    assert loop["gain_margin_db"] >= 6.0 and loop["phase_margin_deg"] >= 40.0
    assert res.axes["x"]["controller_stable"]
    plain = [t["s_bandwidth_hz"] for t in wa["trace"] if t["passes"] and not t["notch"]]
    assert plain and max(plain) < loop["s_bandwidth_hz"]
    assert abs(res.axes["x"]["achieved_norm"] / res.axes["x"]["gamma"] - 1) <= 0.01


def test_the_tustin_prewarp_at_the_right_mode_keeps_the_digital_loop_of_the_continuous_design():
    # Family seed 28, x: lightly damped modes at 4.33 kHz (0.0027) and 5.74 kHz (0.0021), fs 78.8 kHz.
    # Pre-warped at f1 (4.33 kHz) the Tustin map moves the 5.74 kHz notch by 0.7 % (three half-power
    # widths) and the digital loop's |S| peak rises to ~8 dB; pre-warped by the rule ("modes") the
    # digital loop keeps the continuous loop's |S| peak. Oracle: the continuous loop with the exact
    # delay e^{-s tau} (computation delay + half a sample of hold), not the Pade of the design.
    from _design_cases import notch_case
    from nanoscan.design.axis import _implement
    from nanoscan.design.frequency import frf
    from nanoscan.design.synth import hinfsyn
    from nanoscan.design.verification import siso_loop

    c = notch_case(28, "x", 0.03, 1e-3)
    su, G, tau, gp = c.su, c.G, c.tau, c.gp
    syn = hinfsyn(gp.P, 1, 1)
    f = np.geomspace(10.0, 0.499 * su.fs_hz, 20000)
    K, _, _, _ = _implement(syn.controller, G, su.fs_hz)
    L = frf(G, f)[:, 0, 0] * frf(K, f)[:, 0, 0] * np.exp(-2j * np.pi * f * tau)
    s_peak_c = 20 * np.log10(np.max(1 / np.abs(1 + L)))
    peaks = {}
    for rule in ("f1", "modes"):
        _, Kd, _, pre = _implement(syn.controller, G, su.fs_hz, prewarp=rule)
        peaks[rule] = (siso_loop(G, Kd, fs_hz=su.fs_hz, delay_samples=su.delay_samples).s_peak_db, pre)
    assert abs(peaks["modes"][0] - s_peak_c) < 1.0
    assert peaks["f1"][0] > s_peak_c + 3.0                        # the case is real
    assert peaks["modes"][1] == pytest.approx(5737.0, rel=0.01)   # pre-warped at the x mode


def test_w_t_has_its_documented_gains_and_crossover():
    from nanoscan.design.auto import w_t_for_crossover
    W = w_t_for_crossover(300.0)
    assert abs(_frf(W, [2.5 * 300.0])[0]) == pytest.approx(1.0, rel=1e-9)      # |W_t| = 1 at 2.5 x the crossover
    assert abs(_frf(W, [1e-3])[0]) == pytest.approx(0.01, rel=1e-4)              # DC gain
    assert abs(_frf(W, [1e9])[0]) == pytest.approx(2.0, rel=1e-4)                # high-frequency gain
    with pytest.raises(ValueError, match="crossover_hz"):
        w_t_for_crossover(-1.0)


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
@pytest.mark.parametrize("seed, axis", [(28, "x"), (34, "x"), (10, "x")])
def test_recorded_margins_on_the_true_stage_hold_on_a_dense_grid(seed, axis):
    # The design's loop figures come from a 3,000-point log grid refined across the plant's and the
    # controller's lightly damped modes and around each crossing; bench_anystage found them 0.2-4 dB
    # optimistic before (seed 28 x: 8.0 dB recorded, 4.2 dB true). Reference: the same loop on
    # 40,000 log-spaced points (brute force), which must agree and meet the 6 dB / 40 deg targets.
    from nanoscan.design.stage_design import siso_of
    from nanoscan.design.verification import siso_loop

    stage = random_stage(seed)
    res = design_stage(stage, weights="auto")
    i = "xy".index(axis)
    rec = res.axes[axis]["loops"]["true stage"]
    f = np.geomspace(0.1, 0.4995 * stage.fs_hz, 40000)
    dense = siso_loop(siso_of(stage.linear(), i, i), res.designs[axis].controller_d, fs_hz=stage.fs_hz,
                      delay_samples=res.delay_samples, f_hz=f)
    assert rec["gain_margin_db"] == pytest.approx(dense.gain_margin_db, abs=0.05)
    assert rec["phase_margin_deg"] == pytest.approx(dense.phase_margin_deg, abs=0.1)
    assert rec["s_peak_db"] == pytest.approx(dense.s_peak_db, abs=0.05)
    assert dense.gain_margin_db >= 6.0 and dense.phase_margin_deg >= 40.0


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_margins_hold_with_the_other_loop_closed():
    # Family seed 27: y had PM 45.7 deg alone but 39.7 deg with the x loop closed (bench_anystage);
    # design_stage now redesigns that axis with its targets raised by the shortfall. Reference: the
    # loop-at-a-time loops from robust.margins.sensitivities (the exact sampled 2x2 stage and the
    # controller file), l_i = 1 / [S_input]_ii - 1, on 40,000 points.
    from nanoscan.design.verification import margins
    from nanoscan.robust.margins import sensitivities

    stage = random_stage(27)
    res = design_stage(stage, weights="auto")
    assert res.axes["y"]["weights_auto"]["loop_at_a_time"]["shortfall_pm_deg"] > 0
    f = np.geomspace(0.1, 0.4995 * stage.fs_hz, 40000)
    Si = sensitivities(stage, res.controller, f)["input"]
    for i, ax in enumerate("xy"):
        gm, _, pm, _, _ = margins(1.0 / Si[:, i, i] - 1.0, f)
        assert gm >= 6.0 and pm >= 40.0, (ax, gm, pm)
        f1 = min(m.freq_hz for m in stage.modes_of(ax))
        assert res.axes[ax]["loops"]["true stage"]["s_bandwidth_hz"] >= 0.08 * f1
