"""The D-G upper bound of mu: an upper bound of exact real mu, and against the exact bisection."""
import io
import itertools

import numpy as np
import pytest

from nanoscan import progress
from nanoscan.robust import boundary
from nanoscan.robust.margins import mu_diag2
from nanoscan.robust.mu import mu_bound, mu_upper_dg
from nanoscan.robust.vary import vary_stage
from nanoscan.sim.loop import controller_ss, spectral_radius


def _real_mu_two_scalars(M: np.ndarray) -> float:
    """Exact mu of diag(d1, d2), d real: on det(I - M diag(d1, d2)) = 0, d2 is a Moebius map of d1;
    scan d1 for the real roots of Im d2, refine each, keep the smallest max(|d1|, |d2|)."""
    m11, m22, det = M[0, 0], M[1, 1], np.linalg.det(M)
    d2 = lambda d1: (1 - m11 * d1) / (m22 - det * d1)  # noqa: E731
    x = np.concatenate([-np.geomspace(1e3, 1e-3, 20000), np.geomspace(1e-3, 1e3, 20000)])
    im = np.imag(d2(x))
    best = np.inf
    for k in np.nonzero(np.diff(np.signbit(im)))[0]:
        a, b = x[k], x[k + 1]
        for _ in range(80):
            m = 0.5 * (a + b)
            if np.signbit(np.imag(d2(m))) == np.signbit(np.imag(d2(a))):
                a = m
            else:
                b = m
        z = d2(0.5 * (a + b))
        if abs(z.imag) < 1e-6 * max(1.0, abs(z)):
            best = min(best, max(abs(0.5 * (a + b)), abs(z.real)))
    return 0.0 if not np.isfinite(best) else 1.0 / best


def test_dg_bound_is_an_upper_bound_of_exact_real_mu():
    rng = np.random.default_rng(11)
    ratios = []
    for _ in range(30):
        M = rng.standard_normal((2, 2)) + 0.5j * rng.standard_normal((2, 2))
        exact = _real_mu_two_scalars(M)
        ub, _ = mu_upper_dg(M)
        assert ub >= exact * (1 - 1e-6)
        assert ub <= mu_diag2(M[None])[0] * (1 + 1e-6)      # never above the complex-mu D bound
        if exact > 0:
            ratios.append(ub / exact)
    assert np.median(ratios) < 1.1                           # and close to exact typically


def test_one_real_scalar_of_a_complex_gain_is_not_destabilising():
    # 1x1: det(1 - m d) = 0 needs d = 1/m real; for complex m, real mu = 0 (G scaling finds it).
    assert mu_upper_dg(np.array([[0.3 + 0.4j]]))[0] < 1e-3
    assert mu_upper_dg(np.array([[-0.7 + 0j]]))[0] == pytest.approx(0.7, rel=1e-6)


def _box_points(rng, n: int, active: list) -> np.ndarray:
    """n points of the box surface [-1, 1]^d (one coordinate at +-1): where a scaled box first loses stability."""
    p = rng.uniform(-1.0, 1.0, (n, len(active)))
    p[np.arange(n), rng.integers(0, len(active), n)] = rng.choice([-1.0, 1.0], n)
    return p


_NAMES = {"f1": ("f1_scale",), "gain": ("gain_x_scale", "gain_y_scale")}


def _check_never_past_the_loop(stage, ctrl, f1_range, gain_range, n_points=40, seed=0, res=None):
    """1/peak (the guaranteed box scale) is <= every exact edge of boundary() on the axes, and the loop
    (nanoscan.sim.loop.spectral_radius, the discrete closed loop: an oracle independent of the LFT) is stable
    at every vertex and at random surface points of the box scaled by it."""
    res = res if res is not None else mu_bound(stage, ctrl, f1_range=f1_range, gain_range=gain_range)
    s = res.guaranteed_box_scale
    active = [(n, r) for key, r in (("f1", f1_range), ("gain", gain_range)) if r for n in _NAMES[key]]
    for name, r in active:
        iv = boundary(stage, ctrl, name)
        assert 1 + r * s <= iv.high * (1 + 1e-4) and 1 - r * s >= iv.low * (1 - 1e-4), (name, s, iv)
    cs = controller_ss(ctrl)
    pts = np.vstack([np.array(list(itertools.product((-1.0, 1.0), repeat=len(active)))),
                     _box_points(np.random.default_rng(seed), n_points, active)])
    # The full-block bound is tight: on random_stage(0), f1 +-10 %, its grid peak 4.908336 is 2e-6 below the exact
    # edge 1/t_e = 4.908346 of the f1 ray (the emulation model's distance to the sampled-data loop), so the box
    # scaled by 1/peak touches the edge, where the radius is 1 to rounding: the points are checked just inside it.
    inside = s * (1 - 1e-5)
    for p in pts:
        values = {name: 1 + r * inside * x for (name, r), x in zip(active, p)}
        assert spectral_radius(vary_stage(stage, **values), cs) < 1.0, values
    return res


@pytest.fixture(scope="module")
def paper_box_mu(yong2009, paper_design):
    """mu_bound of the paper design over the default box (f1 and gains +-10 %), computed once."""
    return mu_bound(yong2009, paper_design.controller)


@pytest.mark.parametrize("f1_range, gain_range", [(0.1, 0.0), (0.0, 0.1), (0.1, 0.1)])
def test_paper_design_bound_never_claims_past_the_exact_edges(yong2009, paper_design, paper_box_mu, f1_range, gain_range):
    box = paper_box_mu if (f1_range, gain_range) == (0.1, 0.1) else None
    res = _check_never_past_the_loop(yong2009, paper_design.controller, f1_range, gain_range, res=box)
    assert res.converged.any() and res.peak >= res.grid_peak * (1 - 1e-12)
    if gain_range and not f1_range:
        # the gain edges x 2.106 (X, 1686 Hz) and x 2.091 (Y, 1429 Hz): mu >= 0.1 / 1.0913; a plain converged
        # grid reported 0.0072 at 7807 Hz (the spikes lie between grid points)
        assert res.peak >= 0.1 / 1.0913 * (1 - 1e-3)
        assert res.guaranteed_box_scale == pytest.approx(8.0)   # stable to the walk's end (x 0.2) on the - side


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_family_bound_never_claims_past_the_exact_edges(seed):
    from nanoscan.design import design_stage
    from nanoscan.stage.family import random_stage

    stage = random_stage(seed)
    ctrl = design_stage(stage, weights="auto", method="hinf").controller
    for f1_range, gain_range in ((0.1, 0.0), (0.0, 0.1), (0.1, 0.1)):
        _check_never_past_the_loop(stage, ctrl, f1_range, gain_range, seed=seed)


def test_paper_design_peak_is_bracketed_and_converged(yong2009, paper_design, paper_box_mu):
    res = paper_box_mu
    ok = np.isfinite(res.lower)
    assert np.all(res.lower[ok] <= res.upper[ok] * (1 + 1e-9))
    assert res.converged[np.argmax(res.upper)]
    # the exact vertex (f1 +, gains +, -) loses the loop at t = 0.636729 (3038.6 Hz, bisected to 1e-9): mu >= 1.570526;
    # the converged grid bound without the crossings on its grid reported 1.5388 (claiming past it), L-BFGS-B
    # unconverged 1.61, the diagonal D-G bound 1.5751; the full-block bound is within 1e-4 of the edge
    assert 1.570526 <= res.peak < 1.570526 * (1 + 1e-4)
    assert res.peak_lower >= 1.57052
    from nanoscan.robust.mu import closed_loop_m        # at the f1-only crossing (det(I - 0.679 M_f) = 0 at 3040.53 Hz)
    from nanoscan.robust.mu_dg import real_lower
    M, _ = closed_loop_m(yong2009, paper_design.controller, [3040.53])
    assert 0.9 * res.peak < real_lower(M[0], np.array([0] * 8 + [1, 2])).value <= res.peak
    assert 0.1 / res.peak <= 0.06784                   # never guarantees past the exact f1 edge x 1.067838


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_mu_bound_shows_its_frequencies_as_progress(yong2009, paper_design):
    term = _Terminal()
    progress.configure(enabled=None, stream=term)
    try:
        res = mu_bound(yong2009, paper_design.controller, freq_hz=np.geomspace(100.0, 5000.0, 6))
    finally:
        progress.configure(enabled=False)
    assert res.upper.size == 6
    assert "mu upper bound" in term.getvalue() and "/6 frequencies" in term.getvalue()


def test_dg_bound_at_the_paper_peak_converges_in_a_few_hundred_newton_steps(yong2009, paper_design):
    # issue 24 item 4: the barrier used to start each level far from its centre (about 1000 Newton steps here,
    # most centrings stopped by their 60-step cap); now about 190. A guard on the work, not on the clock.
    from nanoscan.robust.mu import closed_loop_m
    from nanoscan.robust.mu_dg import certify, dg_bound

    M, _ = closed_loop_m(yong2009, paper_design.controller, [3038.5276])
    r = dg_bound(M[0], rel_tol=1e-4)
    assert r.newton_steps < 400
    assert r.beta == certify(M[0], r.d, r.g)
    assert 1.5709 <= r.beta < 1.5753                   # >= the exact vertex edge's 1/t_e; the old solver's 1.57514
