"""Iterative learning control: the convergence condition against closed forms, the harmonic
estimate against a direct DFT on a fractional line period, and learning on simulated scans
(sensor signals only; divergence stops and keeps the best iteration)."""
import dataclasses

import control as ct
import numpy as np
import pytest

from nanoscan.track import ilc, inversion, loop as tloop
from nanoscan.track import feedforward_scan as trun

FS = 40e3


def test_contraction_of_a_scalar_learner_is_one_minus_beta_times_the_gain_ratio():
    # closed form: ||Q (1 - beta P_true / P_model)|| for a diagonal 2x2 with constant gains
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 2)) + 1j * rng.normal(size=(5, 2))
    b = a * (1 + 0.3 * (rng.normal(size=(5, 2)) + 1j * rng.normal(size=(5, 2))))
    q = rng.uniform(0.2, 1.0, size=5)
    L = np.zeros((5, 2, 2), complex)
    H = np.zeros((5, 2, 2), complex)
    for i in range(2):
        L[:, i, i] = 0.5 / a[:, i]
        H[:, i, i] = b[:, i]
    want = q * np.max(np.abs(1 - 0.5 * b / a), axis=1)
    np.testing.assert_allclose(ilc.contraction(q, L, H), want, rtol=1e-12)


def test_convergence_on_a_static_gain_has_the_closed_form_worst_case():
    """P = g (no dynamics): the +-10 % gain spread gives max(|1 - 0.5 x 0.9|, |1 - 0.5 x 1.1|) = 0.55."""
    g = ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), np.diag([1.7, -1.6]))
    loop = tloop.Loop(model=g, controller=None, fs_hz=FS, delay_samples=1)
    band = inversion.Band(pass_hz=3000.0, stop_hz=4000.0)
    h = ilc.harmonics(loop, 100.0, band)
    assert h.k.tolist() == list(range(1, 40))
    c = ilc.convergence(loop, h)
    assert c.nominal == pytest.approx(0.5, abs=1e-12)
    assert c.worst == pytest.approx(0.55, abs=1e-12)
    assert c.monotone


def test_harmonics_of_a_fractional_line_period_match_a_direct_dft():
    """270 Hz at 40 kHz: 148.15 samples a line. A periodic error plus a slow ramp and noise: the
    learner's harmonics equal the direct DFT of the periodic part at k x rate."""
    rate, lines = 270.0, 64
    n = int(round(lines * FS / rate))
    t = np.arange(n) / FS
    line = np.minimum(np.floor(np.arange(n) * rate / FS).astype(int), lines - 1)
    k = np.arange(1, 6)
    rng = np.random.default_rng(0)
    C = rng.normal(size=(5, 2)) + 1j * rng.normal(size=(5, 2))
    periodic = 2 * np.real(np.exp(2j * np.pi * rate * np.outer(t, k)) @ C)
    e = periodic + np.column_stack([3 * t, -2 * t]) + 0.01 * rng.normal(size=(n, 2))
    plan = ilc.learn_plan(k, rate, FS, line, lines, 0)
    E = plan.error_harmonics(e)
    np.testing.assert_allclose(E, C, atol=0.02 * np.abs(C).max())


def test_synthesized_correction_matches_the_fourier_sum():
    rate, k0, n = 270.0, 400, 3000
    k = np.arange(1, 6)
    C = np.array([[1.0 + 2j, -0.5j], [0.3, 0.2 + 0.1j], [0.1j, -0.2], [0.05, 0.05], [0.02j, 0.01]])
    plan = ilc.learn_plan(k, rate, FS, np.zeros(n, int), 1, k0)
    got = plan.synthesize(C)
    t = np.arange(-k0, n) / FS
    want = 2 * np.real(np.exp(2j * np.pi * rate * np.outer(t, k)) @ C)
    np.testing.assert_allclose(got[k0:], want[k0:], atol=1e-4 * np.abs(want).max())
    assert np.all(got[:k0 - int(ilc.FADE_IN_S * FS)] == 0)


LINEAR = {"hysteresis": False, "creep": False, "drift": False, "noise": False, "quantization": False}


@pytest.fixture(scope="module")
def setup_540(yong2009, paper_design):
    return trun.prepare(yong2009, paper_design.controller, yong2009.linear(pade_order=6), rate_hz=540.0, lines=48,
                        shape="rounded")


def test_learning_reads_only_the_sensor_and_shrinks_the_error(setup_540, monkeypatch):
    """The learner is given scans whose true position is NaN: it learns from ``measured`` alone."""
    real = trun.scan_with

    def blind(setup, signal, *, seed=0):
        res = real(setup, signal, seed=seed)
        return dataclasses.replace(res, position=np.full_like(res.position, np.nan))

    monkeypatch.setattr(trun, "scan_with", blind)
    res = trun.learn(setup_540, iterations=6)
    rep = [h["x_repeatable"] for h in res.history]
    assert rep[-1] < 0.25 * rep[0]
    assert res.convergence.monotone and not res.diverged
    assert np.all(np.isfinite(res.coef))


def test_learning_reports_its_iterations_as_a_progress_task(setup_540, monkeypatch):
    """The learning loop is one progress task, "ILC learning", advanced once per update (nanoscan.progress)."""
    from nanoscan import progress

    seen = []
    real = progress.task

    def spy(name, total=None, unit="", start=0):
        t = real(name, total, unit, start)
        seen.append(t)
        return t

    monkeypatch.setattr(progress, "task", spy)
    res = trun.learn(setup_540, iterations=2)
    tasks = [t for t in seen if t.name == "ILC learning"]
    assert len(tasks) == 1 and tasks[0].total == 2 and tasks[0].unit == "iterations"
    assert tasks[0].done == res.iterations - 1          # updates: one fewer than the scans


def test_a_wrong_model_diverges_stops_and_keeps_the_best_iteration(yong2009, paper_design, setup_540):
    """Learning filter built on the model with the wrong sign: the error grows; iteration 0 is kept."""
    wrong = dataclasses.replace(setup_540, loop=dataclasses.replace(setup_540.loop, gain_scale=-1.0))
    res = trun.learn(wrong, iterations=10)
    assert res.diverged
    assert res.stop_reason.startswith("diverged at iteration ") and res.stop_reason.endswith("kept iteration 0")
    assert res.best_iteration == 0
    np.testing.assert_array_equal(res.coef, 0)
    assert "\n" not in res.stop_reason


def test_growth_outside_the_band_is_divergence_and_the_smallest_measured_error_is_kept(setup_540, monkeypatch):
    """Issue 22 item 2: the whole measured error decides. A component outside the learning band
    (here 9.5 kHz, added to the sensor reading) that grows 3x per iteration is not what the
    learner reaches; learning must stop as diverged on the measured error and keep the
    iteration whose whole measured error was smallest."""
    real = trun.scan_with
    calls = []

    def growing(setup, signal, *, seed=0):
        res = real(setup, signal, seed=seed)
        amp = 20e-3 * 3.0 ** max(0, len(calls) - 1)      # V; iterations 0 and 1 equal, then x3
        calls.append(amp)
        t = np.arange(res.measured.shape[0]) / setup.raster.fs_hz
        return dataclasses.replace(res, measured=res.measured + amp * np.sin(2 * np.pi * 9.5e3 * t)[:, None])

    monkeypatch.setattr(trun, "scan_with", growing)
    res = trun.learn(setup_540, iterations=10)
    assert res.diverged and res.stop_reason.startswith("diverged at iteration ")
    assert "measured error" in res.stop_reason
    totals = [max(h["x"], h["y"]) for h in res.history]
    assert res.best_iteration == int(np.argmin(totals))
    assert totals[-1] > trun.DIVERGE * min(totals)


def test_learning_rejects_bad_iteration_counts(setup_540):
    from nanoscan.errors import ConfigError

    with pytest.raises(ConfigError, match=r"iterations must be an integer in \[0, 100\]; got -1"):
        trun.learn(setup_540, iterations=-1)
    with pytest.raises(ConfigError, match=r"start correction must have shape"):
        trun.learn(setup_540, iterations=1, start=np.zeros((99, 2)))


def test_reference_injection_learns_as_well(yong2009, paper_design):
    """Injected at the loop reference (L = T^-1) the learner converges too; its convergence check holds."""
    s = trun.prepare(yong2009, paper_design.controller, yong2009.linear(pade_order=6), rate_hz=540.0, lines=48,
                     shape="rounded", injection="reference")
    res = trun.learn(s, iterations=6)
    rep = [h["x_repeatable"] for h in res.history]
    assert rep[-1] < 0.25 * rep[0] and res.convergence.monotone
