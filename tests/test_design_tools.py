"""Discretization, balanced truncation, automatic band-pass weights and the figures."""
import numpy as np
import pytest
import control as ct

from nanoscan import paper
from nanoscan.design import hinf_axis, design_stage
from nanoscan.design.discretize import discretize
from nanoscan.design.reduce import balanced_truncation
from nanoscan.design.weights import auto_bandpass


@pytest.fixture(scope="module")
def kx():
    return hinf_axis(paper.gxx(), "paper", axis="x", wu=1e-3)


def test_tustin_prewarp_matches_python_control(kx):
    f1 = kx.first_resonance_hz
    ours = discretize(kx.controller, 40e3, method="tustin", prewarp_hz=f1)
    ref = ct.sample_system(kx.controller, 1 / 40e3, method="tustin", prewarp_frequency=2 * np.pi * f1)
    z = np.exp(2j * np.pi * np.logspace(0, 4.2, 60) / 40e3)
    a = np.array([ours(zz) for zz in z]).ravel()
    b = np.array([ref(zz) for zz in z]).ravel()
    assert np.allclose(a, b, rtol=1e-7)
    # Pre-warping puts the controller's response at f1 exactly where the continuous one is.
    assert ours(np.exp(2j * np.pi * f1 / 40e3)) == pytest.approx(kx.controller(2j * np.pi * f1), rel=1e-9)


def test_zoh_matches_python_control(kx):
    ours = discretize(kx.controller, 40e3, method="zoh")
    ref = ct.sample_system(kx.controller, 1 / 40e3, method="zoh")
    assert np.allclose(ours.A, ref.A, atol=1e-10) and np.allclose(ours.B, ref.B, rtol=1e-8, atol=1e-14)


def test_balanced_truncation_keeps_integrator_and_meets_bound(kx):
    for K in (kx.controller, kx.controller_d):
        red = balanced_truncation(K, 6)
        assert red.n_unstable == 1                        # the exact integrator is kept
        p = red.model.poles()
        assert np.min(np.abs(p - (1.0 if K.dt else 0.0))) < 1e-9
        # H-inf error bound of the stable part: compare on a grid (the integrator cancels exactly).
        f = np.logspace(0, 4.2, 400)
        s = np.exp(2j * np.pi * f * K.dt) if K.dt else 2j * np.pi * f
        err = max(abs(K(x) - red.model(x)) for x in s)
        assert err <= red.error_bound * (1 + 1e-6)


def test_balanced_truncation_is_the_same_in_continuous_and_discrete_time(kx):
    # Tustin maps Hankel singular values exactly: the discrete controller's must equal the continuous ones
    # up to two things, each bounded here.
    # (1) The solver. sigma_i = sv(Lo' Lc) from Hammarling factors Lc, Lo with errors <= n eps ||L|| each,
    #     so |d sigma_i| <= ||dLo|| ||Lc|| + ||Lo|| ||dLc|| <= 2 n eps kappa sigma_1, kappa = ||Lc|| ||Lo|| / sigma_1
    #     (31 here after the power-of-2 state scaling); 2 n eps kappa sigma_1 per domain, 4 n eps kappa sigma_1
    #     for the difference. (Squaring first and taking square roots gave sqrt(eps) sigma_1 instead.)
    # (2) The realizations. Tustin's matrices and the split of the integrator from the 3.2 Hz pole (an
    #     ill-conditioned additive decomposition) round differently in the two domains, so the two stable parts
    #     are different transfer functions; |sigma_i(G1) - sigma_i(G2)| <= ||G1 - G2 - c||_inf for any constant
    #     c (Hankel values are 1-Lipschitz in the Hankel norm, which a constant does not change). A 60-digit
    #     computation of the two stable parts put the smallest value at 4.4729e-10 vs 2.4594e-10: the
    #     realizations really differ by 7e6 eps sigma_1 there, so that term is measured (on a dense grid).
    from nanoscan.design.reduce import _gramian_factors, _split_stable

    T = 1 / 40e3
    Kd = discretize(kx.controller, 40e3, method="tustin")
    hc = balanced_truncation(kx.controller, 4).hankel
    hd = balanced_truncation(Kd, 4).hankel
    n = len(hc)
    w = np.logspace(-3, np.log10(0.999 * np.pi / T), 8000)
    parts, kappa = [], 0.0
    for K, x in ((kx.controller, 1j * w), (Kd, (1 + 0.5j * w * T) / (1 - 0.5j * w * T))):
        A, B, C = _split_stable(*(np.asarray(M, dtype=float) for M in (K.A, K.B, K.C)), K.dt)[:3]
        A, B, C, Lc, Lo = _gramian_factors(A, B, C, K.dt)     # as balanced_truncation scales them
        kappa = max(kappa, np.linalg.norm(Lc, 2) * np.linalg.norm(Lo, 2) / hc[0])
        parts.append(np.array([(C @ np.linalg.solve(xi * np.eye(len(A)) - A, B))[0, 0] for xi in x]))
    dG = parts[0] - parts[1]
    c = 0.5 * (dG.real.max() + dG.real.min()) + 0.5j * (dG.imag.max() + dG.imag.min())
    realization_gap = np.max(np.abs(dG - c))
    assert realization_gap < 1e-8 * hc[0]                  # the two models agree to rounding
    assert np.all(np.abs(hc - hd) <= realization_gap + 4 * n * np.finfo(float).eps * kappa * hc[0])


def test_small_hankel_values_are_accurate_to_eps_sigma1():
    # A = R diag(-1, -2) R', B = R [1, delta]', C = B' (R a 30-degree rotation) is symmetric, so Q = P and the
    # Hankel values are the eigenvalues of P = R [[1/2, delta/3], [delta/3, delta^2/4]] R' (closed form):
    # the small one is det / large = 2 det / (tr + sqrt(tr^2 - 4 det)), det = delta^2 / 72, 2.8e-14 here.
    # Square roots of a computed Gramian's eigenvalues would give it an error of sqrt(eps) sigma_1 = 7e-9.
    delta, th = 1e-6, np.pi / 6
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    B = R @ np.array([[1.0], [delta]])
    h = balanced_truncation(ct.ss(R @ np.diag([-1.0, -2.0]) @ R.T, B, B.T, [[0.0]]), 2).hankel
    tr, det = 0.5 + delta ** 2 / 4, delta ** 2 / 72
    small = 2 * det / (tr + np.sqrt(tr * tr - 4 * det))
    assert np.abs(h - [tr - small, small]).max() <= 20 * np.finfo(float).eps * h[0]


def test_truncation_never_splits_a_lightly_damped_pair():
    # Two modes in modal form (1 kHz and 3 kHz, zeta = 0.01); their Hankel singular values come in
    # nearly equal pairs.
    blocks = []
    for f0, g in ((1e3, 1.0), (3e3, 0.3)):
        w = 2 * np.pi * f0
        blocks.append(ct.ss([[0.0, w], [-w, -2 * 0.01 * w]], [[0.0], [w]], [[g, 0.0]], [[0.0]]))
    G = ct.parallel(*blocks)
    red = balanced_truncation(G, 1)
    assert abs(red.hankel[0] - red.hankel[1]) < 0.05 * red.hankel[0]
    assert red.order == 2                 # asked for 1: raised to keep the pair of the 1 kHz mode
    assert np.abs(red.model.poles()[0]) == pytest.approx(2 * np.pi * 1e3, rel=0.02)


def test_auto_bandpass_peaks_on_the_coupling_resonance():
    f = np.logspace(2, 4.2, 4000)
    G = paper.gxx() * 0.05
    H = np.array([G(2j * np.pi * fi) for fi in f])
    W = auto_bandpass(f, H, n_peaks=1)
    mags = np.abs([W(2j * np.pi * fi) for fi in f])
    f_peak = f[np.argmax(mags)]
    assert f_peak == pytest.approx(2682, rel=0.02)
    assert np.max(mags) == pytest.approx(np.max(np.abs(H)), rel=0.1)
    with pytest.raises(ValueError, match="no coupling resonance"):
        auto_bandpass(f, np.ones_like(f))


def test_auto_weights_design_on_the_stage_is_verified():
    res = design_stage("yong2009", weights="auto", wu=1e-3)
    for ax in ("x", "y"):
        assert res.weights[ax].name == "auto"
        assert abs(res.axes[ax]["achieved_norm"] / res.axes[ax]["gamma"] - 1) < 0.01
    assert res.mimo_loops["true stage"]["stable"]


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_figures_are_written(tmp_path):
    from nanoscan.design import plots

    res = design_stage("yong2009", wu=1e-3)
    # figsize x dpi 120 of each plot in nanoscan.design.plots (bbox "tight" trims a little)
    for fn, size_in in (("plot_weights", (10, 3.8)), ("plot_controllers", (7, 6)), ("plot_closed_loop", (9, 6.5))):
        out = getattr(plots, fn)(res, tmp_path / f"{fn}.png")
        _assert_is_a_drawn_figure(out, size_in)


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_auto_weights_from_a_measured_frf_csv(tmp_path, run_cli):
    from nanoscan.ident import FRF, write_frf_csv
    from nanoscan.stage import load as load_stage

    st = load_stage("yong2009")
    f = np.logspace(1, np.log10(15e3), 1500)
    write_frf_csv(tmp_path / "frf.csv", FRF(freq_hz=f, G=st.frf(f)))
    res = design_stage(st, weights="auto", wu=1e-3, frf=tmp_path / "frf.csv")
    # The x-loop weight peaks on the coupling resonance of G_xy (the y mode near 2.7 kHz).
    fw = np.logspace(3, 4, 3000)
    w = np.abs([res.weights["x"].w_bp(2j * np.pi * fi) for fi in fw])
    assert 2500 < fw[np.argmax(w)] < 2900
    out = tmp_path / "c.json"
    proc = run_cli("design", "yong2009", "--weights", "auto", "--frf", tmp_path / "frf.csv", "--wu", "1e-3", "--out", out)
    assert proc.returncode == 0, proc.stderr
    from nanoscan.formats.controller_json import load as load_controller

    ctrl = load_controller(out)                  # a valid nanoscan.controller/1 file: both axes, at the stage's rate
    assert ctrl.fs_hz == pytest.approx(st.fs_hz)
    for K in (ctrl.x, ctrl.y):
        assert K.dt == pytest.approx(1 / st.fs_hz) and np.max(np.abs(K.poles())) <= 1 + 1e-9


def test_mimo_controller_figures(tmp_path):
    from nanoscan.design import plots

    res = design_stage("yong2009", method="hinf-mimo", wu=3e-4)
    for fn, size_in in (("plot_controllers", (7, 6)), ("plot_closed_loop", (9, 6.5))):
        _assert_is_a_drawn_figure(getattr(plots, fn)(res, tmp_path / f"{fn}.png"), size_in)


def _assert_is_a_drawn_figure(path, size_in):
    """The PNG decodes, has about the figure's size at 120 dpi, and has curves on it (not a blank canvas)."""
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    h, w = img.shape[:2]
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    assert 0.7 * 120 * size_in[0] <= w <= 1.1 * 120 * size_in[0] and 0.7 * 120 * size_in[1] <= h <= 1.1 * 120 * size_in[1]
    rgb = img[..., :3].reshape(-1, 3)
    assert len(np.unique(np.round(rgb * 255).astype(int), axis=0)) > 50        # lines, text, antialiasing
    colored = np.ptp(rgb, axis=1) > 0.3                                         # saturated (curve) pixels
    assert colored.mean() > 1e-3


def test_auto_bandpass_on_the_stage_resembles_the_papers_eq4():
    # Eq. (4) was tuned by hand on the measured G_xy; the rule reads the same FRF: main peak on the
    # first mode, the lifting section's zero between modes 1 and 2, its pole between modes 2 and 3.
    from nanoscan.stage import load as load_stage

    st = load_stage("yong2009")
    f = np.logspace(2, np.log10(18e3), 6000)
    G = st.frf(f)
    W = auto_bandpass(f, G[:, 0, 1] / abs(G[0, 1, 1]))
    z = np.sort(np.abs(W.zeros()))
    p = np.sort(np.abs(W.poles()))
    ref_p = np.sort(np.abs(ct.ss(paper.w_bpx()).poles()))
    ref_z = np.sort(np.abs(ct.ss(paper.w_bpx()).zeros()))
    assert p[0] / (2 * np.pi) == pytest.approx(ref_p[0] / (2 * np.pi), rel=0.03)      # 2.7 kHz
    assert p[-1] == pytest.approx(ref_p[-1], rel=0.15)                                 # 7 kHz
    assert z[-1] == pytest.approx(ref_z[-1], rel=0.15)                                 # 3.75 kHz


def test_frf_evaluation_matches_the_stages_closed_form():
    # stage.linear() is nearly defective (near-degenerate mode pair) and badly scaled; the evaluator
    # must still reproduce the exact FRF (Pade-6 sensor delay: exact to 1e-9 below 3 kHz).
    from nanoscan.design.verification import FrfEvaluator
    from nanoscan.stage import load as load_stage

    st = load_stage("yong2009")
    f = np.logspace(0, np.log10(3000), 400)
    got = FrfEvaluator(st.linear())(f)
    ref = st.frf(f)
    assert np.max(np.abs(got - ref)) < 1e-6 * np.max(np.abs(ref))



def test_frf_of_a_badly_scaled_generalized_plant_matches_its_blocks():
    # Issue 11: the generalized plant of the notch design on family seed 28 (y) has entries of A from
    # 0.9 to 4.5e18 and a defective A (the integrator shift on W_p's pole: the dense path). Unbalanced,
    # the LU was 60 % wrong on z1 <- u_h at the 4.3 kHz mode (zeta 0.0027), and the LFT sweep reported a
    # false peak. Oracle: the same entries built from the blocks' own FRFs, z1 <- u_h = -W_p G Pade / (s + eps)
    # and z3 <- u_h = W_t G Pade / (s + eps).
    from _design_cases import notch_case
    from nanoscan.design.frequency import FrfEvaluator
    from nanoscan.design.plant import default_eps, pade_ss

    c = notch_case(28, "y", 0.17, 3.16e-5)
    G, f1, Wa, tau, P = c.G, c.f1, c.W, c.tau, c.gp.P
    eps = default_eps(Wa)
    ev = FrfEvaluator(P, allow_hessenberg=False)
    assert ev.modal is None and np.abs(P.A).max() > 1e15       # the case under test: dense path, badly scaled
    f = np.concatenate([np.linspace(f1 - 40.0, f1 + 40.0, 81), np.logspace(0, 4.5, 100)])
    s = 2j * np.pi * f

    def fe(m):
        return FrfEvaluator(m)(f)[:, 0, 0]

    common = fe(G) * fe(pade_ss(tau, 2)) / (s + eps)
    got = ev(f)
    for row, ref in ((0, -fe(Wa.w_p) * common), (2, fe(Wa.w_t) * common)):
        assert np.max(np.abs(got[:, row, 2] - ref) / np.abs(ref)) < 1e-9


@pytest.mark.parametrize("seed", [11, 36])
def test_frf_of_a_zoh_stage_with_entries_down_to_1e44_matches_the_continuous_stage(seed):
    # Family seed 11: the ZOH equivalent of the 38-state stage has entries of A down to 1.6e-44;
    # balancing scales its states by up to 2e40 and the balanced Hessenberg solve alone put G_xy at
    # -6.6e5 instead of -0.089 (found by bench_anystage). Seed 36 (30 states, cond(V) 1.9e6): the
    # modal sum gave Y = 20700 at 10 Hz instead of 2.30 until the probe dropped the modal form.
    # Oracle: the stage's closed-form FRF with the hold's half-sample delay, which the ZOH equivalent
    # matches to O((pi f / fs)^2) well below fs.
    import control as ct
    from nanoscan.design.frequency import FrfEvaluator
    from nanoscan.design.slycot_free import as_ss
    from nanoscan.stage.family import random_stage

    st = random_stage(seed)
    Gd = ct.c2d(as_ss(st.linear()), 1.0 / st.fs_hz, method="zoh")
    ev = FrfEvaluator(Gd)
    assert ev.modal is None and Gd.nstates > 24          # the solve path is the one under test
    f = np.array([10.0, 50.0, 136.0, 300.0])
    got = ev(f)
    ref = st.frf(f) * np.exp(-1j * np.pi * f / st.fs_hz)[:, None, None]
    assert np.max(np.abs(got - ref) / np.abs(ref)) < 2e-3
