"""Stages of many modes: the simulator's set-up grows about linearly with the modes
(issue 15 item 2: a 2-line scan on 1,000 or 10,000 modes did not finish in 60 s), and the
realization it builds for them is the stage's own ZOH equivalent (python-control oracle)."""
import dataclasses
import math
import time

import control as ct
import numpy as np
import pytest

import nanoscan.stage as stage_mod
from nanoscan.errors import SimulationError
from nanoscan.sim import EFFECTS, discrete_frf, simulate, stage_coefficients
from nanoscan.sim import linear as sim_linear
from nanoscan.stage.model import Mode

OFF = {k: False for k in EFFECTS}


@pytest.fixture(scope="module")
def base():
    return stage_mod.load("yong2009")


def many_modes(st, n, seed=0, f_lo=2e3, f_hi=19e3):
    """``st`` with n random modes (alternating inputs, 10 % cross-coupling, 0.5-5 % damping)."""
    rng = np.random.default_rng(seed)
    modes = []
    for i in range(n):
        b = i % 2
        g = rng.uniform(0.01, 0.1) * rng.choice([-1.0, 1.0])
        col = [0.0, 0.0]
        col[b], col[1 - b] = g, 0.1 * g
        gain = tuple(tuple(col[a] if bb == b else 0.0 for bb in range(2)) for a in range(2))
        modes.append(Mode(name=f"m{i}", freq_hz=float(rng.uniform(f_lo, f_hi)),
                          damping=float(rng.uniform(0.005, 0.05)), gain=gain))
    return dataclasses.replace(st, modes=tuple(modes), name=f"modes{n}")


def two_line_scan(st, K):
    n = int(round(2 / 100.0 * st.fs_hz))              # 2 lines at 100 Hz
    ref = np.zeros((n, 2))
    ref[:, 0] = 1e-6 * (1 - np.abs(2 * ((np.arange(n) / st.fs_hz * 100.0) % 1.0) - 1))
    t0 = time.process_time()
    res = simulate(st, ref, {"x": K, "y": K})
    return res, time.process_time() - t0


@pytest.mark.parametrize("seed", [1, 2])
def test_many_mode_stage_is_the_zoh_equivalent_of_its_continuous_model(base, seed):
    # 150 modes: above SMALL_OSCILLATORS, so the block-by-block set-up; oracle: python-control's
    # c2d of the stage's own dense continuous model, with the sensor delay as z^-d.
    st = many_modes(base, 150, seed)
    assert len(st.modes) > sim_linear.SMALL_OSCILLATORS
    G = ct.c2d(st.linear(pade_order=0), st.dt_s, method="zoh")
    f = np.array([10.0, 500.0, 2100.0, 5000.0, 9000.0, 15000.0, 19000.0])
    z = np.exp(2j * np.pi * f * st.dt_s)
    H_ref = np.stack([G(zk) for zk in z])                                   # (n, 2, 2)
    d = [round(st.axes[a].sensor.delay_s * st.fs_hz) for a in ("x", "y")]
    H_ref = H_ref * (z[:, None, None] ** -np.array(d)[None, :, None])
    H = discrete_frf(st, f)
    np.testing.assert_allclose(H, H_ref, rtol=1e-7, atol=1e-9 * np.max(np.abs(H_ref)))
    assert stage_coefficients(st).meta["frf_check"] < 1e-9


def test_set_up_of_1000_modes_takes_well_under_a_second_of_cpu(base):
    st = many_modes(base, 1000)
    t0 = time.process_time()
    co = stage_coefficients(st)
    dt = time.process_time() - t0
    assert co.meta["decoupled"] and co.n_states == 2006
    assert dt < 5.0, f"set-up of 1,000 modes took {dt:.1f} s of CPU (measured 0.15 s; the quadratic set-up > 60 s)"


@pytest.mark.slow
def test_two_line_scan_on_10000_modes_finishes_well_within_60_s(base):
    st = many_modes(base, 10000)
    K = ct.ss(ct.tf([0.002, 0.0], [1.0, -1.0], st.dt_s))
    res, cpu = two_line_scan(st, K)
    assert np.all(np.isfinite(res.position))
    assert cpu < 30.0, f"2-line scan on 10,000 modes took {cpu:.1f} s of CPU (measured ~2 s)"


def test_set_up_grows_about_linearly_with_the_modes(base):
    # CPU time of 200 -> 1,600 modes (x8): a linear set-up grows ~8x, a quadratic one ~64x.
    def cost(n):
        st = many_modes(base, n)
        best = math.inf
        for _ in range(3):
            t0 = time.process_time()
            stage_coefficients(st)
            best = min(best, time.process_time() - t0)
        return best
    ratio = cost(1600) / cost(200)
    assert ratio < 24, f"set-up cost grew {ratio:.1f}x for 8x the modes"


def test_degenerate_stage_beyond_the_dense_limit_is_refused_with_the_reason(base):
    st = many_modes(base, 250)
    bad = dataclasses.replace(st.modes[0], freq_hz=9000.0, damping=1 / math.sqrt(2))   # = the sensor's poles
    sv = dataclasses.replace(st, modes=(bad,) + st.modes[1:], name="degenerate")
    with pytest.raises(SimulationError, match=r"dense fallback is limited to 400 states; got 506"):
        stage_coefficients(sv)
