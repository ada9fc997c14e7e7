"""The fixed-point realization (nanoscan.export.fixed): scaling proof, rounding, accuracy, refusals.

Oracles: scipy.signal.dlsim on the controller's own (A, B, C, D) in its design coordinates
(independent of the modal realization and of the integer rows), exact rational arithmetic
for the rounding, and worst-case (sign-matched) input sequences for the l1 bounds.
"""
from fractions import Fraction
import math

import control as ct
import numpy as np
import pytest
import scipy.signal as sps

from nanoscan.formats.controller_json import Controller
from nanoscan.errors import DesignError
from nanoscan.export import examples, stacked_ss
from nanoscan.export.fixed import FixedStep, fixed_realization, fixed_report, quantized_ss, rnd, run_fixed


@pytest.fixture(scope="module")
def paper_fixed(paper_design, yong2009):
    return fixed_realization(paper_design.controller, yong2009)


def _codes_linear(ctrl, n, seed, lsb, peak_codes=12000):
    """White ADC codes v (r = 0) scaled so the float controller's output peaks at peak_codes."""
    A, B, C, D = stacked_ss(ctrl)
    v = np.random.default_rng(seed).standard_normal((n, 2))
    _, y, _ = sps.dlsim((A, B, C, D, 1.0 / ctrl.fs_hz), -v)
    v = np.rint(v * peak_codes / (np.abs(y).max() / lsb)).astype(np.int64)
    _, y, _ = sps.dlsim((A, B, C, D, 1.0 / ctrl.fs_hz), -v * lsb)
    return v, y / lsb


def test_rounding_is_nearest_with_ties_toward_plus_infinity():
    for a in list(range(-40, 41)) + [2**62 - 7, -(2**62) + 3]:
        for f in (0, 1, 2, 3, 5):
            exact = math.floor(Fraction(a, 2**f) + Fraction(1, 2))
            assert rnd(a, f) == exact, (a, f)
    assert rnd(5, 1) == 3 and rnd(-5, 1) == -2     # ties: 2.5 -> 3, -2.5 -> -2


def test_q31_paper_design_equals_float_controller_to_the_dac_rounding(paper_design, paper_fixed):
    """Linear range: the integer output differs from scipy's float output by the final rounding only."""
    v, y = _codes_linear(paper_design.controller, 20000, 3, paper_fixed.lsb_in_v)
    U, S = run_fixed(paper_fixed, np.zeros_like(v), v)
    err = U - y
    assert not S.any()
    assert np.abs(err).max() <= 0.52                    # 1/2 code of output rounding + internal rounding
    assert np.allclose(err.std(axis=0), 1 / math.sqrt(12), rtol=0.05)   # uniform rounding: 0.2887 codes rms


def test_q31_two_by_two_controller_equals_float_controller(yong2009):
    ctrl = examples.mimo_from(examples.integral_notch())
    fx = fixed_realization(ctrl, yong2009)
    v, y = _codes_linear(ctrl, 8000, 5, fx.lsb_in_v)
    U, _ = run_fixed(fx, np.zeros_like(v), v)
    assert np.abs(U - y).max() <= 0.55


def test_worst_case_input_stays_within_each_proven_bound_and_reaches_most_of_it(paper_fixed):
    """e = +-65535 codes, signed as the time-reversed impulse response of one state: the l1 worst case."""
    fx = paper_fixed
    A, B, _, _ = quantized_ss(fx)
    plain = [i for i in range(fx.n) if not fx.integrator[i] and i not in [s for b, _ in fx.aw_blocks for s in b]]
    K = 3000
    for i in plain[::3]:
        h = np.zeros((K, 2))
        x = B.copy()
        for k in range(K):
            h[k] = x[i]
            x = A @ x
        e = np.where(h[::-1] >= 0, 1, -1)           # e[k] multiplies h[K-1-k]
        r = np.where(e > 0, 32767, -32768)
        v = np.where(e > 0, -32768, 32767)
        st = FixedStep(fx)
        peak = 0
        for k in range(K):
            st.step(r[k], v[k])
            peak = max(peak, abs(int(st.x[i])))
        assert peak <= fx.state_bound[i] <= fx.arith.state_max
        assert peak >= 0.5 * fx.state_bound[i], (i, peak, fx.state_bound[i])


def test_report_gives_sqnr_headroom_and_frequency_response_error(paper_fixed, paper_design, yong2009):
    rep = fixed_report(paper_fixed)
    assert min(rep.sqnr_db) > 65                        # 16-bit DAC rounding bounds it near 70-76 dB here
    assert rep.fr_error < 1e-3
    assert len(rep.headroom_bits) == paper_fixed.n and min(rep.headroom_bits) >= 0
    q15 = fixed_report(fixed_realization(paper_design.controller, yong2009, arith="q15", strict=False))
    assert q15.fr_error > 10 * rep.fr_error and max(q15.sqnr_db) < min(rep.sqnr_db) - 20


def test_q15_refused_naming_the_state_and_the_bits_it_needs(paper_design, yong2009):
    with pytest.raises(ValueError, match=r"word length too short: state x\d+ \(.*\) needs \d+ bits .*q15 has 16"):
        fixed_realization(paper_design.controller, yong2009, arith="q15")


def test_unstable_mode_outside_the_antiwindup_set_cannot_be_scaled(yong2009):
    k = ct.ss([[1.001]], [[1.0]], [[1e-3]], [[0.0]], 1 / 40000)
    ctrl = Controller(fs_hz=40000.0, x=k, y=k)
    with pytest.raises(DesignError, match=r"cannot be scaled: state x0 .* no finite l1 norm"):
        fixed_realization(ctrl, yong2009, antiwindup_hz=0.0)


def test_bad_arith_is_refused(paper_design, yong2009):
    with pytest.raises(ValueError, match=r"arith must be one of q31, q15; got 'q7'"):
        fixed_realization(paper_design.controller, yong2009, arith="q7")


def test_integrator_saturates_at_its_clamp_and_antiwindup_holds_it(paper_fixed):
    """A constant error drives the output into its limit; the integrator stops (held), never wraps."""
    fx = paper_fixed
    st = FixedStep(fx)
    masks = [st.step((2000, 0), (0, 0))[1] for _ in range(4000)]
    assert masks[-1] & 1
    x0 = [st.step((2000, 0), (0, 0)) and int(st.x[0]) for _ in range(200)]
    assert len(set(x0)) == 1 and abs(x0[0]) <= fx.arith.state_max


def test_stepped_stage_is_bit_identical_to_simulate_drive(yong2009):
    from nanoscan.export.fixed_loop import SteppedStage
    from nanoscan.sim import simulate_drive
    u = np.random.default_rng(0).standard_normal((2000, 2)) * 0.5
    ref = simulate_drive(yong2009, u, seed=4)
    ss = SteppedStage(yong2009, seed=4, effects={"delay": False})
    got = np.empty((2000, 2))
    for k in range(2000):
        got[k] = ss.sample()[0]
        ss.step(u[k])
    assert np.array_equal(got, ref.measured_v)


def test_integer_loop_tracks_like_the_float_loop(paper_design, paper_fixed, yong2009):
    """A 1 um step on both axes, noise and every effect on: q31 in the loop vs simulate's float64 loop."""
    from nanoscan.export.fixed_loop import simulate_fixed
    from nanoscan.sim import simulate
    ref = np.zeros((6000, 2))
    ref[1000:] = 1e-6
    a = simulate(yong2009, ref, paper_design.controller, seed=2)
    b = simulate_fixed(yong2009, ref, paper_fixed, seed=2)
    late = slice(3000, None)
    assert abs(b.position[late].mean() - a.position[late].mean()) < 2e-9
    assert np.sqrt(np.mean((b.position - a.position) ** 2)) < 0.01e-6       # 1 % of the step
