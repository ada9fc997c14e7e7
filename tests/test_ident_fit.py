"""Subspace identification, LM refinement and reduction, against known systems."""
import io

import control as ct
import numpy as np
import pytest

from nanoscan import paper, progress
from nanoscan.errors import FormatError
from nanoscan.ident import FRF, identify, reduce_to_design
from nanoscan.ident.subspace import subspace_fit
from nanoscan.stage import load

MODES_HZ = np.array([900.0, 2300.0, 4100.0])
ZETA = np.array([0.01, 0.02, 0.015])


def six_state_system(seed=3):
    """A stable 2x2 system with three lightly damped modes (6 states), random coupling."""
    rng = np.random.default_rng(seed)
    A = np.zeros((6, 6))
    for i, (f, z) in enumerate(zip(MODES_HZ, ZETA)):
        w = 2 * np.pi * f
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0.0, w], [-w, -2 * z * w]]
    B = rng.normal(size=(6, 2)) * 2 * np.pi * 1000
    C = rng.normal(size=(2, 6))
    D = rng.normal(size=(2, 2)) * 0.1
    return ct.ss(A, B, C, D)


def frf_of(sys, f):
    return np.transpose(sys(2j * np.pi * f), (2, 0, 1))


def true_poles(sys):
    p = np.linalg.eigvals(sys.A)
    p = p[p.imag > 0]
    return p[np.argsort(np.abs(p))]


def est_pairs(result_poles_hz, result_damping, fmin=100.0):
    m = (result_poles_hz > fmin) & (result_damping < 0.5)
    return result_poles_hz[m], result_damping[m]


def test_noise_free_poles_and_frf_exact_to_1e9():
    sys = six_state_system()
    f = np.linspace(10, 8000, 600)
    G = frf_of(sys, f)
    res = identify(FRF(f, G), order=6)
    p_true = true_poles(sys)
    fz, z = est_pairs(res.poles_hz, res.damping)
    assert fz.size == 3
    np.testing.assert_allclose(fz, np.abs(p_true) / (2 * np.pi), rtol=1e-9)
    np.testing.assert_allclose(z, -p_true.real / np.abs(p_true), rtol=1e-9)
    Gm = frf_of(res.model, f)
    assert np.linalg.norm(Gm - G) / np.linalg.norm(G) < 1e-9
    # The subspace step alone is already exact on noise-free data of the right order.
    Gs = frf_of(res.subspace_model, f)
    assert np.linalg.norm(Gs - G) / np.linalg.norm(G) < 1e-9


def test_fit_unchanged_under_state_basis_change_and_point_reordering():
    sys = six_state_system()
    rng = np.random.default_rng(7)
    T = rng.normal(size=(6, 6)) + 3 * np.eye(6)
    sys2 = ct.similarity_transform(sys, T)
    f = np.linspace(10, 8000, 500)
    w = 2 * np.pi * f
    G1, G2 = frf_of(sys, f), frf_of(sys2, f)
    perm = rng.permutation(f.size)
    fit1 = subspace_fit(w, G1, order=6)
    fit2 = subspace_fit(w[perm], G2[perm], order=6, w0=fit1.w0)
    p1 = np.sort_complex(fit1.model.poles())
    p2 = np.sort_complex(fit2.model.poles())
    np.testing.assert_allclose(p2, p1, rtol=1e-9)
    s = 1j * w / fit1.w0
    np.testing.assert_allclose(fit2.model.frf(s), fit1.model.frf(s), rtol=0, atol=1e-9 * np.abs(G1).max())


@pytest.mark.parametrize("seed", range(20))
def test_one_percent_noise_refined_modes_within_1e4_and_2pct(seed):
    sys = six_state_system()
    f = np.linspace(10, 8000, 1000)
    G = frf_of(sys, f)
    rng = np.random.default_rng(100 + seed)
    noise = (rng.normal(size=G.shape) + 1j * rng.normal(size=G.shape)) / np.sqrt(2)
    Gn = G * (1 + 0.01 * noise)
    # 1 % relative noise everywhere = constant coherence; coherence weights are then 1/|G|.
    frf = FRF(f, Gn, coherence=np.full(G.shape, 0.98))
    res = identify(frf, order=6, weight="coherence")
    p_true = true_poles(sys)
    fz, z = est_pairs(res.poles_hz, res.damping)
    assert fz.size == 3, f"a mode was lost: {fz}"
    np.testing.assert_allclose(fz, np.abs(p_true) / (2 * np.pi), rtol=1e-4)
    np.testing.assert_allclose(z, -p_true.real / np.abs(p_true), rtol=0.02)


def test_auto_order_finds_six_states_on_noise_free_data():
    sys = six_state_system()
    f = np.linspace(10, 8000, 400)
    res = identify(FRF(f, frf_of(sys, f)), order="auto")
    assert res.order == 6
    assert res.singular_values[5] > 1e6 * res.singular_values[6]


def test_yong2009_exact_frf_modes_and_fit():
    stage = load("yong2009")
    f = np.arange(10, 10000, 4.8828125)
    res = identify(FRF(f, stage.frf(f)), order=18)
    fz, z = est_pairs(res.poles_hz, res.damping, fmin=1000)
    for m in stage.modes:
        k = np.argmin(np.abs(fz - m.freq_hz))
        assert abs(fz[k] / m.freq_hz - 1) < 2e-3, (m.name, fz[k])
        assert abs(z[k] / m.damping - 1) < 0.1, (m.name, z[k])
    assert res.fit_percent["xx"] > 99 and res.fit_percent["yy"] > 99


def test_reduction_keeps_first_resonance_and_dc_gain():
    stage = load("yong2009")
    f = np.arange(10, 10000, 4.8828125)
    res = identify(FRF(f, stage.frf(f)), order=18)
    red = reduce_to_design(res)
    dc = stage.dc_gain()
    for a, ax, eq in ((0, "x", paper.gxx()), (1, "y", paper.gyy())):
        sys = red[ax]
        assert sys.nstates == 2 and sys.input_labels == [f"u_{ax}"] and sys.output_labels == [f"v_{ax}"]
        wn_eq = np.sqrt(eq.den[0][0][-1])  # Eq. (2)/(3): s^2 + a1 s + a0
        wn = np.abs(np.linalg.eigvals(sys.A))
        np.testing.assert_allclose(wn, wn_eq, rtol=0.01)
        # The DC gain kept is the identified model's (exactly); that one is the stage's to 0.2 %.
        dc_model = ct.dcgain(res.model)[a, a]
        np.testing.assert_allclose(ct.dcgain(sys), dc_model, rtol=1e-9)
        np.testing.assert_allclose(dc_model, dc[a, a], rtol=2e-3)
        # Same form as Eq. (2)/(3): a biproper numerator with the sign of the axis.
        num = np.array(sys.nanoscan_meta["num"])
        assert np.sign(num[0]) == np.sign(eq.num[0][0][0])


def test_rejects_too_few_points():
    sys = six_state_system()
    f = np.linspace(100, 5000, 5)
    with pytest.raises(ValueError, match="5 frequency points .* at least 6"):
        identify(FRF(f, frf_of(sys, f)), order=2)


def test_rejects_order_above_what_data_supports():
    sys = six_state_system()
    f = np.linspace(100, 5000, 20)
    with pytest.raises(ValueError, match=r"order must be in \[1, \d+\] for 20 frequency points.*got 30"):
        identify(FRF(f, frf_of(sys, f)), order=30)


def test_rejects_all_zero_channel():
    sys = six_state_system()
    f = np.linspace(10, 8000, 200)
    G = frf_of(sys, f)
    G[:, 0, 1] = 0
    with pytest.raises(ValueError, match="channel G_xy is zero at every frequency"):
        identify(FRF(f, G), order=6)


def test_rejects_nan_coherence():
    f = np.linspace(10, 8000, 50)
    coh = np.full((50, 2, 2), 0.9)
    coh[3, 1, 1] = np.nan
    with pytest.raises(FormatError, match="coherence must be finite"):
        FRF(f, np.ones((50, 2, 2)), coherence=coh)


def test_rejects_coherence_weight_without_coherence():
    sys = six_state_system()
    f = np.linspace(10, 8000, 200)
    with pytest.raises(ValueError, match="weight='coherence' needs an FRF with coherence"):
        identify(FRF(f, frf_of(sys, f)), order=6, weight="coherence")


def test_rejects_bad_weight_and_band():
    sys = six_state_system()
    f = np.linspace(10, 8000, 200)
    frf = FRF(f, frf_of(sys, f))
    with pytest.raises(ValueError, match="weight must be 'none' or 'coherence'; got 'sigma'"):
        identify(frf, weight="sigma")
    with pytest.raises(ValueError, match="fmin < fmax; got fmin=5000.0, fmax=100.0"):
        identify(frf, fmin=5000, fmax=100)


def test_unstable_poles_are_reflected_with_a_warning():
    sys = six_state_system()
    A = np.array(sys.A)
    A[2:4, 2:4] = [[0.0, 2 * np.pi * 2300], [-2 * np.pi * 2300, +2 * 0.02 * 2 * np.pi * 2300]]  # RHP pair
    bad = ct.ss(A, sys.B, sys.C, sys.D)
    f = np.linspace(10, 8000, 400)
    res = identify(FRF(f, frf_of(bad, f)), order=6)
    assert any("unstable pole(s) reflected" in w for w in res.warnings)
    assert np.all(np.linalg.eigvals(res.model.A).real < 0)
    assert np.all(np.linalg.eigvals(res.subspace_model.A).real < 0)


def test_log_spaced_exact_frf_of_yong2009_is_fitted():
    stage = load("yong2009")
    f = np.geomspace(10, 10000, 2000)
    res = identify(FRF(f, stage.frf(f)), order=20)
    assert min(res.fit_percent.values()) > 99
    fz, _ = est_pairs(res.poles_hz, res.damping, fmin=1000)
    for m in stage.modes:
        assert np.min(np.abs(fz / m.freq_hz - 1)) < 1e-4


def test_reduction_rejects_discrete_and_non_2x2_models():
    sys = six_state_system()
    with pytest.raises(ValueError, match=r"model must be a continuous 2x2 StateSpace; got 2x2, dt=2.5e-05"):
        reduce_to_design(ct.c2d(sys, 2.5e-5))
    with pytest.raises(ValueError, match=r"model must be a continuous 2x2 StateSpace; got 1x2"):
        reduce_to_design(sys[0, :])
    with pytest.raises(ValueError, match="order must be 2"):
        reduce_to_design(sys, order=4)


def test_refinement_jacobian_matches_finite_differences():
    from nanoscan.ident.refine import _Packer

    rng = np.random.default_rng(5)
    A = np.array(six_state_system().A)
    A7 = np.zeros((7, 7))
    A7[:6, :6] = A
    A7[6, 6] = -2 * np.pi * 3000.0  # one real pole as well
    sys = ct.ss(A7, rng.normal(size=(7, 2)) * 6000, rng.normal(size=(2, 7)), rng.normal(size=(2, 2)))
    f = np.linspace(10, 8000, 60)
    fit = subspace_fit(2 * np.pi * f, frf_of(sys, f), order=7)
    assert fit.model.lam.size == 3 and fit.model.lam_r.size == 1
    pk = _Packer(fit.model, True)
    x0 = pk.pack(pk.ref)
    s = 2j * np.pi * f / fit.w0
    J = pk.jac(pk.unpack(x0), s).reshape(-1, x0.size)
    h = 1e-6
    Jn = np.stack([(pk.unpack(x0 + h * e).frf(s) - pk.unpack(x0 - h * e).frf(s)).ravel() / (2 * h)
                   for e in np.eye(x0.size)], axis=-1)
    assert np.max(np.abs(J - Jn)) < 1e-6 * np.max(np.abs(J))


def test_rejects_block_rows_not_above_the_order():
    sys = six_state_system()
    f = np.linspace(10, 8000, 200)
    with pytest.raises(ValueError, match="block_rows must exceed the order 6 .*got 6"):
        identify(FRF(f, frf_of(sys, f)), order=6, block_rows=6)
    res = identify(FRF(f, frf_of(sys, f)), order=6, block_rows=7)
    assert res.block_rows == 7 and res.rel_error["xx"] < 1e-9


def test_an_order_far_above_the_noise_floor_is_warned_about():
    """A fixed order well beyond the singular values above the noise floor fits noise: say so."""
    from nanoscan.stage import load

    stage = load("yong2009")
    f = np.geomspace(10, 10000, 600)
    rng = np.random.default_rng(0)
    G = stage.frf(f)
    G = G * (1 + 0.01 * (rng.normal(size=G.shape) + 1j * rng.normal(size=G.shape)))
    res = identify(FRF(f, G), order=60, refine=False)
    assert any("far above" in w and "noise floor" in w for w in res.warnings), res.warnings
    ok = identify(FRF(f, G), order=16, refine=False)
    assert not any("far above" in w for w in ok.warnings), ok.warnings


def test_auto_order_search_shows_the_orders_it_tries():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    sys = six_state_system()
    f = np.linspace(10, 8000, 400)
    term = Terminal()
    progress.configure(enabled=None, stream=term)
    try:
        res = identify(FRF(f, frf_of(sys, f)), order="auto")
    finally:
        progress.configure(enabled=False)
    assert res.order == 6
    assert "order search" in term.getvalue() and "orders" in term.getvalue()
