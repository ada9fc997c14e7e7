"""Rational D-G scalings valid at every frequency (robust/scalings.py): the realisations against Young's form and the LMI."""
import numpy as np
import pytest

from nanoscan.robust import dk
from nanoscan.robust.mu_dg import certify, dg_bound
from nanoscan.robust.scalings import ChannelScaling, _Problem, g_polynomials, optimise_scalings


def _responses(sys, w):
    return dk._response(sys, w)[:, 0, 0]


@pytest.mark.parametrize("a, c", [([3.0], [800.0]), ([-7.5, 2.0], [300.0, 9000.0]), ([10.0, -10.0], [100.0, 120.0])])
def test_realised_scaling_has_youngs_form_at_every_frequency(a, c):
    """|S| = s, |S R| = h = (1 + g^2)^-1/2 and Gamma = -j g S R: the state space is Young's N up to diagonal unitaries."""
    ch = ChannelScaling(0.7, np.array([400.0]), np.array([5000.0]), True, np.array(a), np.array(c))
    w = np.geomspace(1.0, 1e6, 400)
    S, R, G = (_responses(x, w) for x in ch.state_space())
    s, g = ch.magnitudes(w)
    h = 1 / np.sqrt(1 + g * g)
    assert np.allclose(np.abs(S), s, rtol=1e-10)
    assert np.allclose(np.abs(S * R), h, rtol=1e-9, atol=1e-12)
    assert np.allclose(G, -1j * g * S * R, rtol=1e-8, atol=1e-12)
    for part in ch.state_space():                       # every scaling stable (the K step's plant stays stabilizable)
        assert part[0].size == 0 or np.all(np.linalg.eigvals(part[0]).real < 0)


def test_spectral_factor_is_hurwitz_and_exact():
    """Q(s) Q(-s) = D^2 - N^2 with Q's roots in the left half plane (numpy's polynomial algebra as the oracle)."""
    D, N, Q = g_polynomials(np.array([4.0, -1.5]), np.array([0.3, 2.0]))
    Qm = Q * (-1.0) ** np.arange(Q.size - 1, -1, -1)             # Q(-s)
    assert np.allclose(np.polymul(Q, Qm), np.polysub(np.polymul(D, D), np.polymul(N, N)), rtol=1e-10, atol=1e-10)
    assert np.all(np.roots(Q).real < 0)


def test_scaled_norm_at_most_one_iff_the_lmi_holds():
    """sigma_max(N) <= 1 at level beta <=> M^H D M + j(GM - M^H G) <= beta^2 D at D = |S|^2, G = g |S|^2 beta (mu_dg.certify)."""
    rng = np.random.default_rng(7)
    k, n = 4, 30
    w = np.geomspace(10.0, 1e4, n)
    M = rng.normal(size=(n, k, k)) + 1j * rng.normal(size=(n, k, k))
    real = np.array([True, True, True, False])
    beta = np.array([dg_bound(m, real=np.append(real, False)[:k]).beta for m in M])
    d = np.ones((n, k))
    g = np.zeros((n, k))
    channels, peak = optimise_scalings(M, w, beta, d, g, real, 1, dk.fit_magnitude)
    level = beta.max()
    prob = _Problem(M, w, level, real, 1, channels[0].a.size)
    x = np.concatenate([np.concatenate([[c.logk], np.log(c.z), np.log(c.p)] + ([c.a, np.log(c.c)] if c.real else []))
                        for c in channels])
    rho = prob.norms(x)
    assert abs(rho.max() - peak) < 1e-9
    below = 0
    for i in range(n):
        sg = [c.magnitudes(w[i:i + 1]) for c in channels]
        dd = np.array([s[0][0] ** 2 for s in sg])
        gg = np.array([s[1][0] * s[0][0] ** 2 * level for s in sg])
        lmi = certify(M[i], dd, gg)                   # the smallest beta' with the LMI at this (D, G)
        if rho[i] <= 1 - 1e-9:
            below += 1
            assert lmi <= level * (1 + 1e-9)
        elif rho[i] >= 1 + 1e-9:
            assert lmi > level * (1 - 1e-9)
    assert below > n // 2                           # the check exercised the certificate, not only its converse


def test_gradient_matches_central_differences():
    rng = np.random.default_rng(3)
    k, n = 3, 25
    w = np.geomspace(10.0, 1e4, n)
    M = rng.normal(size=(n, k, k)) + 1j * rng.normal(size=(n, k, k))
    prob = _Problem(M, w, 2.0, np.array([True, False]), 1, 2)
    x = rng.normal(size=prob.nx) * 0.5
    for i, sl in enumerate(prob.slices):
        x[sl.start + 1:sl.start + 3] = np.log([200.0, 3000.0])
        if prob.real[i]:
            x[sl.stop - 2:sl.stop] = np.log([100.0, 2000.0])
    s, J = prob.norms(x, True)
    for j in range(prob.nx):
        e = np.zeros(prob.nx)
        e[j] = 1e-6
        num = (prob.norms(x + e) - prob.norms(x - e)) / 2e-6
        assert np.allclose(J[:, j], num, rtol=1e-5, atol=1e-7)


def test_optimised_scalings_reach_the_per_frequency_bound_on_the_dk_plant(yong2009):
    """On the D-K plant of yong2009 (f1 +-20 %), the rational scalings give the nominal 2x2 controller a scaled norm
    within 5 % of the per-frequency D-G optimum's peak (measured 1.03 here, 1.005 at +-30 %; magnitude fits of the
    optimum gave 2.75 at +-30 %, order 1)."""
    box = {"f1_scale": (0.8, 1.2), "gain_x_scale": (0.9, 1.1), "gain_y_scale": (0.9, 1.1)}
    nom = dk.nominal_start(yong2009, "paper")
    plant = dk.dk_plant(yong2009, box, nom.weights["x"], nom.weights["y"], perf_scale=nom.gamma)
    w = dk.dk_grid(yong2009, box)
    M = dk.closed_loop_response(plant, nom.Kh, w)
    beta, d, g = dk.dg_scalings(M, plant.real, plant.nw)
    sc, peak = dk.fit_scalings(M, w, beta, d, g, plant.real, 1)
    assert 1 - 1e-3 <= peak < 1.05          # below 1 only by dg_scalings' own tolerance (rel_tol 1e-3 on beta^2)
    assert abs(dk.scaled_norm(M, sc, w).max() - peak) < 1e-8 * peak
