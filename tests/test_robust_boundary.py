"""Stability boundaries by bisection, checked against the C simulator and a dense eigenvalue grid."""
import numpy as np
import pytest

from nanoscan.errors import ConfigError, DesignError, DivergenceError
from nanoscan.robust import boundary, vary_stage
from nanoscan.robust.boundary import grid_boundary
from nanoscan.scan import run_scan
from nanoscan.sim import simulate

from test_robust_common import NO_EFFECTS, integral_controller, random_stage


def _growth(stage, ctrl) -> float:
    """Ratio of the error RMS in 0.09..0.1 s to that in 0.01..0.02 s after a step (linear run).

    A loop 3 % inside its edge decays over the 0.07 s between the windows (or reaches the round-off
    floor, counted as 0), one 3 % outside grows.
    """
    n = int(0.1 * stage.fs_hz)
    ref = np.zeros((n, 2))
    ref[10:] = [0.2e-6, 0.2e-6]
    v = simulate(stage, ref, ctrl, effects=NO_EFFECTS, supervise=False).measured - ref
    a, b = v[int(0.01 * stage.fs_hz):int(0.02 * stage.fs_hz)], v[int(0.09 * stage.fs_hz):]
    rb = float(np.sqrt(np.mean(b ** 2)))
    return 0.0 if rb < 1e-18 else rb / float(np.sqrt(np.mean(a ** 2)))


@pytest.mark.parametrize("seed", range(4))
def test_gain_and_delay_edges_match_simulator_on_random_stages(yong2009, seed):
    st = random_stage(yong2009, np.random.default_rng(300 + seed))
    ctrl = integral_controller(st, 40.0)
    iv = boundary(st, ctrl, "gain_x_scale")
    assert not iv.high_limited
    assert _growth(vary_stage(st, gain_x_scale=iv.high * 0.97), ctrl) < 0.5
    assert _growth(vary_stage(st, gain_x_scale=iv.high * 1.03), ctrl) > 2.0
    # Near the gain edge the delay margin is a few samples: its edge, checked the same way.
    hot = vary_stage(st, gain_x_scale=0.6 * iv.high, gain_y_scale=0.6 * boundary(st, ctrl, "gain_y_scale").high)
    dv = boundary(hot, ctrl, "extra_delay_samples")
    assert not dv.high_limited
    assert _growth(vary_stage(hot, extra_delay_samples=dv.high - 0.25), ctrl) < 0.5
    assert _growth(vary_stage(hot, extra_delay_samples=dv.high + 0.25), ctrl) > 2.0


def test_paper_design_f1_edges_match_scans(yong2009, paper_design):
    """Issue 14: the paper design is stable for f1 x ~0.75 .. 1.07 (scans with every effect on)."""
    ctrl = paper_design.controller
    iv = boundary(yong2009, ctrl, "f1_scale")
    assert 0.70 < iv.low < 0.80 and 1.03 < iv.high < 1.12
    for f, stable in ((iv.low * 1.015, True), (iv.low * 0.985, False), (iv.high * 0.985, True), (iv.high * 1.015, False)):
        if stable:
            r = run_scan(vary_stage(yong2009, f1_scale=f), ctrl, rate_hz=100.0, lines=64, seed=0)
            assert r.metrics.to_dict_nm()["x_rms_true_nm"] < 2000 and r.saturated_samples.sum() == 0, f
        else:   # the simulator's supervision stops a run that runs away (saturated or off its envelope);
            # the guard (the same linear loop as the boundary) is waived: the simulator is the oracle here
            with pytest.raises(DivergenceError, match="diverged"):
                run_scan(vary_stage(yong2009, f1_scale=f), ctrl, rate_hz=100.0, lines=64, seed=0,
                         allow_unstable=True)


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_bisection_agrees_with_dense_grid(yong2009, paper_design):
    ctrl = paper_design.controller
    iv = boundary(yong2009, ctrl, "f1_scale", rel_tol=1e-4)
    grid = np.linspace(0.6, 1.3, 1401)                     # 0.0005 spacing
    lo, hi = grid_boundary(yong2009, ctrl, "f1_scale", grid)
    assert abs(lo - iv.low) <= 0.0005 and abs(hi - iv.high) <= 0.0005


def test_unstable_nominal_loop_is_refused(yong2009):
    ctrl = integral_controller(yong2009, 2000.0)
    with pytest.raises(DesignError, match="nominal loop"):
        boundary(yong2009, ctrl, "f1_scale")


def test_vary_stage_rejects_bad_values(yong2009):
    with pytest.raises(ConfigError, match="unknown"):
        vary_stage(yong2009, f2_scale=1.1)
    with pytest.raises(ConfigError, match="must be > 0"):
        vary_stage(yong2009, gain_x_scale=-1.0)
    with pytest.raises(ConfigError, match="extra_delay_samples"):
        vary_stage(yong2009, extra_delay_samples=-3.0)


def test_vary_stage_scales_first_modes_only(yong2009):
    st = vary_stage(yong2009, f1_scale=0.8, gain_y_scale=1.1)
    before = {m.name: m for m in yong2009.modes}
    for m in st.modes:
        f = 0.8 if m.name in ("x1", "y1") else 1.0
        assert m.freq_hz == pytest.approx(before[m.name].freq_hz * f)
        assert m.gain[1][1] == pytest.approx(before[m.name].gain[1][1] * 1.1)
        assert m.gain[0][0] == pytest.approx(before[m.name].gain[0][0])
    # gain scale = scaling input y: the FRF's y column scales, the x column stays
    f = [100.0, 2700.0, 6000.0]
    G0, G1 = yong2009.frf(f), vary_stage(yong2009, gain_y_scale=1.1).frf(f)
    assert np.allclose(G1[:, :, 1], 1.1 * G0[:, :, 1], rtol=1e-12, atol=0)
    assert np.array_equal(G1[:, :, 0], G0[:, :, 0])
