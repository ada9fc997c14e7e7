"""The discrete loop of nanoscan.sim.loop against the C simulator (the oracle) on random stages."""
import numpy as np
import pytest
import scipy.signal as sig

from nanoscan.sim.loop import chain, closed_loop_a, controller_ss, discrete_plant
from nanoscan.sim import simulate, simulate_drive

from test_robust_common import NO_EFFECTS, integral_controller, random_stage


def _dlsim(sys, u):
    A, B, C, D = sys
    x = np.zeros(A.shape[0])
    y = np.empty((u.shape[0], C.shape[0]))
    for k in range(u.shape[0]):
        y[k] = C @ x + D @ u[k]
        x = A @ x + B @ u[k]
    return y


@pytest.mark.parametrize("seed", range(6))
def test_chain_matches_exact_frf_without_delay(yong2009, seed):
    st = random_stage(yong2009, np.random.default_rng(seed))
    ch = chain(st)
    f = np.array([3.0, 300.0, 2500.0, 6100.0, 15e3])
    s = 2j * np.pi * f
    G = np.array([ch.C @ np.linalg.solve(si * np.eye(ch.A.shape[0]) - ch.A, ch.B) + ch.D for si in s])
    G = G * np.exp(-s[:, None, None] * ch.delay_s[None, :, None])
    ref = st.frf(f)                                  # stage.frf: closed form with the exact delay
    assert np.max(np.abs(G - ref)) < 1e-9 * np.max(np.abs(ref))


@pytest.mark.parametrize("seed", range(6))
def test_open_loop_plant_equals_simulator_drive(yong2009, seed):
    """Fractional sensor delays (quarter samples) included: the simulator runs at oversample 4."""
    rng = np.random.default_rng(100 + seed)
    st = random_stage(yong2009, rng)
    u = 0.05 * rng.standard_normal((3000, 2))
    sim = simulate_drive(st, u, effects=dict(NO_EFFECTS, delay=False))
    y = _dlsim(discrete_plant(st, computation_delay_samples=0), u)
    assert np.max(np.abs(y - sim.measured_v)) < 1e-9 * np.max(np.abs(sim.measured_v))


@pytest.mark.parametrize("seed", range(4))
def test_closed_loop_equals_simulator_loop(yong2009, seed):
    rng = np.random.default_rng(200 + seed)
    st = random_stage(yong2009, rng)
    ctrl = integral_controller(st, 15.0)
    n = 4000
    ref = np.zeros((n, 2))
    ref[50:] = [1e-6, -0.5e-6]
    sim = simulate(st, ref, ctrl, effects=NO_EFFECTS)
    P, K = discrete_plant(st), controller_ss(ctrl)
    # Reference in sensor volts enters the controller: x_cl+ = A_cl x_cl + [0; Bk] r_v
    Acl = closed_loop_a(P, K)
    np_ = P[0].shape[0]
    Bcl = np.vstack([P[1] @ K[3], K[1]])
    Ccl = np.hstack([P[2], np.zeros((2, K[0].shape[0]))])
    r_v = ref / np.array([st.sensor_gain(a) for a in ("x", "y")])
    _, y, _ = sig.dlsim((Acl, Bcl, Ccl, np.zeros((2, 2)), 1.0 / st.fs_hz), r_v)
    assert np_ > 0
    assert np.max(np.abs(y - sim.measured_v)) < 1e-8 * np.max(np.abs(sim.measured_v))
