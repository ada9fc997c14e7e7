"""simulate's boundary (issue 15 items 6, 7): no stale coefficients after a stage changes,
complex and string arrays refused (not cast), no RuntimeWarning printed before the error."""
import dataclasses
import warnings

import control as ct
import numpy as np
import pytest

import nanoscan.stage as stage_mod
from nanoscan.errors import ConfigError, DivergenceError, SimulationError
from nanoscan.sim import EFFECTS, simulate, simulate_drive

OFF = {k: False for k in EFFECTS}


@pytest.fixture()
def st():
    return stage_mod.load("yong2009")


def test_a_stage_changed_in_place_is_not_simulated_on_its_old_coefficients(st):
    u = np.c_[np.linspace(0, 0.5, 400), np.zeros(400)]
    before = simulate_drive(st, u, effects=OFF)
    m0 = dataclasses.replace(st.modes[0], freq_hz=0.7 * st.modes[0].freq_hz)
    fresh = dataclasses.replace(st, modes=(m0,) + st.modes[1:])   # a new object: never cached
    object.__setattr__(st, "modes", fresh.modes)                   # the same object, changed in place
    after = simulate_drive(st, u, effects=OFF)
    expected = simulate_drive(fresh, u, effects=OFF)
    assert not np.allclose(after.position, before.position)
    np.testing.assert_array_equal(after.position, expected.position)


@pytest.mark.parametrize("bad, dtype", [
    (np.zeros((50, 2), dtype=complex) + 1e-7j, "complex128"),
    (np.full((50, 2), "1e-6"), "<U4"),
    (np.array([[1e-6, None]] * 50, dtype=object), "object"),
])
def test_complex_string_and_object_references_are_refused_not_cast(st, bad, dtype):
    with warnings.catch_warnings():
        warnings.simplefilter("error")                       # a ComplexWarning would be a cast
        with pytest.raises(ConfigError, match=rf"^reference must be an \(N, 2\) array of real numbers .*got dtype {dtype}$"):
            simulate(st, bad)


def test_complex_feedforward_and_drive_are_refused(st):
    K = {"x": ct.ss([], [], [], [[0.0]], st.dt_s), "y": ct.ss([], [], [], [[0.0]], st.dt_s)}
    with pytest.raises(ConfigError, match="u_ff must be an .* real numbers"):
        simulate(st, np.zeros((10, 2)), K, u_ff=np.zeros((10, 2), dtype=complex))
    with pytest.raises(ConfigError, match="^u must be an .* real numbers"):
        simulate_drive(st, np.ones((10, 2)) * (1 + 1j))


def test_unstable_controller_raises_the_divergence_without_runtime_warnings(st):
    K = ct.ss(ct.tf([1.0, 0.0], [1.0, -2.0], st.dt_s))        # pole at z = 2: the loop diverges
    ref = np.full((20000, 2), 1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                       # any RuntimeWarning fails the test
        with pytest.raises(SimulationError, match=r"^simulation diverged at sample \d+"):
            simulate(st, ref, {"x": K, "y": K}, effects=OFF, supervise=False)
        # supervised (the default), the run is stopped before anything turns non-finite
        with pytest.raises(DivergenceError, match=r"^the loop diverged on [XY] at t = "):
            simulate(st, ref, {"x": K, "y": K}, effects=OFF)


def test_overflowing_stage_parameter_is_one_error_without_warnings(st):
    big = dataclasses.replace(st.modes[0], gain=((1e300, 0.0), (0.0, 1e300)))
    sv = dataclasses.replace(st, modes=(big,) + st.modes[1:], name="huge")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(SimulationError) as e:
            simulate_drive(sv, np.ones((100, 2)), effects=OFF)
    assert "\n" not in str(e.value)


def test_sensor_delay_beyond_the_c_ring_is_a_config_error(st):
    axes = dict(st.axes)
    axes["x"] = dataclasses.replace(axes["x"], sensor=dataclasses.replace(axes["x"].sensor, delay_s=0.2))
    with pytest.raises(ConfigError, match=r"axes.x.sensor.delay_s must be in \[0, 4096 substeps"):
        simulate_drive(dataclasses.replace(st, axes=axes), np.ones((10, 2)))
