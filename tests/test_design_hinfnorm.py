"""H-infinity norm: closed forms, independent sweeps, and slycot's ab13dd where installed."""
import numpy as np
import pytest
import control as ct
from scipy import signal

from nanoscan import paper
from nanoscan.design import hinf_norm, sweep_norm


def test_first_order_lag_norm_is_dc_gain():
    # 1/(s + a): peak 1/a at DC (closed form).
    norm, w = hinf_norm(ct.tf([1.0], [1.0, 5.0]))
    assert norm == pytest.approx(0.2, rel=1e-9)
    assert w == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("zeta", [0.005, 0.05, 0.3])
def test_second_order_resonance_matches_closed_form(zeta):
    wn = 2 * np.pi * 2682.0
    G = ct.tf([wn**2], [1.0, 2 * zeta * wn, wn**2])
    norm, w = hinf_norm(G)
    # Peak 1/(2 zeta sqrt(1 - zeta^2)) at wn sqrt(1 - 2 zeta^2).
    assert norm == pytest.approx(1 / (2 * zeta * np.sqrt(1 - zeta**2)), rel=1e-6)
    assert w == pytest.approx(wn * np.sqrt(1 - 2 * zeta**2), rel=1e-4)


def test_paper_models_match_dense_scipy_sweep():
    for G in (paper.gxx(), paper.gyy(), paper.w_bpx(), paper.w_bpy(), paper.w_p()):
        num, den = G.num[0][0], G.den[0][0]
        w = np.concatenate([[0.0], np.logspace(0, 6, 20001)])
        _, h = signal.freqs(num, den, worN=w)
        k = int(np.argmax(np.abs(h)))
        if 0 < k < w.size - 1:       # second, fine pass around the coarse peak
            _, h = signal.freqs(num, den, worN=np.linspace(w[k - 1], w[k + 1], 20001))
        ref = np.max(np.abs(h))
        norm, _ = hinf_norm(G)
        assert norm == pytest.approx(ref, rel=1e-6)
        assert norm >= ref * (1 - 2e-7)       # the level set is accurate to rtol = 1e-7 from below


def test_discrete_norm_matches_freqz_sweep_and_maps_peak_frequency():
    fs = 40e3
    Gd = ct.c2d(ct.ss(paper.gxx()), 1 / fs, "zoh")
    num, den = ct.tf(Gd).num[0][0], ct.tf(Gd).den[0][0]
    w, h = signal.freqz(num, den, worN=400001)
    k = np.argmax(np.abs(h))
    norm, w_peak = hinf_norm(Gd)
    assert norm == pytest.approx(np.abs(h[k]), rel=1e-6)
    assert w_peak == pytest.approx(w[k] * fs, rel=1e-4)    # rad/sample -> rad/s


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_mimo_norm_matches_svd_on_grid_and_sweep():
    rng = np.random.default_rng(3)
    for _ in range(5):
        A = rng.standard_normal((6, 6))
        A -= (np.max(np.linalg.eigvals(A).real) + 0.3) * np.eye(6)
        sys = ct.ss(A, rng.standard_normal((6, 3)), rng.standard_normal((2, 6)), rng.standard_normal((2, 3)))
        w = np.logspace(-3, 3, 20001)
        H = np.stack([sys(1j * wi) for wi in w])
        ref = np.max(np.linalg.svd(H, compute_uv=False)[:, 0])
        norm, _ = hinf_norm(sys)
        assert norm >= ref * (1 - 1e-10)
        assert norm == pytest.approx(ref, rel=1e-4)
        assert sweep_norm(sys)[0] == pytest.approx(norm, rel=1e-6)


def test_unstable_model_has_infinite_norm():
    assert hinf_norm(ct.tf([1.0], [1.0, -1.0]))[0] == np.inf
    assert hinf_norm(ct.ss([[1.01]], [[1.0]], [[1.0]], [[0.0]], 1e-3))[0] == np.inf


def test_matches_slycot_ab13dd_when_installed():
    slycot = pytest.importorskip("slycot")
    rng = np.random.default_rng(7)
    for _ in range(5):
        A = rng.standard_normal((8, 8))
        A -= (np.max(np.linalg.eigvals(A).real) + 0.2) * np.eye(8)
        sys = ct.ss(A, rng.standard_normal((8, 2)), rng.standard_normal((2, 8)), rng.standard_normal((2, 2)))
        A, B, C, D = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
        n = A.shape[0]
        ref = slycot.ab13dd("C", "I", "N", "D", n, 2, 2, A, np.eye(n), B, C, D)[0]
        assert hinf_norm(sys)[0] == pytest.approx(ref, rel=1e-6)


def test_discrete_pole_near_nyquist_is_handled():
    # z = -0.999: a lightly damped Nyquist-frequency mode; the norm is 1/(1 - 0.999) at theta = pi.
    sys = ct.ss([[-0.999]], [[1.0]], [[1.0]], [[0.0]], 1e-3)
    norm, w = hinf_norm(sys)
    assert norm == pytest.approx(1000.0, rel=1e-6)
    assert w == pytest.approx(np.pi / 1e-3, rel=1e-6)
