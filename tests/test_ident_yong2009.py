"""Identification of the simulated yong2009 stage measured as in the paper (Sec. 4), default settings."""
import numpy as np
import pytest

from nanoscan import paper
from nanoscan.ident import fit_metrics, frf_experiment, identify, reduce_to_design
from nanoscan.ident.plots import model_frf
from nanoscan.stage import load


@pytest.fixture(scope="module")
def stage():
    return load("yong2009")


@pytest.fixture(scope="module", params=["one-at-a-time", "both"])
def measured(request, stage):
    # Defaults: 20 s, 30 mV peak random noise 10 Hz - 10 kHz, all effects on; the paper measured
    # one input at a time, "both" exercises the matrix H1 and the multiple coherence.
    return frf_experiment(stage, excite=request.param)


@pytest.fixture(scope="module", params=["none", "coherence"])
def result(request, measured):
    return identify(measured, weight=request.param)


def test_poles_within_0p2_percent_and_damping_within_10_percent(stage, result):
    f, z = result.poles_hz, result.damping
    light = z < 0.3
    f, z = f[light], z[light]
    used = set()
    for m in sorted(stage.modes, key=lambda m: m.freq_hz):
        # Modes at the same frequency (x2/y2, x3/y3) must be matched by distinct poles.
        order = np.argsort(np.abs(f - m.freq_hz))
        k = next(int(i) for i in order if int(i) not in used)
        used.add(k)
        assert abs(f[k] / m.freq_hz - 1) < 2e-3, (m.name, f[k])
        assert abs(z[k] / m.damping - 1) < 0.10, (m.name, z[k])


def test_direct_channels_fit_95_percent_over_10hz_8khz(measured, result):
    band = (measured.freq_hz >= 10) & (measured.freq_hz <= 8000)
    fit, _ = fit_metrics(model_frf(result.model, measured.freq_hz[band]), measured.G[band])
    assert fit["xx"] >= 95 and fit["yy"] >= 95, fit


def test_refinement_does_not_lose_to_the_subspace_fit(result):
    for ab in ("xx", "xy", "yx", "yy"):
        assert result.rel_error[ab] <= result.subspace_rel_error[ab] * 1.001


def test_refinement_cuts_the_subspace_error_by_a_tenth_or_more(measured, result):
    """The LM refinement's claim (docs/identification.md section 4): it fits the measured FRF
    better than the subspace model it starts from. Both models are evaluated by python-control
    on the measured points; an idle refinement (a no-op) leaves the ratio at 1 and fails."""
    band = (measured.freq_hz >= result.fmin_hz) & (measured.freq_hz <= result.fmax_hz)
    f, G = measured.freq_hz[band], measured.G[band]
    e_ref = np.linalg.norm(model_frf(result.model, f) - G)
    e_sub = np.linalg.norm(model_frf(result.subspace_model, f) - G)
    assert e_ref <= 0.9 * e_sub, (e_ref / e_sub, result.order)


def test_reductions_resonate_within_1_percent_of_eq2_eq3(result):
    red = reduce_to_design(result)
    for ax, eq in (("x", paper.gxx()), ("y", paper.gyy())):
        wn_eq = np.sqrt(eq.den[0][0][-1])
        wn = np.abs(np.linalg.eigvals(red[ax].A))
        np.testing.assert_allclose(wn, wn_eq, rtol=0.01)
