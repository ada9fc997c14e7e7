"""D-G-K iteration (robust/dk.py): the scalings, the scaled plant, the refusals, and (slow) a design verified."""
import itertools
import re

import control as ct
import numpy as np
import pytest

from nanoscan.errors import ConfigError, DesignError
from nanoscan.robust import dk
from nanoscan.robust.mu_dg import certify, dg_bound
from nanoscan.robust.scalings import sections_ss
from nanoscan.robust.vary import vary_stage
from nanoscan.sim.loop import controller_ss, spectral_radius


# -- the box and the refusals ------------------------------------------------------------------

def test_parse_dk_box_adds_unmodelled_to_the_robust_syntax():
    box = dk.parse_dk_box("f1=0.7:1.3,unmodelled=0.2,gain=0.9:1.1")
    assert box == {"f1_scale": (0.7, 1.3), "gain_x_scale": (0.9, 1.1), "gain_y_scale": (0.9, 1.1),
                   "unmodelled": (0.0, 0.2)}
    assert dk.parse_dk_box("f1=0.7:1.3,disk=3") == {"f1_scale": (0.7, 1.3), "disk_margin_db": (0.0, 3.0)}


@pytest.mark.parametrize("text, match", [
    ("disk=0", r"disk: the gain margin must be in \(0, 20\] dB; got 0$"),
    ("disk=abc", r"must be disk=DB, DB a number in \(0, 20\]"),
    ("f1=0.9:1.1,disk=3,disk=4", "disk is given twice"),
    ("unmodelled=0", r"unmodelled: the relative error must be in \(0, 1\]; got 0$"),
    ("unmodelled=1.5", r"must be in \(0, 1\]; got 1.5"),
    ("unmodelled=abc", r"must be unmodelled=RHO, RHO a number in \(0, 1\]"),
    ("unmodelled=0.1,unmodelled=0.2", "given twice"),
    ("f1=0.7", "NAME=LOW:HIGH")])
def test_parse_dk_box_refuses_in_one_line(text, match):
    with pytest.raises(ConfigError, match=match) as exc:
        dk.parse_dk_box(text)
    assert "\n" not in str(exc.value)


def test_d_order_too_high_for_the_grid_is_refused():
    assert dk.max_d_order(70) == 6 and dk.max_d_order(20) == 1 and dk.max_d_order(4) == 0
    assert dk.check_d_order(3, 70) == 3
    for bad in (7, -1, 2.5, True):
        with pytest.raises(ConfigError, match=r"--d-order must be an integer in \[0, 6\] for the 70-point"):
            dk.check_d_order(bad, 70)


def test_a_box_with_an_unstable_open_loop_plant_is_refused(yong2009, monkeypatch):
    real_chain = dk.chain

    def unstable(stage):                       # a vertex's chain with a pole moved into the right half plane
        ch = real_chain(stage)
        A = ch.A.copy()
        A[0, 0] = abs(A[0, 0]) + 1.0
        return type(ch)(A, ch.B, ch.C, ch.D, ch.mode_states, ch.delay_s)

    monkeypatch.setattr(dk, "chain", unstable)
    with pytest.raises(ConfigError, match=r"open-loop plant at \{.*\} is unstable \(a pole at Re s = .* >= 0\)"):
        dk.check_open_loop(yong2009, {"f1_scale": (0.9, 1.1)})


# -- fits and scalings against closed forms ----------------------------------------------------

def test_magnitude_fit_recovers_a_minimum_phase_function():
    w = np.geomspace(60.0, 1e5, 120)
    mag = 3.0 * np.abs((1j * w / 500 + 1) / (1j * w / 8000 + 1))        # closed form
    logk, z, p = dk.fit_magnitude(w, mag, 1)
    assert np.all(z > 0) and np.all(p > 0)                                # stable and minimum phase
    sys = sections_ss(logk, z, p)
    got = np.abs(dk._response(sys, w)[:, 0, 0])
    assert np.max(np.abs(np.log(got / mag))) < 1e-6
    assert np.all(np.linalg.eigvals(sys[0]).real < 0)


def test_young_form_of_the_dg_bound():
    """sigma_max((S M S^-1 / beta - j Gh)(I + Gh^2)^-1/2) <= 1 at the certified (D, G): the K step's target."""
    rng = np.random.default_rng(4)
    for _ in range(5):
        M = rng.normal(size=(4, 4)) + 1j * rng.normal(size=(4, 4))
        r = dg_bound(M)
        beta = certify(M, r.d, r.g)                 # the LMI recomputed (independent of the solver's beta)
        s = np.sqrt(r.d)
        gh = r.g / (r.d * beta)
        N = (s[:, None] * M / s[None, :] / beta - 1j * np.diag(gh)) @ np.diag(1 / np.sqrt(1 + gh ** 2))
        assert np.linalg.norm(N, 2) <= 1 + 1e-7


@pytest.fixture(scope="module")
def small_setup(yong2009):
    """The D-K plant of yong2009 over f1 +-10 %, gains +-10 %, and the nominal 2x2 controller."""
    from nanoscan.design.stage_design import design_stage

    res = design_stage(yong2009, method="hinf-mimo")
    box = {"f1_scale": (0.9, 1.1), "gain_x_scale": (0.9, 1.1), "gain_y_scale": (0.9, 1.1)}
    plant = dk.dk_plant(yong2009, box, res.weights["x"], res.weights["y"], perf_scale=res.designs["xy"].gamma)
    return plant, dk._ss(res.designs["xy"].synthesis.controller), box


def test_plant_loop_channel_is_the_stage_behind_the_loop_delays(yong2009, small_setup):
    """u -> e of the D-K plant = -(exact frf) e^{-jw(c + 1/2)T} / (jw + eps) below 1 kHz (Pade error only)."""
    plant, _, _ = small_setup
    f = np.geomspace(10.0, 1000.0, 30)
    w = 2 * np.pi * f
    P = dk._response(plant.sys, w)
    Gvu = P[:, -2:, -2:]
    T = 1 / yong2009.fs_hz
    ref = -yong2009.frf(f) * (np.exp(-1j * w * 1.5 * T) / (1j * w + plant.eps_rad_s))[:, None, None]
    assert np.max(np.abs(Gvu - ref)) / np.max(np.abs(ref)) < 1e-4


def test_scaled_plant_norm_matches_the_frequency_sweep(small_setup):
    """The scaled plant's closed loop, evaluated from its state space, equals S M R / beta + Gamma of the fitted responses."""
    plant, K, _ = small_setup
    w = 2 * np.pi * np.geomspace(50.0, 15e3, 16)
    M = dk.closed_loop_response(plant, K, w)
    beta, d, g = dk.dg_scalings(M, plant.real, plant.nw)
    sc, peak = dk.fit_scalings(M, w, beta, d, g, plant.real, 1)
    Ps = dk.scaled_plant(plant, sc)
    ref = dk.scaled_norm(M, sc, w)
    # oracle: the lower LFT of the scaled plant's own frequency response with K
    P = dk._response(Ps, w)
    Kf = dk._response(K, w)
    m = P.shape[1] - 2
    got = np.array([np.linalg.norm(P[i, :m, :m] + P[i, :m, m:] @ np.linalg.solve(np.eye(2) - Kf[i] @ P[i, m:, m:],
                                                                                 Kf[i] @ P[i, m:, :m]), 2)
                    for i in range(w.size)])
    assert np.max(np.abs(got - ref) / ref) < 1e-8
    assert abs(ref.max() - peak) < 1e-8 * peak              # the optimiser's phase-free peak is the realised one
    assert np.all(np.linalg.eigvals(Ps[0]).real < 0)        # scalings stable: the K step's plant stays stabilizable


# -- a design (slow) ---------------------------------------------------------------------------

def _python_control_radius(stage, ctrl):
    """Spectral radius of the discrete loop by python-control: c2d(ZOH) of the chain, z^-(sensor + computation)."""
    T = 1 / stage.fs_hz
    G = stage.linear(pade_order=0)
    Gd = ct.c2d(ct.ss(G.A, G.B, G.C, G.D), T, method="zoh")
    m = int(round(stage.axes["x"].sensor.delay_s / T)) + stage.converters.computation_delay_samples
    z1 = ct.ss(np.zeros((2, 2)), np.eye(2), np.eye(2), np.zeros((2, 2)), T)
    L = ct.series(ctrl.to_control(), *([z1] * m), Gd)
    cl = ct.feedback(L, np.eye(2))
    return float(np.max(np.abs(np.linalg.eigvals(cl.A))))


@pytest.mark.slow
def test_dk_design_over_f1_20_percent_is_verified(yong2009):
    box = dk.parse_dk_box("f1=0.8:1.2,gain=0.9:1.1")
    res = dk.dk_design(yong2009, box)
    rec = res.controller.meta["robust"]
    assert rec["method"] == "dk" and len(rec["dk"]["history"]) >= 2
    assert all({"gamma", "mu_peak", "d_order"} <= set(e) for e in rec["dk"]["history"])
    assert res.passed and res.mu.peak < 1 and res.random_points["unstable"] == 0
    # every vertex stable, recomputed by python-control on the ZOH-discretized chain with the delays
    for corner in itertools.product(*box.values()):
        st = vary_stage(yong2009, **dict(zip(box, corner)))
        r_pc = _python_control_radius(st, res.controller)
        assert r_pc < 1
        assert r_pc == pytest.approx(spectral_radius(st, controller_ss(res.controller)), abs=1e-6)


@pytest.mark.slow
def test_unmet_tolerance_names_what_the_best_controller_meets(yong2009):
    with pytest.raises(DesignError, match=r"--method dk: no controller of the iteration meets the box .*the best "
                                          r"\(iteration \d\) meets: stable for f1"):
        dk.dk_design(yong2009, dk.parse_dk_box("f1=0.55:1.45,gain=0.9:1.1"), max_iterations=2)


# -- the command (in-process: the source tree's CLI) ------------------------------------------

@pytest.mark.parametrize("args, rc, match", [
    (["--method", "dk"], 2, "--method dk needs --robust BOX"),
    (["--method", "dk", "--robust", "f1=0.9:1.1", "--d-order", "40"], 2, r"--d-order must be an integer in \[0, 6\]"),
    (["--method", "dk", "--robust", "f1=0.9:1.1,unmodelled=2"], 2, r"unmodelled: the relative error must be in \(0, 1\]; got 2"),
    (["--robust", "f1=0.9:1.1", "--d-order", "2"], 2, "--d-order applies to --method dk only"),
    (["--method", "dk", "--robust", "f1=0.9:1.1", "--dk-iterations", "0"], 2, r"--dk-iterations must be an integer in \[1, 20\]"),
])
def test_design_dk_refusals_write_nothing(tmp_path, capsys, args, rc, match):
    from nanoscan.cli.entry import main

    out = tmp_path / "k.json"
    assert main(["design", "yong2009", *args, "--out", str(out)]) == rc
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(match, err[0])
    assert not out.exists()


@pytest.mark.slow
def test_design_dk_command_end_to_end(tmp_path):
    """``nanoscan design --method dk`` as a user runs it (a subprocess of the installed package): exit 0, the history
    table and the one-line summary on stdout, a controller file whose meta.robust is the D-K record, and ``nanoscan
    robust`` then reports the bound over the design box from that file alone."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    import nanoscan
    from nanoscan.formats import controller_json

    env = {**__import__("os").environ, "PYTHONPATH": str(Path(nanoscan.__file__).resolve().parents[1]),
           "OPENBLAS_NUM_THREADS": "1"}
    out = tmp_path / "k.json"
    r = subprocess.run([sys.executable, "-m", "nanoscan", "design", "yong2009", "--robust", "f1=0.9:1.1,gain=0.9:1.1",
                        "--method", "dk", "--dk-iterations", "2", "--out", str(out)],
                       capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert re.search(r"^\s*iter\s+gamma\s+mu \(model\)", r.stdout, re.M)
    summary = re.search(r"\|S\| bandwidth (\d+) Hz against (\d+) Hz .*; mu ([\d.]+) over the box", r.stdout)
    assert summary, r.stdout
    ctrl = controller_json.load(out)
    rec = ctrl.meta["robust"]
    assert rec["method"] == "dk" and rec["passed"] and rec["box"]["f1_scale"] == [0.9, 1.1]
    assert float(summary.group(3)) == pytest.approx(rec["mu"]["peak"], rel=1e-2)
    assert rec["random_points"]["unstable"] == 0 and rec["random_points"]["n"] == 200
    r2 = subprocess.run([sys.executable, "-m", "nanoscan", "robust", str(out), "--stage", "yong2009", "--json", "--no-plots"],
                        capture_output=True, text=True, env=env, timeout=900)
    assert r2.returncode == 0, r2.stderr[-2000:]
    doc = json.loads(r2.stdout)
    assert doc["dk_box_mu"]["peak"] == pytest.approx(rec["mu"]["peak"], rel=1e-6)
