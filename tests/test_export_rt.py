"""The reference real-time loop (csrc/rt) with the generated controller in it.

Oracle for the closed loop: ``nanoscan.scan.run_scan`` / ``nanoscan.sim.simulate``, which
run the design's own (A, B, C, D) through the C core's dense state space (ns_ss) against
the same C stage with the same seed. The comparison isolates the generated controller
(realization, float32, saturation logic) and the loop's sample ordering; it says nothing
about how well the stage model matches the paper's hardware.
"""
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

import nanoscan.stage as st
from nanoscan.export import examples, export_c
from nanoscan.export.harness import find_cc
from nanoscan.export.rt import build_rt, replay_scan

pytestmark = pytest.mark.skipif(find_cc() is None, reason="no C compiler (gcc/cc) on PATH: cannot build csrc/rt")

CSRC = Path(__file__).resolve().parents[1] / "csrc"


@pytest.fixture(scope="module")
def stage():
    return st.load("yong2009")


@pytest.fixture(scope="module")
def ctrl():
    return examples.notch_integral(ki=1500.0)


@pytest.fixture(scope="module", params=[False, True], ids=["float64", "float32"])
def loop(request, ctrl, stage, tmp_path_factory):
    d = tmp_path_factory.mktemp("rt64" if not request.param else "rt32")
    export_c(ctrl, d, prefix="kc", single=request.param, stage=stage, sim_stage=True)
    return request.param, build_rt(d, "kc", CSRC)


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_replay_of_float64_export_reproduces_the_python_simulator(ctrl, stage, tmp_path):
    from nanoscan.scan.raster_scan import run_scan

    export_c(ctrl, tmp_path, prefix="kc", single=False, stage=stage, sim_stage=True)
    rt = build_rt(tmp_path, "kc", CSRC)
    py = run_scan(stage, ctrl, rate_hz=100.0, lines=16, seed=3)
    c = replay_scan(rt, stage, rate_hz=100.0, lines=16, seed=3)
    pos = c.replay.position[c.lead_in_samples:]
    scale = np.abs(py.position).max()
    assert np.abs(pos - py.position).max() <= 1e-12 * scale
    # the DAC value over period k (py.control[k]) is reported by the replay at sample k + 1
    dac = c.replay.dac[c.lead_in_samples + 1:]
    assert np.abs(dac - py.control[:-1]).max() <= 1e-12


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
@pytest.mark.parametrize("rate_hz", [40.0, 60.0, 100.0])       # Table 1's scan rates
def test_closed_loop_scan_with_generated_controller_gives_same_table1_figures_within_1pct(loop, ctrl, stage, rate_hz):
    from nanoscan.scan.raster_scan import run_scan

    single, rt = loop
    py = run_scan(stage, ctrl, rate_hz=rate_hz, seed=1).metrics
    c = replay_scan(rt, stage, rate_hz=rate_hz, seed=1).metrics
    # Table 1 reports the measured (sensor) RMS; the true Y-line RMS (~2 nm) sits at the
    # 16-bit DAC's quantization level (1 LSB = 1.3 nm of motion), where float32 rounding
    # (~4e-7 V) moves a DAC code now and then: it is held to the 1 % only for float64.
    names = ["y_line_rms_measured", "x_rms_true", "x_rms_measured"] + ([] if single else ["y_line_rms_true"])
    for name in names:
        a, b = getattr(py, name), getattr(c, name)
        assert abs(b - a) <= 0.01 * abs(a), f"{name}: python {a * 1e9:.4f} nm, generated C {b * 1e9:.4f} nm"


def test_rt_loop_runs_at_40khz_and_reports_percentiles(loop):
    # Issue 15.9: the test passed with the loop period doubled and with 7,999 of 8,000 cycles
    # overrunning. Now: the time base is 25 us (the run lasts (cycles + skipped deadlines) x 25 us,
    # not twice that), and at most 10 % of the cycles overrun. --spin-us polls the last 100 us
    # before each deadline: under SCHED_OTHER the timer wake-up latency (~75 us here) exceeds
    # the period, which the loop's header documents as what --spin-us is for.
    single, rt = loop
    t0 = time.perf_counter()
    run = rt.run(0.2, extra=("--no-rt", "--spin-us", "100"))
    wall_s = time.perf_counter() - t0
    assert run.cycles == 8000
    assert "40000 Hz" in run.stdout
    paced_s = (run.cycles + run.missed) * 25e-6          # deadlines passed at the 40 kHz time base
    assert paced_s <= wall_s <= 1.25 * paced_s + 0.15, (wall_s, paced_s, run.missed)
    assert run.overruns <= 0.10 * run.cycles, f"{run.overruns} of {run.cycles} cycles overran"
    assert 0 < run.compute_ns["p50"] <= run.compute_ns["p99"] <= run.compute_ns["max"]
    assert 0 <= run.latency_ns["p50"] <= run.latency_ns["p99"] <= run.latency_ns["max"]
    assert ("float32" if single else "float64") in run.stdout
    assert "wake-up latency" in run.stdout and "step compute" in run.stdout


def test_rt_loop_logs_every_cycle(loop, tmp_path):
    _, rt = loop
    log = tmp_path / "log.csv"
    rt.run(0.05, extra=("--no-rt", "--log", str(log)))
    data = np.loadtxt(log, delimiter=",", skiprows=1)
    assert data.shape == (2000, 4) and np.array_equal(data[:, 0], np.arange(2000))
    assert np.all(data[:, 2] > 0)


def test_card_backend_refuses_to_run_until_filled_in(loop):
    _, rt = loop
    p = subprocess.run([str(rt.exe), "--backend", "card", "--seconds", "0.01", "--no-rt"],
                       capture_output=True, text=True)
    assert p.returncode == 1 and "ns_rt_card.c" in p.stderr


def test_rt_loop_rejects_bad_arguments(loop):
    _, rt = loop
    p = subprocess.run([str(rt.exe), "--seconds", "0"], capture_output=True, text=True)
    assert p.returncode == 2 and "--seconds must be in (0, 3600]; got 0" in p.stderr
    p = subprocess.run([str(rt.exe), "--backend", "usb"], capture_output=True, text=True)
    assert p.returncode == 2 and "--backend must be sim or card; got 'usb'" in p.stderr


def _unreachable_step(stage, ctrl, tmp_path):
    """Return (positions without, with anti-windup) for 14 um on X (out of reach) for 0.1 s, then 5 um."""
    from nanoscan.sim import simulate
    from nanoscan.sim.core import EFFECTS

    export_c(ctrl, tmp_path, prefix="ka", single=False, stage=stage, sim_stage=True)
    rt = build_rt(tmp_path, "ka", CSRC)
    eff = {k: k in ("saturation", "quantization", "delay") for k in EFFECTS}
    flags = sum(1 << i for i, k in enumerate(EFFECTS) if eff[k])
    ref = np.zeros((16000, 2))
    ref[400:4400, 0] = 14e-6                 # u_x <= 3 V moves the stage ~12.7 um: the output saturates
    ref[4400:, 0] = 5e-6
    # the reference is out of reach on purpose: the drive saturates for 0.1 s, which the simulator's
    # supervision would stop as a runaway; this study of anti-windup runs unsupervised
    plain = simulate(stage, ref, ctrl, effects=eff, supervise=False).position[:, 0]
    aw = rt.replay(ref / stage.sensor_gain("x"), flags=flags, delay=True).position[:, 0]
    assert plain[4000:4400].max() == pytest.approx(aw[4000:4400].max(), rel=1e-3)   # both at the limit
    return plain, aw


def _settle_ms(p):
    out = np.flatnonzero(np.abs(p[4400:] - 5e-6) > 0.02 * 5e-6)
    return (out.max() + 1) / 40.0 if out.size else 0.0


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_antiwindup_recovers_from_an_unreachable_reference_faster_than_without(ctrl, stage, tmp_path):
    """Oracle without anti-windup: the simulator's own dense controller (ns_ss), which
    integrates through the saturation. Measured: 14.8 ms against 32.9 ms to settle within 2 %."""
    plain, aw = _unreachable_step(stage, ctrl, tmp_path)
    assert _settle_ms(aw) < 0.6 * _settle_ms(plain)


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_antiwindup_on_the_paper_design_settles_faster_with_less_undershoot(stage, tmp_path):
    """The paper's H-inf design: its W_p pole (3.2 Hz) winds up like the integrator, so the
    default anti-windup set (poles below 10 Hz) includes it. Measured: 3.9 ms and 430 nm
    undershoot against 21.6 ms and 741 nm without anti-windup."""
    design = pytest.importorskip("nanoscan.design")
    from nanoscan import paper
    from nanoscan.formats.controller_json import Controller

    dx = design.hinf_axis(paper.gxx(), axis="x")
    dy = design.hinf_axis(paper.gyy(), axis="y")
    ctrl = Controller(fs_hz=40000.0, x=dx.controller_d, y=dy.controller_d)
    plain, aw = _unreachable_step(stage, ctrl, tmp_path)
    assert _settle_ms(aw) < 0.5 * _settle_ms(plain)
    assert (5e-6 - aw[4400:].min()) < (5e-6 - plain[4400:].min())


@pytest.fixture(scope="module")
def hinf_loop32(stage, tmp_path_factory):
    design = pytest.importorskip("nanoscan.design")
    from nanoscan import paper
    from nanoscan.formats.controller_json import Controller

    dx = design.hinf_axis(paper.gxx(), axis="x")
    dy = design.hinf_axis(paper.gyy(), axis="y")
    ctrl = Controller(fs_hz=40000.0, x=dx.controller_d, y=dy.controller_d)
    d = tmp_path_factory.mktemp("rt_hinf32")
    export_c(ctrl, d, prefix="kp", single=True, stage=stage, sim_stage=True)
    return ctrl, build_rt(d, "kp", CSRC)


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
@pytest.mark.parametrize("rate_hz", [40.0, 60.0, 100.0])
def test_paper_design_in_float32_c_gives_the_same_table1_figures_within_1pct(hinf_loop32, stage, rate_hz):
    from nanoscan.scan.raster_scan import run_scan

    ctrl, rt = hinf_loop32
    py = run_scan(stage, ctrl, rate_hz=rate_hz, seed=2).metrics
    c = replay_scan(rt, stage, rate_hz=rate_hz, seed=2).metrics
    for name in ("y_line_rms_measured", "x_rms_true", "x_rms_measured"):
        a, b = getattr(py, name), getattr(c, name)
        assert abs(b - a) <= 0.01 * abs(a), f"{name}: python {a * 1e9:.4f} nm, generated C {b * 1e9:.4f} nm"
