"""Noise projection and resolution (nanoscan.noise)."""
import control as ct
import numpy as np
import pytest

from nanoscan.formats.controller_json import Controller
from nanoscan.noise import h2_sigma, noise_model, project
from nanoscan.noise.analysis import _floor_pow2
from nanoscan.stage import load


@pytest.fixture(scope="module")
def stage():
    return load("yong2009")


def integral_controller(stage, crossover_hz=50.0):
    """A plain discrete integrator per axis, k dt / (z - 1), crossing over near ``crossover_hz``."""
    dt = stage.dt_s
    dc = stage.dc_gain()

    def integ(k):
        return ct.ss([[1.0]], [[dt]], [[k]], [[0.0]], dt)

    return Controller(fs_hz=stage.fs_hz, x=integ(2 * np.pi * crossover_hz / dc[0, 0]),
                      y=integ(2 * np.pi * crossover_hz / dc[1, 1]))


def test_noise_model_is_stable_and_discrete(stage):
    M = noise_model(stage, integral_controller(stage))
    assert M.dt == pytest.approx(stage.dt_s)
    assert (M.ninputs, M.noutputs) == (4, 4)
    assert np.abs(np.linalg.eigvals(M.A)).max() < 1


def test_sensor_reading_output_is_the_sensitivity_built_by_python_control(stage):
    # oracle: S = (I + P K z^-1)^-1 from python-control's own c2d, series and feedback
    K = integral_controller(stage)
    M = noise_model(stage, K)
    dt = stage.dt_s
    P = ct.c2d(stage.linear(pade_order=6), dt, method="zoh")
    delay = ct.tf([1.0], [1.0, 0.0], dt)
    Kd = ct.append(ct.ss(K.x), ct.ss(K.y)) * ct.append(ct.ss(delay), ct.ss(delay))
    S = ct.feedback(ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), np.eye(2), dt), P * Kd)
    g = stage.sensor_gain("x")
    for f in (3.0, 120.0, 2700.0, 9000.0):
        z = np.exp(2j * np.pi * f * dt)
        ours = M(z)[2:, :2] / g
        np.testing.assert_allclose(ours, S(z), rtol=1e-7, atol=1e-9)


def test_true_position_follows_the_noise_at_dc_with_unit_gain(stage):
    # an integrating loop drives v to -n at DC; sensor DC gain 1 => p = -gain * n
    M = noise_model(stage, integral_controller(stage))
    H = M(1.0 + 1e-12)
    np.testing.assert_allclose(H[:2, :2], -stage.sensor_gain("x") * np.eye(2), rtol=1e-6, atol=1e-9)


def test_h2_sigma_equals_the_impulse_response_energy(stage):
    M = noise_model(stage, integral_controller(stage))
    n = 40_000
    energy = np.zeros(4)
    for j in range(2):
        imp = np.zeros((n, 2))
        imp[0, j] = 1.0
        energy += (project(M, imp) ** 2).sum(axis=0)
    np.testing.assert_allclose(h2_sigma(M, [1.0, 1.0]), np.sqrt(energy), rtol=1e-6)


def test_projection_of_white_noise_has_the_h2_sigma(stage):
    M = noise_model(stage, integral_controller(stage))
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 1.8e-3, (120_000, 2))
    out = project(M, noise)[12_000:]
    # sigma of 108k samples of a ~100 Hz-wide signal: a few per cent statistical spread
    np.testing.assert_allclose(out.std(axis=0), h2_sigma(M, [1.8e-3, 1.8e-3]), rtol=0.06)


def test_rejects_controller_of_another_sample_rate(stage):
    dt = 1 / 20e3
    integ = ct.ss([[1.0]], [[dt]], [[1.0]], [[0.0]], dt)
    K = Controller(fs_hz=20e3, x=integ, y=integ)
    with pytest.raises(ValueError, match=r"controller fs_hz must equal the stage's sample rate 40000 Hz; got 20000"):
        noise_model(stage, K)


def test_line_count_rounds_down_to_a_power_of_two():
    assert [_floor_pow2(n) for n in (0, 1, 2, 3, 511, 512, 513, 3000)] == [0, 1, 2, 2, 256, 512, 512, 2048]


# -- the analysis with the simulator ------------------------------------------------------

def test_measured_sigma_is_the_presets_sensor_noise(stage):
    from nanoscan.noise import noise_analysis

    res = noise_analysis(stage, integral_controller(stage), seconds=1.0, seed=5)
    # preset: white noise density at the ADC; sigma = density * sqrt(fs / 2)
    for ax in ("x", "y"):
        expected = stage.axes[ax].sensor.noise_m_per_rthz * np.sqrt(stage.fs_hz / 2)
        assert res.per_axis[ax]["measured_sigma_m"] == pytest.approx(expected, rel=0.03)
    assert res.measured_sigma_m == res.per_axis["y"]["measured_sigma_m"]
    assert res.resolution_m == pytest.approx(6 * res.projected_sigma_m, rel=1e-12)
    assert res.supported_lines <= res.supported_lines_exact < 2 * res.supported_lines
    line_sigma = max(res.projected_sigma_m, res.true_sigma_m)
    assert res.supported_lines_exact == int(np.floor(10e-6 / (6 * line_sigma)))


def test_line_count_uses_the_simulated_sigma_where_it_is_larger_than_the_projection(stage):
    # Issue 15 item 6. With a plain integrator the DAC's quantization (which the paper's
    # projection leaves out) dominates the true motion at rest: the simulation's true sigma is
    # well above the projected one, and the line count must rest on it, not on the projection.
    from nanoscan.noise import noise_analysis

    res = noise_analysis(stage, integral_controller(stage), seconds=1.0, seed=5)
    p, t = res.projected_sigma_m, res.true_sigma_m
    assert t > 1.5 * p                                   # a loop where the two differ
    from_projection = int(np.floor(10e-6 / (6 * p)))     # oracle: range / (6 sigma)
    from_simulation = int(np.floor(10e-6 / (6 * t)))
    assert _floor_pow2(from_simulation) < _floor_pow2(from_projection)
    assert (res.supported_lines_exact, res.supported_lines) == (from_simulation, _floor_pow2(from_simulation))
    assert res.line_sigma_basis == "true" and res.line_sigma_m == t
    assert res.resolution_m == pytest.approx(6 * p, rel=1e-12)   # the paper's resolution stays the projection's


def test_projection_predicts_the_simulated_true_position_of_the_linear_loop(stage):
    # with the two nonlinear effects that act at rest off (DAC quantization, hysteresis), the
    # projected sigma (Pade model, python) and the C simulation's true sigma must agree
    from nanoscan.noise import noise_analysis

    res = noise_analysis(stage, integral_controller(stage), seconds=3.0, seed=2,
                         effects={"quantization": False, "hysteresis": False})
    for ax in ("x", "y"):
        d = res.per_axis[ax]
        assert d["true_sigma_m"] == pytest.approx(d["projected_sigma_m"], rel=0.08)
        assert d["projected_sigma_white_m"] == pytest.approx(d["projected_sigma_m"], rel=0.08)
        assert d["projected_sigma_with_dac_m"] == d["projected_sigma_white_m"]
        assert d["projected_sigma_m"] < d["measured_sigma_m"] / 4


def test_noise_analysis_rejects_bad_arguments(stage):
    from nanoscan.noise import noise_analysis

    K = integral_controller(stage)
    with pytest.raises(ValueError, match=r"seconds must be in \(0, 60\]; got 0"):
        noise_analysis(stage, K, seconds=0)
    with pytest.raises(ValueError, match=r"axis must be 'x' or 'y'; got 'z'"):
        noise_analysis(stage, K, axis="z")
    with pytest.raises(ValueError, match=r"controller must be a nanoscan.formats.Controller; got NoneType"):
        noise_analysis(stage, None)


def test_a_2x2_controller_gives_the_same_model_as_the_same_per_axis_pair(stage):
    K = integral_controller(stage)
    Kxy = Controller(fs_hz=stage.fs_hz, xy=ct.append(ct.ss(K.x), ct.ss(K.y)))
    M1, M2 = noise_model(stage, K), noise_model(stage, Kxy)
    for f in (10.0, 2700.0):
        z = np.exp(2j * np.pi * f * stage.dt_s)
        np.testing.assert_allclose(M2(z), M1(z), rtol=1e-10, atol=1e-18)


def test_direct_feedthrough_controller_without_computation_delay_matches_feedback(stage):
    # no delay and a controller with D != 0 (a PI): the D_K terms of the loop algebra are used;
    # oracle: python-control's feedback of the same discrete pieces
    import dataclasses

    st0 = dataclasses.replace(stage, converters=dataclasses.replace(stage.converters, computation_delay_samples=0))
    dt = stage.dt_s
    pi = ct.ss([[1.0]], [[dt]], [[2.0]], [[0.05]], dt)        # PI: 0.05 + 2 dt / (z - 1)
    K = Controller(fs_hz=stage.fs_hz, x=pi, y=-pi)
    M = noise_model(st0, K)
    P = ct.c2d(stage.linear(pade_order=6), dt, method="zoh")
    S = ct.feedback(ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), np.eye(2), dt),
                    P * ct.append(pi, -pi))
    g = stage.sensor_gain("x")
    for f in (5.0, 300.0, 2700.0):
        z = np.exp(2j * np.pi * f * dt)
        np.testing.assert_allclose(M(z)[2:, :2] / g, S(z), rtol=1e-7, atol=1e-9)
