"""Issue 25 item 1: the data-driven learner (per-harmonic plant estimate from the learner's own sensor data)."""
import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.track import datadriven
from nanoscan.track import feedforward_scan as trun


def test_rls_estimate_reaches_the_true_response_from_two_independent_steps():
    """Oracle: dE = -H dC exactly; two independent dC per harmonic determine H (2x2) whatever the prior."""
    rng = np.random.default_rng(3)
    K = 5
    H_true = rng.normal(size=(K, 2, 2)) + 1j * rng.normal(size=(K, 2, 2))
    H_model = H_true * (1 + 0.8 * np.exp(1j * 2.0))          # 80 % off, rotated
    est = datadriven.prior(H_model, np.full(K, 2.0))
    for _ in range(2):
        dC = rng.normal(size=(K, 2)) + 1j * rng.normal(size=(K, 2))
        datadriven.update(est, dC, -(H_true @ dC[:, :, None])[:, :, 0], np.full((K, 2), 1e-20))
    np.testing.assert_allclose(est.H, H_true, rtol=1e-6, atol=1e-8)
    # known in every direction now: the step is confident
    dC = rng.normal(size=(K, 2)) + 0j
    assert np.all(datadriven.relative_uncertainty(est, dC) < 1e-4)


def test_an_unexcited_direction_stays_uncertain():
    H = np.broadcast_to(np.eye(2, dtype=complex), (1, 2, 2)).copy()
    est = datadriven.prior(H, np.array([1.0]))
    datadriven.update(est, np.array([[1.0, 0.0]]), np.array([[-1.0, 0.0]]), np.full((1, 2), 1e-12))
    assert datadriven.relative_uncertainty(est, np.array([[1.0, 0.0]]))[0] < 1e-3
    # untouched: the prior, both rows of spread delta ||row|| = 1 in that direction: sqrt(1 + 1) / |H a|
    assert datadriven.relative_uncertainty(est, np.array([[0.0, 1.0]]))[0] == pytest.approx(np.sqrt(2.0), rel=1e-6)


def test_noise_variance_of_a_harmonic_from_even_and_odd_lines():
    rng = np.random.default_rng(0)
    sigma = 0.3                                                   # std of E_even, E_odd (complex): var 2 v each
    v = 0.5 * sigma**2                                            # the variance of E = (E_even + E_odd) / 2
    draws = [rng.normal(scale=sigma / np.sqrt(2), size=(400, 2, 2)) @ [1, 1j] for _ in range(2)]
    est = datadriven.noise_variance(draws[0], draws[1])
    assert np.median(est) == pytest.approx(v, rel=0.15)


@pytest.fixture(scope="module")
def setup_540(yong2009, paper_design):
    return trun.prepare(yong2009, paper_design.controller, yong2009.linear(pade_order=6), rate_hz=540.0, lines=48,
                        shape="smoothed")


def test_a_learned_band_beyond_half_the_sample_rate_is_refused(setup_540):
    with pytest.raises(ConfigError, match=r"^band_hz \(the learned band\) must be in \(540, fs/2 = 20000\] Hz; got 25000"):
        trun.learn(setup_540, band_hz=25000.0)


def test_data_driven_learns_beyond_the_models_band_and_beats_the_model_learner(setup_540):
    model_only = trun.learn(setup_540, data_driven=False)
    dd = trun.learn(setup_540)
    assert dd.data_driven and dd.band_hz > setup_540.ilc_band.stop_hz         # it learned beyond the model's band
    assert max(dd.confident_hz) > setup_540.ilc_band.stop_hz
    x_model = min(h["x"] for h in model_only.history)
    x_dd = min(h["x"] for h in dd.history)
    assert x_dd < 0.6 * x_model and not dd.diverged
    scan = trun.scan_with(setup_540, trun.signal_with(setup_540, dd.coef, dd.k), seed=0)
    assert scan.saturated_samples.sum() == 0
