"""simulate(..., u_ff=...): a feedforward DAC input added to the controller output, checked
against a python-control closed loop with that extra input (an independent oracle)."""
import dataclasses
import math

import control as ct
import numpy as np
import pytest
import scipy.signal as sig

import nanoscan.stage as stage_mod
from nanoscan.sim import EFFECTS, simulate
from nanoscan.stage.model import Mode

OFF = {k: False for k in EFFECTS}


@pytest.fixture(scope="module")
def base():
    return stage_mod.load("yong2009")


def random_stage(base, seed):
    """yong2009 with 1-3 random modes per input (1-9 kHz, 0.5-5 % damping, random coupling)."""
    rng = np.random.default_rng(seed)
    modes = []
    for b in range(2):
        for i in range(int(rng.integers(1, 4))):
            g = rng.uniform(0.3, 2.0) * rng.choice([-1.0, 1.0])
            col = [0.0, 0.0]
            col[b], col[1 - b] = g, rng.uniform(-0.2, 0.2) * g
            gain = tuple(tuple(col[a] if bb == b else 0.0 for bb in range(2)) for a in range(2))
            modes.append(Mode(name=f"m{b}{i}", freq_hz=float(rng.uniform(1e3, 9e3)),
                              damping=float(rng.uniform(0.005, 0.05)), gain=gain))
    ft = tuple(tuple(float(v) for v in row) for row in rng.uniform(-0.05, 0.05, (2, 2)))
    return dataclasses.replace(base, modes=tuple(modes), feedthrough=ft, name=f"random{seed}")


def lag(dt, gain, f_hz):
    p = math.exp(-2 * math.pi * f_hz * dt)
    return ct.ss(ct.tf([gain * (1 - p), 0.0], [1.0, -p], dt))


def oracle(st, Kx, Ky, r_v, u_ff, delay):
    """v and u of u = z^-delay (u_ff + K (r - v)), v = z^-d G u (G: c2d ZOH of the stage)."""
    dt = st.dt_s
    G = ct.c2d(st.linear(pade_order=0), dt, method="zoh")
    d = [round(st.axes[a].sensor.delay_s / dt) for a in ("x", "y")]
    zinv = lambda n: ct.ss(ct.tf([1.0], [1.0] + [0.0] * n, dt)) if n else ct.ss([], [], [], [[1.0]], dt)
    Gd = ct.series(G, ct.append(zinv(d[0]), zinv(d[1])))
    P = ct.series(ct.append(zinv(1), zinv(1)), Gd) if delay else Gd     # (u_ff + K e) -> v
    K = ct.append(Kx, Ky)
    _, Kr, _ = sig.dlsim((K.A, K.B, K.C, K.D, dt), r_v)                # K r (linear: superposition)
    c_in = u_ff + Kr                                                      # c = u_ff + K r - K v
    T = ct.feedback(P, K)                                                 # c_in -> v
    _, v, _ = sig.dlsim((T.A, T.B, T.C, T.D, dt), c_in)
    _, Kv, _ = sig.dlsim((K.A, K.B, K.C, K.D, dt), v)
    c = c_in - Kv
    u = np.vstack([np.zeros((1, 2)), c[:-1]]) if delay else c
    return v, u


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("delay", [False, True])
def test_feedforward_input_matches_closed_loop_oracle(base, seed, delay):
    st = random_stage(base, seed) if seed else base
    dt = st.dt_s
    rng = np.random.default_rng(10 + seed)
    n = 3000
    t = np.arange(n) * dt
    ref = np.c_[1e-6 * np.sin(2 * np.pi * 50 * t), 0.5e-6 * np.sign(np.sin(2 * np.pi * 80 * t))]
    u_ff = np.cumsum(rng.normal(size=(n, 2)), axis=0) * 1e-3
    Kx, Ky = lag(dt, 0.05, 300.0), lag(dt, -0.04, 200.0)
    res = simulate(st, ref, {"x": Kx, "y": Ky}, effects=dict(OFF, delay=delay), u_ff=u_ff)
    r_v = ref / np.array([st.sensor_gain("x"), st.sensor_gain("y")])
    v, u = oracle(st, Kx, Ky, r_v, u_ff, delay)
    np.testing.assert_allclose(res.measured_v, v, rtol=0, atol=1e-9 * np.max(np.abs(v)))
    np.testing.assert_allclose(res.control, u, rtol=0, atol=1e-9 * np.max(np.abs(u)))


def test_feedforward_changes_the_applied_drive_by_itself_in_a_zero_gain_loop(base):
    # K = 0: the DAC applies u_ff exactly (no quantization), the reference does nothing. (Not a
    # loop that tracks anything: its "error" is the whole motion, so it runs unsupervised.)
    dt = base.dt_s
    n = 500
    u_ff = np.c_[np.linspace(0, 1, n), -np.linspace(0, 0.5, n)]
    K0 = ct.ss([], [], [], [[0.0]], dt)
    res = simulate(base, np.zeros((n, 2)), {"x": K0, "y": K0}, effects=OFF, u_ff=u_ff, supervise=False)
    np.testing.assert_array_equal(res.control, u_ff)


def test_open_loop_feedforward_adds_to_the_dc_inversion(base):
    n = 400
    u_ff = np.full((n, 2), 0.1)
    ref = np.full((n, 2), 1e-6)
    a = simulate(base, ref, effects=OFF)
    b = simulate(base, ref, effects=OFF, u_ff=u_ff)
    np.testing.assert_allclose(b.control - a.control, u_ff, rtol=0, atol=1e-15)


@pytest.mark.parametrize("bad, match", [
    (np.zeros((10, 2)), "u_ff must have as many samples as reference"),
    (np.zeros((20, 3)), r"u_ff must be an \(N, 2\) array"),
    (np.full((20, 2), np.nan), "u_ff must be finite"),
])
def test_rejects_bad_feedforward(base, bad, match):
    K = {"x": lag(base.dt_s, 0.05, 300.0), "y": lag(base.dt_s, 0.05, 300.0)}
    with pytest.raises(ValueError, match=match):
        simulate(base, np.zeros((20, 2)), K, u_ff=bad)
