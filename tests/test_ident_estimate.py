"""H1 FRF estimation and the simulated FRF experiment."""
import numpy as np
import pytest
from scipy.signal import freqz, lfilter

from nanoscan.ident import estimate_frf, frf_experiment
from nanoscan.ident.experiment import zoh_response
from nanoscan.stage import load

FS = 10000.0
LINEAR = {k: False for k in ("hysteresis", "creep", "drift", "noise", "quantization", "saturation")}


def dfrf(b, a, f):
    return freqz(b, a, worN=f, fs=FS)[1]


def test_h1_phase_sign_of_a_known_delay_and_lowpass():
    # v_x = u_x delayed by 3 samples (phase -3 w T), v_y = first-order low-pass of u_x (phase lag);
    # then u_y alone drives v_x through a gain of -2 (phase 180 deg).
    rng = np.random.default_rng(0)
    n = 2**16
    ux = rng.normal(size=n)
    uy = rng.normal(size=n)
    u = np.zeros((2 * n, 2))
    u[:n, 0] = ux
    u[n:, 1] = uy
    v = np.zeros_like(u)
    v[:n, 0] = lfilter([0, 0, 0, 1.0], [1.0], ux)
    v[:n, 1] = lfilter([0.2], [1.0, -0.8], ux)
    v[n:, 0] = -2.0 * uy
    v[n:, 1] = lfilter([0.5, 0.5], [1.0], uy)
    frf = estimate_frf(FS, u, v, nperseg=1024)
    assert frf.meta["mode"] == "siso"
    f = frf.freq_hz
    sel = f < 0.45 * FS
    ph = np.unwrap(np.angle(frf.G[sel, 0, 0]))
    np.testing.assert_allclose(ph, -2 * np.pi * f[sel] * 3 / FS, atol=0.02)
    lp = dfrf([0.2], [1.0, -0.8], f[sel])
    np.testing.assert_allclose(frf.G[sel, 1, 0], lp, rtol=0.03)
    assert np.all(np.angle(frf.G[sel, 1, 0]) < 0)  # a low-pass lags
    np.testing.assert_allclose(frf.G[sel, 0, 1], -2.0, atol=1e-9)
    np.testing.assert_allclose(frf.G[sel, 1, 1], dfrf([0.5, 0.5], [1.0], f[sel]), atol=3e-3)
    assert np.all(frf.coherence[sel] > 0.95)


def test_mimo_h1_recovers_a_nonsymmetric_system_from_correlated_inputs():
    rng = np.random.default_rng(1)
    n = 2**17
    e1, e2 = rng.normal(size=n), rng.normal(size=n)
    u = np.column_stack([e1, 0.7 * e1 + 0.5 * e2])   # strongly correlated inputs
    h = {(0, 0): [1.0, 0.5], (0, 1): [0.0, 0.3], (1, 0): [-0.8, 0.0, 0.2], (1, 1): [0.4]}
    v = np.zeros_like(u)
    for (a, b), taps in h.items():
        v[:, a] += lfilter(taps, [1.0], u[:, b])
    frf = estimate_frf(FS, u, v, nperseg=2048)
    assert frf.meta["mode"] == "mimo"
    G_true = np.zeros_like(frf.G)
    for (a, b), taps in h.items():
        G_true[:, a, b] = dfrf(taps, [1.0], frf.freq_hz)
    assert np.max(np.abs(frf.G - G_true)) < 5e-3
    # The naive transposed matrix form would not match this non-symmetric system.
    assert np.max(np.abs(np.transpose(frf.G, (0, 2, 1)) - G_true)) > 0.3
    # Noise-free, but the filters' memory across segment edges is not explained by the segment.
    assert np.min(frf.coherence) > 0.995


def test_coherence_follows_the_output_snr():
    rng = np.random.default_rng(2)
    n = 2**17
    u = rng.normal(size=(n, 2))
    v = u @ np.array([[1.0, 0.0], [0.0, 1.0]]).T + rng.normal(size=(n, 2))  # SNR 1 on each output
    frf = estimate_frf(FS, u, v, nperseg=1024, mode="mimo")
    # Multiple coherence = S_signal / (S_signal + S_noise) = 0.5 (bias ~ 1/averages).
    assert abs(np.mean(frf.coherence) - 0.5) < 0.02


def test_rejects_bad_records():
    u = np.zeros((1000, 2))
    with pytest.raises(ValueError, match=r"v must have the shape of u \(1000, 2\); got \(999, 2\)"):
        estimate_frf(FS, u, np.zeros((999, 2)))
    with pytest.raises(ValueError, match="t must be uniformly sampled"):
        t = np.arange(1000) / FS
        t[500:] += 0.5 / FS
        estimate_frf(t, np.ones((1000, 2)), np.ones((1000, 2)))
    with pytest.raises(ValueError, match=r"nperseg must be an integer in \[16, 1000\]"):
        estimate_frf(FS, np.ones((1000, 2)), np.ones((1000, 2)), nperseg=4096)
    with pytest.raises(ValueError, match="mode must be 'auto', 'siso' or 'mimo'; got 'x'"):
        estimate_frf(FS, np.ones((1000, 2)), np.ones((1000, 2)), mode="x")
    rng = np.random.default_rng(0)
    u1 = np.column_stack([rng.normal(size=4096), np.zeros(4096)])
    with pytest.raises(ValueError, match="the inputs are not jointly excited"):
        estimate_frf(FS, u1, u1, nperseg=256, mode="mimo")


def test_multisine_has_no_leakage_at_the_resonance_but_hann_random_does():
    stage = load("yong2009")
    k_res = {}
    for signal in ("multisine", "random"):
        frf = frf_experiment(stage, signal=signal, seconds=10, effects=LINEAR)
        G_true = stage.frf(frf.freq_hz)
        k = int(np.argmin(np.abs(frf.freq_hz - 2682.13)))
        k_res[signal] = abs(frf.G[k, 0, 0] / G_true[k, 0, 0] - 1)
        if signal == "multisine":
            band = frf.freq_hz < 8000
            # Only the sampled system's aliasing separates it from the continuous FRF.
            assert np.median(np.abs(frf.G[band] / G_true[band] - 1)) < 1e-3
    assert k_res["multisine"] < 1e-3
    assert k_res["random"] > 5 * k_res["multisine"]


def test_zoh_compensation_divides_out_the_dac_hold():
    stage = load("yong2009")
    a = frf_experiment(stage, signal="multisine", seconds=4, nperseg=8192, effects=LINEAR, zoh="keep")
    b = frf_experiment(stage, signal="multisine", seconds=4, nperseg=8192, effects=LINEAR)
    np.testing.assert_allclose(a.G, b.G * zoh_response(a.freq_hz, stage.fs_hz)[:, None, None], rtol=1e-12)
    # Half a sample of lag at 40 kHz: -45 deg at 10 kHz.
    np.testing.assert_allclose(np.angle(zoh_response(10000.0, 40000.0), deg=True), -45.0)


@pytest.mark.parametrize("excite", ["one-at-a-time", "both"])
def test_experiment_returns_band_points_with_coherence(excite):
    stage = load("yong2009")
    frf = frf_experiment(stage, seconds=4, excite=excite)
    assert frf.freq_hz[0] >= 10 and frf.freq_hz[-1] <= 10000
    assert frf.coherence is not None
    k = int(np.argmin(np.abs(frf.freq_hz - 2682.13)))
    assert frf.coherence[k, 0, 0] > 0.9   # below 1 mainly by the Hann window's leakage at the peak
    assert frf.meta["mode"] == ("mimo" if excite == "both" else "siso")


def test_experiment_rejects_bad_arguments():
    stage = load("yong2009")
    with pytest.raises(ValueError, match=r"amplitude must be in \(0, 10\] V"):
        frf_experiment(stage, amplitude=20)
    with pytest.raises(ValueError, match=r"band must satisfy 0 < low < high <= 20000 Hz .*got \(10, 30000\)"):
        frf_experiment(stage, band=(10, 30000))
    with pytest.raises(ValueError, match="excite must be one of one-at-a-time, both; got 'x'"):
        frf_experiment(stage, excite="x")
    with pytest.raises(ValueError, match="signal must be one of random, multisine; got 'chirp'"):
        frf_experiment(stage, signal="chirp")
