"""Closed-loop simulator (nanoscan.sim over the C core), checked against independent oracles."""
import dataclasses
import math
import re
from pathlib import Path

import control as ct
import numpy as np
import pytest
import scipy.signal as sig

import nanoscan.stage as stage_mod
from nanoscan import _core
from nanoscan.formats import controller_json as ctrl_mod
from nanoscan.formats.controller_json import Controller
from nanoscan.errors import SimulationError
from nanoscan.sim import (EFFECTS, default_oversample, discrete_frf, pi_apply, pi_operators, simulate, simulate_drive,
                          stage_coefficients)
from nanoscan.sim import core as sim_core
from nanoscan.sim import controller_forms as sim_realize
from nanoscan.sim.coeffs import creep_terms

OFF = {k: False for k in EFFECTS}


@pytest.fixture(scope="module")
def st():
    return stage_mod.load("yong2009")


def only(*names):
    return dict(OFF, **{n: True for n in names})


def lowpass_controller(dt, gain, poles_hz):
    """A stable SISO discrete controller: a gain-scaled series of real first-order lags
    (state-space sections in series, as a designer would realize it)."""
    K = ct.ss([], [], [], [[gain]], dt)
    for f in poles_hz:
        p = math.exp(-2 * math.pi * f * dt)
        K = ct.series(K, ct.ss(ct.tf([1 - p, 0.0], [1.0, -p], dt)))
    return K


def integral_controller(dt, ki):
    """u[k] = u[k-1] + ki e[k]: a discrete integrator (pole at z = 1)."""
    return ct.ss(ct.tf([ki, 0.0], [1.0, -1.0], dt))


def triangle(n, period, lo, hi):
    ph = (np.arange(n) / period) % 1.0
    return lo + (hi - lo) * (1.0 - np.abs(2.0 * ph - 1.0))


def closed_loop_oracle(st, Kx, Ky, delay_samples):
    """Closed loop r_v -> (v, u) built with python-control from the continuous stage.

    Stage: exact ZOH discretization (ct.c2d) of stage.linear(pade_order=0), then the
    sensor's transport delay as z^-d per output (50 us = 2 samples). Loop: u = K (r - v),
    plus z^-1 on u when the computation delay is on.
    """
    dt = st.dt_s
    G = ct.c2d(st.linear(pade_order=0), dt, method="zoh")
    d = [round(st.axes[a].sensor.delay_s / dt) for a in ("x", "y")]
    z_inv = lambda n: ct.ss(ct.tf([1.0], [1.0] + [0.0] * n, dt)) if n else ct.ss([], [], [], [[1.0]], dt)
    Gd = ct.series(G, ct.append(z_inv(d[0]), z_inv(d[1])))
    K = ct.append(Kx, Ky)
    if delay_samples:
        K = ct.series(K, ct.append(z_inv(delay_samples), z_inv(delay_samples)))
    U = ct.feedback(K, Gd)                     # r -> u
    V = ct.series(U, Gd)                       # r -> v
    return U, V


# ---------------------------------------------------------------------------- linear exactness

@pytest.mark.parametrize("delay", [False, True])
def test_linear_closed_loop_matches_dlsim_of_independent_model(st, delay):
    dt = st.dt_s
    Kx = lowpass_controller(dt, 0.05, [200.0, 3000.0])
    Ky = lowpass_controller(dt, -0.05, [150.0])
    n = 4000
    t = np.arange(n) * dt
    ref = np.c_[2e-6 * triangle(n, 400, -1, 1), 1e-6 * np.sin(2 * np.pi * 100 * t)]
    res = simulate(st, ref, {"x": Kx, "y": Ky}, effects=dict(OFF, delay=delay))
    U, V = closed_loop_oracle(st, Kx, Ky, 1 if delay else 0)
    r_v = ref / np.array([st.sensor_gain("x"), st.sensor_gain("y")])
    _, u_ref, _ = sig.dlsim((U.A, U.B, U.C, U.D, dt), r_v)
    _, v_ref, _ = sig.dlsim((V.A, V.B, V.C, V.D, dt), r_v)
    # The simulator reports the DAC value applied at k; with the delay that is u computed at k-1.
    np.testing.assert_allclose(res.measured_v, v_ref, rtol=0, atol=1e-9 * np.max(np.abs(v_ref)))
    np.testing.assert_allclose(res.control, u_ref, rtol=0, atol=1e-9 * np.max(np.abs(u_ref)))


def test_open_loop_drive_matches_dlsim_of_c2d_model(st):
    n = 3000
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.normal(size=(n, 2)), axis=0) * 0.01
    res = simulate_drive(st, u, effects=OFF)
    G = ct.c2d(st.linear(pade_order=0), st.dt_s, method="zoh")
    _, y, _ = sig.dlsim((G.A, G.B, G.C, G.D, st.dt_s), u)
    v_ref = np.zeros_like(y)
    v_ref[2:] = y[:-2]                          # 50 us sensor delay = 2 samples at 40 kHz
    np.testing.assert_allclose(res.measured_v, v_ref, rtol=0, atol=1e-9 * np.max(np.abs(v_ref)))


def test_oversampling_does_not_change_an_exact_zoh_result(st):
    n = 2000
    u = np.c_[triangle(n, 300, -0.5, 0.5), triangle(n, 170, 0.3, -0.2)]
    a = simulate_drive(st, u, effects=OFF)
    b = simulate_drive(st, u, effects=OFF, oversample=4)
    assert a.oversample == 1 and b.oversample == 4
    np.testing.assert_allclose(b.measured_v, a.measured_v, rtol=0, atol=1e-12 * np.max(np.abs(a.measured_v)))
    np.testing.assert_allclose(b.position, a.position, rtol=0, atol=1e-12 * np.max(np.abs(a.position)))


def test_open_loop_settles_at_the_diagonal_dc_inversion(st):
    n = 8000                                    # 0.2 s: the modes (1 % damping) have settled
    ref = np.zeros((n, 2))
    ref[:, 0] = 1e-6
    res = simulate(st, ref, effects=OFF)
    G0 = st.dc_gain()
    assert res.position[-1, 0] == pytest.approx(1e-6, rel=1e-9)
    # cross-coupling: the y sensor sees G_yx(0) u_x with u_x = r / (s_g G_xx(0))
    assert res.position[-1, 1] == pytest.approx(1e-6 * G0[1, 0] / G0[0, 0], rel=1e-6)


def test_position_is_sensor_gain_times_undelayed_sensor_signal(st):
    n = 4000
    u = np.c_[np.full(n, 0.4), np.zeros(n)]
    res = simulate_drive(st, u, effects=OFF)
    # at DC, true position = sensor gain x G(0) u, and the sensor reads the same
    assert res.position[-1, 0] == pytest.approx(st.sensor_gain("x") * st.dc_gain()[0, 0] * 0.4, rel=1e-9)
    assert res.measured[-1, 0] == pytest.approx(res.position[-1, 0], rel=1e-9)


def test_modal_and_hessenberg_controller_paths_agree(st, monkeypatch):
    dt = st.dt_s
    K = {"x": lowpass_controller(dt, 0.05, [100, 400, 900, 2000]), "y": lowpass_controller(dt, -0.05, [300, 800])}
    assert [k[0] for k in sim_core._controller(K, dt)] == ["modal", "modal"]
    n = 3000
    ref = np.c_[1e-6 * triangle(n, 400, 0, 1), np.zeros(n)]
    a = simulate(st, ref, K, effects=OFF)
    monkeypatch.setattr(sim_realize, "_modal_cached", lambda *args: None)
    assert [k[0] for k in sim_core._controller(K, dt)] == ["ss", "ss"]
    b = simulate(st, ref, K, effects=OFF)
    np.testing.assert_allclose(a.control, b.control, rtol=0, atol=1e-10 * np.max(np.abs(b.control)))


def test_integrator_with_repeated_poles_falls_back_to_hessenberg(st):
    dt = st.dt_s
    I2 = ct.ss(ct.tf([1e-3, 0, 0], [1, -2, 1], dt))    # double integrator: a Jordan block
    assert sim_core.modal_form(*sim_core._as_discrete_ss(I2, "k", dt, (1, 1))) is None


def test_mimo_controller_and_controller_object_are_accepted(st):
    dt = st.dt_s
    Kx, Ky = integral_controller(dt, 0.002), integral_controller(dt, -0.002)
    n = 5000
    ref = np.c_[np.full(n, 1e-6), np.full(n, -1e-6)]
    a = simulate(st, ref, {"x": Kx, "y": Ky}, effects=OFF)
    b = simulate(st, ref, ct.append(Kx, Ky), effects=OFF)
    c = simulate(st, ref, Controller(fs_hz=st.fs_hz, x=Kx, y=Ky), effects=OFF)
    d = simulate(st, ref, {"x": ct.tf(Kx), "y": ct.tf(Ky)}, effects=OFF)
    for r in (b, c, d):
        np.testing.assert_allclose(r.control, a.control, rtol=0, atol=1e-12)
    assert abs(a.measured[-1, 0] - 1e-6) < 2e-9      # integral action removes the static error


# ---------------------------------------------------------------------------- nonlinear effects

@pytest.mark.parametrize("axis", ["x", "y"])
def test_hysteresis_loop_width_matches_the_preset(st, axis):
    a = "xy".index(axis)
    lo, hi = st.axes[axis].amplifier.u_limits()
    n, period = 80000, 40000                    # two 1 Hz cycles over the full actuator range
    u = np.zeros((n, 2))
    u[:, a] = triangle(n, period, lo, hi) if st.axes[axis].amplifier.gain > 0 else triangle(n, period, hi, lo)
    res = simulate_drive(st, u, effects=only("hysteresis"))
    cyc = slice(period, n)                      # second cycle: the loop is closed
    uu, p = u[cyc, a], res.position[cyc, a]
    k = np.argmax(uu) if st.axes[axis].amplifier.gain > 0 else np.argmin(uu)
    up, down = (slice(0, k), slice(k, None)) if st.axes[axis].amplifier.gain > 0 else (slice(k, None), slice(0, k))
    mid = 0.5 * (lo + hi)
    order_up = np.argsort(uu[up])
    order_down = np.argsort(uu[down])
    p_up = np.interp(mid, uu[up][order_up], p[up][order_up])
    p_down = np.interp(mid, uu[down][order_down], p[down][order_down])
    width = abs(p_down - p_up) / (p.max() - p.min())
    expected = st.axes[axis].hysteresis.loop_width
    assert width == pytest.approx(expected, rel=0.10)
    # large signals see the larger average slope 1 + beta s_s / span of the play operators
    lin = simulate_drive(st, u, effects=OFF).position[cyc, a]
    ops = pi_operators(expected, st.axes[axis].hysteresis.operators, 100.0)
    slope = float(np.sum(ops.w * (100.0 - 2 * ops.r))) / 100.0       # output span / input span
    assert slope > 1
    assert (p.max() - p.min()) == pytest.approx((lin.max() - lin.min()) * slope, rel=1e-3)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_hysteresis_keeps_the_small_signal_gain_of_the_linear_model(st, axis):
    """The linear model is a small-signal measurement (the paper's 30 mV FRF): a 30 mV drive
    through the hysteresis must move the stage exactly as the linear model does."""
    a = "xy".index(axis)
    rng = np.random.default_rng(3)
    u = np.zeros((8000, 2))
    u[:, a] = 0.03 * np.clip(rng.normal(size=8000), -1, 1)
    hyst = simulate_drive(st, u, effects=only("hysteresis")).position[:, a]
    lin = simulate_drive(st, u, effects=OFF).position[:, a]
    np.testing.assert_allclose(hyst, lin, rtol=0, atol=1e-12 * np.abs(lin).max())


def test_reference_play_operators_have_the_requested_width_and_span():
    span = 100.0
    ops = pi_operators(0.12, 10, span)
    d = np.concatenate([np.linspace(0, -40, 401), np.linspace(-40, 60, 1001), np.linspace(60, -40, 1001)])
    h = pi_apply(d, ops)
    up, down = h[401:1402], h[1402:][::-1]
    x = d[401:1402]
    width = np.max(down - up) / (h[401:].max() - h[401:].min())
    assert width == pytest.approx(0.12, rel=1e-9)
    assert ops.w[0] == 1.0                                            # small-signal gain 1
    assert h[401:].max() - h[401:].min() == pytest.approx(np.sum(ops.w * (span - 2 * ops.r)), rel=1e-12)
    assert np.argmax(down - up) == pytest.approx(np.argmin(np.abs(x - 10.0)), abs=2)   # widest at mid-range


def test_play_operator_weights_reject_an_unreachable_width():
    with pytest.raises(ValueError, match=r"loop_width must be < 0\.\d+ with 10 play operators; got 0\.45"):
        pi_operators(0.45, 10, 100.0)


def test_creep_grows_by_per_decade_after_a_step(st):
    n = 4 * 40000                               # 4 s after the step
    u = np.c_[np.full(n, 0.5), np.zeros(n)]
    res = simulate_drive(st, u, effects=only("creep"))
    p0 = st.sensor_gain("x") * st.dc_gain()[0, 0] * 0.5       # the step without creep
    t = res.t
    i1, i2 = np.searchsorted(t, 0.04), np.searchsorted(t, 4.0 - st.dt_s)
    per_decade = (res.position[i2, 0] - res.position[i1, 0]) / p0 / math.log10(t[i2] / t[i1])
    assert per_decade == pytest.approx(st.axes["x"].creep.per_decade, rel=0.10)


@pytest.mark.parametrize("tau_max", [1000.0, 500.0, 37.0])
def test_creep_terms_grow_by_per_decade_for_any_span_of_time_constants(tau_max):
    a, alpha, tau = creep_terms(0.01, 0.01, tau_max, fs_hz=40e3)
    assert np.all(np.diff(np.log10(tau)) <= 0.5 + 1e-12)             # at least two per decade
    step = lambda t: float(np.sum(a * (1.0 - np.exp(-t / tau))))     # closed-form step response
    for t in (0.1, max(0.1, tau_max / 1000)):                        # decades well inside [tau_min, tau_max]
        assert (step(10 * t) - step(t)) == pytest.approx(0.01, rel=0.01)


def test_same_seed_repeats_and_other_seed_differs(st):
    n = 5000
    u = np.zeros((n, 2))
    a = simulate_drive(st, u, seed=7, effects=only("noise", "drift"))
    b = simulate_drive(st, u, seed=7, effects=only("noise", "drift"))
    c = simulate_drive(st, u, seed=8, effects=only("noise", "drift"))
    np.testing.assert_array_equal(a.measured_v, b.measured_v)
    assert not np.allclose(a.measured_v, c.measured_v)
    assert abs(np.corrcoef(a.measured_v[:, 0], c.measured_v[:, 0])[0, 1]) < 0.05


def test_sensor_noise_has_the_specified_density(st):
    n = 200000
    res = simulate_drive(st, np.zeros((n, 2)), seed=1, effects=only("noise"))
    for a, ax in enumerate("xy"):
        sigma = st.axes[ax].sensor.noise_m_per_rthz * math.sqrt(st.fs_hz / 2)
        assert np.std(res.measured[:, a]) == pytest.approx(sigma, rel=0.01)
        assert abs(np.mean(res.measured[:, a])) < 4 * sigma / math.sqrt(n)
        f, P = sig.welch(res.measured[:, a], fs=st.fs_hz, nperseg=4096)
        # one-sided PSD of white noise: density^2 (the density is quoted one-sided)
        assert np.sqrt(np.median(P)) == pytest.approx(st.axes[ax].sensor.noise_m_per_rthz, rel=0.05)
    # noise is on the measurement only: the true position does not move
    assert np.all(res.position == 0.0)


def test_drift_follows_its_rate_with_a_bounded_wander(st):
    n = 4 * 40000
    res = simulate_drive(st, np.zeros((n, 2)), seed=2, effects=only("drift"))
    for a, ax in enumerate("xy"):
        dr = st.axes[ax].drift
        detrended = res.position[:, a] - dr.rate_m_per_s * res.t
        # OU wander: stationary sigma random_m; over 4 s << tau it moves by ~sigma sqrt(2 T / tau)
        assert np.max(np.abs(detrended)) < 5 * dr.random_m
        assert np.ptp(detrended) < 5 * dr.random_m * math.sqrt(2 * 4.0 / dr.tau_s) + 1e-12
    np.testing.assert_allclose(res.measured, res.position, rtol=0, atol=1e-15)


def test_quantization_puts_dac_and_adc_on_their_codes(st):
    n = 500
    u = np.c_[np.linspace(-0.3, 0.7, n), np.linspace(0.2, -0.1, n)]
    res = simulate_drive(st, u, effects=only("quantization"))
    lsb = st.converters.lsb_v
    for arr in (res.control, res.measured_v):
        np.testing.assert_allclose(arr / lsb, np.round(arr / lsb), rtol=0, atol=1e-9)
    assert np.max(np.abs(res.control - u)) <= lsb / 2 + 1e-15


def test_saturation_clips_at_the_actuator_limits_and_counts(st):
    n = 8000
    u = np.zeros((n, 2))
    u[1000:3000, 0] = 5.0                       # X: 40 V + 20 * 5 V = 140 V > 100 V
    u[:, 1] = 0.1
    res = simulate_drive(st, u, effects=only("saturation"))
    assert res.saturated_samples.tolist() == [2000, 0]
    lim = simulate_drive(st, np.where(u == 5.0, 3.0, u), effects=OFF)   # 3 V = exactly 100 V
    np.testing.assert_allclose(res.position[:, 0], lim.position[:, 0], rtol=0, atol=1e-15)
    free = simulate_drive(st, u, effects=OFF)
    assert free.position[2999, 0] > 1.6 * res.position[2999, 0]
    dac = simulate_drive(st, np.c_[np.full(10, 12.0), np.zeros(10)], effects=only("saturation"))
    assert dac.control[0, 0] == 10.0 and dac.saturated_samples[0] == 10


def test_computation_delay_shifts_the_applied_drive_by_one_sample(st):
    n = 100
    ref = np.c_[np.linspace(0, 1e-6, n), np.zeros(n)]
    a = simulate(st, ref, effects=OFF)
    b = simulate(st, ref, effects=only("delay"))
    np.testing.assert_array_equal(b.control[1:], a.control[:-1])
    assert b.control[0, 0] == 0.0


def test_all_effects_on_tracks_with_integral_control(st):
    dt = st.dt_s
    K = {"x": integral_controller(dt, 0.002), "y": integral_controller(dt, -0.002)}
    n = 20000
    ref = np.c_[np.full(n, 2e-6), np.full(n, -1e-6)]
    res = simulate(st, ref, K, seed=3)
    tail = slice(n - 4000, n)
    assert abs(np.mean(res.position[tail, 0]) - 2e-6) < 2e-9
    assert abs(np.mean(res.position[tail, 1]) + 1e-6) < 2e-9
    assert res.effects == {k: True for k in EFFECTS}
    assert res.saturated_samples.tolist() == [0, 0]


# ---------------------------------------------------------------------------- errors

def test_diverging_loop_stops_naming_the_sample(st):
    K = {"x": ct.ss([], [], [], [[-50.0]], st.dt_s), "y": ct.ss([], [], [], [[-50.0]], st.dt_s)}   # positive feedback
    ref = np.full((200000, 2), 1e-7)
    with pytest.raises(SimulationError, match=r"diverged at sample \d+ \(t = [0-9.e-]+ s\)"):
        simulate(st, ref, K, effects=OFF, supervise=False)


def _first_bad_block(bad: np.ndarray, hold: int) -> int:
    """Last sample of the first block of ``hold`` samples with at least half of them bad (-1: none)."""
    for end in range(hold - 1, len(bad), hold):
        if 2 * np.count_nonzero(bad[end - hold + 1:end + 1]) >= hold:
            return end
    return -1


def test_supervised_runaway_stops_at_the_envelope_naming_axis_and_time(st):
    """Issue 22 item 2: the same runaway, supervised, stops at the end of the first 5 ms block in
    which an error was outside its envelope (the reference's span + 0.1 x travel) for half of it;
    the sample is found independently in the unsupervised run."""
    from nanoscan.errors import DivergenceError
    from nanoscan.sim.core import DIVERGE_HOLD_S, DIVERGE_TRAVEL_FRACTION
    K = {"x": ct.ss([], [], [], [[-50.0]], st.dt_s), "y": ct.ss([], [], [], [[-50.0]], st.dt_s)}
    ref = np.full((900, 2), 1e-7)                                 # it turns non-finite at sample ~960
    free = simulate(st, ref, K, effects=OFF, supervise=False)
    hold = int(np.ceil(DIVERGE_HOLD_S * st.fs_hz))
    stops = {}
    for i, a in enumerate("xy"):
        bound = DIVERGE_TRAVEL_FRACTION * st.axes[a].travel_m     # the reference is constant: span 0
        stops[a] = _first_bad_block(np.abs(ref[:, i] - free.measured[:, i]) > bound, hold)
    axis = "x" if 0 <= stops["x"] <= stops["y"] or stops["y"] < 0 else "y"
    assert stops[axis] > 0
    with pytest.raises(DivergenceError, match=rf"diverged on {axis.upper()} at t = .* \(sample {stops[axis]}\): "
                                              r"its error beyond 2.5 um") as info:
        simulate(st, ref, K, effects=OFF)
    e = info.value
    assert (e.axis, e.cause) == (axis, "envelope") and e.time_s == pytest.approx(stops[axis] / st.fs_hz)
    assert e.result.position.shape == (stops[axis] + 1, 2)
    np.testing.assert_array_equal(e.result.position, free.position[: stops[axis] + 1])


def test_supervised_loop_held_at_the_dac_limit_stops(st):
    """With saturation on, a positive-feedback loop clips and stays bounded; supervision stops
    it at the end of the first 5 ms block (it clips from its first few samples on)."""
    from nanoscan.errors import DivergenceError
    from nanoscan.sim.core import DIVERGE_HOLD_S
    K = {"x": ct.ss([], [], [], [[-50.0]], st.dt_s), "y": ct.ss([], [], [], [[-50.0]], st.dt_s)}
    ref = np.full((4000, 2), 1e-7)
    eff = dict(OFF, saturation=True)
    free = simulate(st, ref, K, effects=eff, supervise=False)
    assert np.all(np.isfinite(free.position)) and free.saturated_samples.min() > 1000
    with pytest.raises(DivergenceError) as info:
        simulate(st, ref, K, effects=eff)
    hold = int(np.ceil(DIVERGE_HOLD_S * st.fs_hz))
    # The loop reaches the rail within its first few samples (the exact stop sample against a
    # direct count of clipped samples is checked in csrc/tests/test_sim.c).
    k = round(info.value.time_s * st.fs_hz)
    assert info.value.cause == "saturated" and k == hold - 1      # the first block
    np.testing.assert_array_equal(info.value.result.control, free.control[: k + 1])


def test_a_healthy_closed_loop_is_not_stopped(st, paper_design):
    ref = np.zeros((8000, 2))
    res = simulate(st, ref, paper_design.controller)              # all effects on, supervised
    assert res.position.shape == (8000, 2)


@pytest.mark.parametrize("ref, match", [
    (np.zeros((10, 3)), r"reference must be an \(N, 2\) array of positions in metres .*got shape \(10, 3\)"),
    (np.zeros(10), r"reference must be an \(N, 2\) array .*got shape \(10,\)"),
    (np.zeros((0, 2)), r"N >= 1.*got shape \(0, 2\)"),
    (np.array([[0.0, np.nan]]), r"reference must be finite; got nan at sample 0, axis y"),
    ("abc", r"reference must be an \(N, 2\) array"),
])
def test_rejects_bad_reference(st, ref, match):
    with pytest.raises(ValueError, match=match):
        simulate(st, ref)


def test_rejects_bad_drive(st):
    with pytest.raises(ValueError, match=r"u must be finite; got inf at sample 1, axis x"):
        simulate_drive(st, np.array([[0.0, 0.0], [np.inf, 0.0]]))


def test_rejects_unknown_effect_listing_the_names(st):
    with pytest.raises(ValueError, match=r"unknown name\(s\) 'friction'; allowed: hysteresis, creep, drift, noise, "
                                         r"quantization, saturation, delay"):
        simulate(st, np.zeros((5, 2)), effects={"friction": True})
    with pytest.raises(ValueError, match=r"effects\['noise'\] must be True or False; got 1"):
        simulate(st, np.zeros((5, 2)), effects={"noise": 1})


def test_rejects_controller_of_wrong_shape_or_rate(st):
    dt = st.dt_s
    k2 = ct.ss([], [], [], np.eye(2), dt)
    with pytest.raises(ValueError, match=r"controller\['x'\] must have 1 input\(s\) and 1 output\(s\) \(1x1\); got 2x2"):
        simulate(st, np.zeros((5, 2)), {"x": k2, "y": k2})
    with pytest.raises(ValueError, match=r"controller must have 2 input\(s\) and 2 output\(s\) \(2x2\); got 1x1"):
        simulate(st, np.zeros((5, 2)), ct.ss([], [], [], [[1.0]], dt))
    with pytest.raises(ValueError, match=r"controller\['y'\] must have dt = stage.dt = 2.5e-05 s; got dt = 5e-05 s"):
        simulate(st, np.zeros((5, 2)), {"x": ct.ss([], [], [], [[1.0]], dt), "y": ct.ss([], [], [], [[1.0]], 2 * dt)})
    with pytest.raises(ValueError, match=r"must be discrete time"):
        simulate(st, np.zeros((5, 2)), {"x": ct.ss([], [], [], [[1.0]]), "y": ct.ss([], [], [], [[1.0]])})
    with pytest.raises(ValueError, match=r"exactly the keys 'x' and 'y'; got \['x'\]"):
        simulate(st, np.zeros((5, 2)), {"x": ct.ss([], [], [], [[1.0]], dt)})
    with pytest.raises(ValueError, match=r"controller must be None, .* got str"):
        simulate(st, np.zeros((5, 2)), "pid")


def test_rejects_bad_seed_and_oversample(st):
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\*\*64\); got -1"):
        simulate(st, np.zeros((5, 2)), seed=-1)
    with pytest.raises(ValueError, match=r"oversample must be None or an integer in \[1, 256\]; got 0"):
        simulate(st, np.zeros((5, 2)), oversample=0)
    with pytest.raises(ValueError, match=r"stage must be a nanoscan.stage.Stage"):
        simulate("yong2009", np.zeros((5, 2)))


def test_c_core_rejects_malformed_cfg_without_crashing(st):
    co = stage_coefficients(st)
    cfg = co.cfg_dict()
    out = [np.empty((4, 2)) for _ in range(3)]
    bad = dict(cfg, phi=np.zeros(3))
    with pytest.raises(ValueError, match="phi must hold"):
        _core.sim_run(bad, (), None, None, *out, 4, 0, 0)
    bad = dict(cfg, gamma=np.zeros((co.n_states, 2), dtype=np.float32))
    with pytest.raises(TypeError, match="gamma must hold float64"):
        _core.sim_run(bad, (), None, None, *out, 4, 0, 0)
    with pytest.raises(ValueError, match="pos must hold 8 items"):
        _core.sim_run(cfg, (), None, None, np.empty((3, 2)), out[1], out[2], 4, 0, 0)
    assert _core.stage_work_len(cfg) > co.n_states


def test_discrete_frf_matches_c2d_model_and_is_zoh_of_stage_frf(st):
    f = np.array([1.0, 50.0, 500.0, 2682.13, 6000.0, 15000.0])
    H = discrete_frf(st, f)
    G = ct.c2d(st.linear(pade_order=0), st.dt_s, method="zoh")
    z = np.exp(2j * np.pi * f * st.dt_s)
    ref = np.array([G.C @ np.linalg.solve(zi * np.eye(G.nstates) - G.A, G.B) + G.D for zi in z]) * z[:, None, None] ** -2
    np.testing.assert_allclose(H, ref, rtol=1e-9, atol=1e-12)
    low = f <= 500
    zoh = st.frf(f[low]) * np.exp(-1j * np.pi * f[low] * st.dt_s)[:, None, None]
    np.testing.assert_allclose(H[low], zoh, rtol=2e-3, atol=1e-4)
    # and a simulated sine at 500 Hz measures it
    n = 8000
    k = np.arange(n)
    u = np.c_[0.1 * np.sin(2 * np.pi * 500 * k * st.dt_s), np.zeros(n)]
    v = simulate_drive(st, u, effects=OFF).measured_v[4000:, 0]
    ph = np.exp(-2j * np.pi * 500 * k[4000:] * st.dt_s)
    est = 2 * np.mean(v * ph) / (0.1 * 2 * np.mean(np.sin(2 * np.pi * 500 * k[4000:] * st.dt_s) * ph))
    assert est == pytest.approx(H[2, 0, 0], rel=1e-6)


# ---------------------------------------------------------------------------- other stages

def variant(st, **axis_changes):
    """yong2009 with the same change to both axes' amplifier/sensor (dataclasses.replace)."""
    axes = {}
    for a, ax in st.axes.items():
        amp = dataclasses.replace(ax.amplifier, **axis_changes.get("amplifier", {}))
        sen = dataclasses.replace(ax.sensor, **axis_changes.get("sensor", {}))
        axes[a] = dataclasses.replace(ax, amplifier=amp, sensor=sen)
    return dataclasses.replace(st, axes=axes, name="variant")


def test_feedthrough_stage_reads_the_adc_before_the_new_dac_value(st):
    # ideal amplifier, no sensor filter, no delay: v = G(s) u has a feed-through D
    sv = variant(st, amplifier={"lowpass_hz": math.inf}, sensor={"lowpass_order": 0, "delay_s": 0.0})
    G = ct.c2d(sv.linear(pade_order=0), sv.dt_s, method="zoh")
    assert np.max(np.abs(G.D)) > 0.1
    n = 1500
    rng = np.random.default_rng(5)
    u = rng.normal(size=(n, 2)) * 0.1
    res = simulate_drive(sv, u, effects=OFF)
    _, y, x = sig.dlsim((G.A, G.B, G.C, G.D, sv.dt_s), u)
    # the sample at k sees the drive held before kT: y[k] = C x[k] + D u[k-1]
    expect = x @ G.C.T
    expect[1:] += u[:-1] @ G.D.T
    np.testing.assert_allclose(res.measured_v, expect, rtol=0, atol=1e-9 * np.max(np.abs(expect)))


def test_fractional_sensor_delay_is_resolved_by_the_default_oversampling(st):
    sv = variant(st, sensor={"delay_s": 30e-6})               # 1.2 samples at 40 kHz
    M = default_oversample(sv)
    assert M == 5
    n = 1200
    u = np.c_[triangle(n, 80, -0.3, 0.3), triangle(n, 50, 0.2, -0.2)]
    res = simulate_drive(sv, u, effects=OFF)
    assert res.oversample == 5
    # oracle: ZOH at T/5 with each input held for 5 substeps, delay of 6 substeps, every 5th sample
    h = sv.dt_s / 5
    G = ct.c2d(sv.linear(pade_order=0), h, method="zoh")
    _, y, _ = sig.dlsim((G.A, G.B, G.C, G.D, h), np.repeat(u, 5, axis=0))
    yd = np.zeros_like(y)
    yd[6:] = y[:-6]
    np.testing.assert_allclose(res.measured_v, yd[::5], rtol=0, atol=1e-9 * np.max(np.abs(yd)))


def test_sensor_pole_on_a_mode_falls_back_to_one_dense_block(st):
    bad = dataclasses.replace(st.modes[0], freq_hz=9000.0, damping=1 / math.sqrt(2))   # = the sensor's poles
    sv = dataclasses.replace(st, modes=(bad,) + st.modes[1:], name="degenerate")
    co = stage_coefficients(sv)
    assert not co.meta["decoupled"] and co.block_size.tolist() == [co.n_states]
    n = 1500
    u = np.c_[triangle(n, 90, -0.3, 0.3), np.zeros(n)]
    res = simulate_drive(sv, u, effects=OFF)
    G = ct.c2d(sv.linear(pade_order=0), sv.dt_s, method="zoh")
    _, y, _ = sig.dlsim((G.A, G.B, G.C, G.D, sv.dt_s), u)
    v_ref = np.zeros_like(y)
    v_ref[2:] = y[:-2]
    np.testing.assert_allclose(res.measured_v, v_ref, rtol=0, atol=1e-9 * np.max(np.abs(v_ref)))


def test_controller_file_round_trip_runs_the_same_loop(st, tmp_path):
    dt = st.dt_s
    K = ctrl_mod.Controller(fs_hz=st.fs_hz, x=lowpass_controller(dt, 0.05, [300.0]), y=lowpass_controller(dt, -0.05, [300.0]))
    ctrl_mod.save(K, tmp_path / "k.json")
    n = 1000
    ref = np.c_[np.full(n, 5e-7), np.full(n, -5e-7)]
    a = simulate(st, ref, K, seed=4)
    b = simulate(st, ref, ctrl_mod.load(tmp_path / "k.json"), seed=4)
    np.testing.assert_allclose(b.control, a.control, rtol=0, atol=1e-12)
    wrong = ctrl_mod.Controller(fs_hz=20000.0, x=ct.ss([], [], [], [[1.0]], 5e-5), y=ct.ss([], [], [], [[1.0]], 5e-5))
    with pytest.raises(ValueError, match=r"controller.fs_hz must equal the stage's sample rate 40000 Hz; got 20000 Hz"):
        simulate(st, ref, wrong)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_c_hysteresis_equals_the_python_reference_at_settled_levels(st, axis):
    a = "xy".index(axis)
    ax = st.axes[axis]
    lo, hi = ax.amplifier.u_limits()
    levels = np.array([0.0, 0.6, 0.2, 0.9, -0.5, 0.4, 0.1, 1.0, -1.0, 0.3]) * min(-lo, hi)
    hold = 4000                                  # 0.1 s per level: the modes have settled
    u = np.zeros((levels.size * hold, 2))
    u[:, a] = np.repeat(levels, hold)
    res = simulate_drive(st, u, effects=only("hysteresis"))
    settled = res.position[hold - 1::hold, a]
    ops = pi_operators(ax.hysteresis.loop_width, ax.hysteresis.operators, ax.amplifier.v_max - ax.amplifier.v_min)
    h = pi_apply(ax.amplifier.gain * levels, ops) / ax.amplifier.gain      # back in u volts
    expected = st.sensor_gain(axis) * st.dc_gain()[a, a] * h
    np.testing.assert_allclose(settled, expected, rtol=1e-6, atol=1e-15)


def test_core_exports_the_status_and_flag_constants_of_the_c_headers():
    # Oracle: the values written in the C headers themselves (parsed here), not a Python copy.
    inc = Path(__file__).resolve().parents[1] / "csrc" / "include" / "nanoscan"
    common = (inc / "ns_common.h").read_text()
    stage_h = (inc / "ns_stage.h").read_text()
    status = dict(re.findall(r"\b(NS_(?:OK|ERR_\w+))\s*=\s*(-?\d+)", common))
    flags = {k: 1 << int(b) for k, b in re.findall(r"#define (NS_FX_\w+)\s+\(1u << (\d+)\)", stage_h)}
    assert set(status) == {"NS_OK", "NS_ERR_ARG", "NS_ERR_NONFINITE", "NS_ERR_CAPACITY"} and len(flags) == 7
    for name, value in {**{k: int(v) for k, v in status.items()}, **flags}.items():
        assert getattr(_core, name) == value, name
    assert _core.NS_FX_ALL == sum(flags.values())
    assert sim_core._FLAG == {name: flags["NS_FX_" + name.upper()] for name in EFFECTS}
