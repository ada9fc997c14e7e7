"""The exported watchdog in the reference RT loop (csrc/rt) with the simulated plant, and the loop's log.

The paper design (``design_stage(yong2009, weights="paper")``) is exported in float32 with the
watchdog (thresholds derived on the design stage yong2009) and run by ``ns_rt_loop --replay``
against a drifted plant (``export.rt.build_rt_on_plant``): f1 x1.08 (past the controller's f1
boundary x1.072) and the X input gain x3.0 (``nanoscan.robust.boundary(stage, ctrl, "gain_x_scale")``
gives 2.775 as the edge; x1.3 is stable). Oracles: the stability guard's spectral radius for
which plants diverge; the watchdog's stated rule (3 consecutive samples of |e| past the envelope,
or a leaky count of 100 saturated samples) recomputed in Python from the logged r and v; the
drift monitor's own ``drift.dither`` for the C dither; the true f1 of the plant for ``check``.
"""
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from nanoscan.export.harness import find_cc
from nanoscan.export.rt import build_rt_on_plant
from nanoscan.robust import drift
from nanoscan.robust.vary import vary_stage
from nanoscan.scan.raster_scan import lead_in, make_raster
from nanoscan.sim.core import EFFECTS
from nanoscan.sim.guard import check_loop

pytestmark = pytest.mark.skipif(find_cc() is None, reason="no C compiler (gcc/cc) on PATH: cannot build csrc/rt")

CSRC = Path(__file__).resolve().parents[1] / "csrc"
ALL = (1 << len(EFFECTS)) - 1                  # every effect, noise included
PLANTS = {"f1x1.08": {"f1_scale": 1.08}, "gainx3.0": {"gain_x_scale": 3.0}}
RAMP_BOUND = 400                               # 10 ms at 40 kHz: the bound on the ramp to zero


@pytest.fixture(scope="module")
def ctrl(paper_design):
    return paper_design.controller


def _loop(ctrl, stage, tmp_path_factory, name, **vary):
    d = tmp_path_factory.mktemp(f"wd_{name}")
    plant = vary_stage(stage, **vary) if vary else stage
    return plant, build_rt_on_plant(ctrl, stage, plant, d, "kw", CSRC, single=True)


@pytest.fixture(scope="module")
def nominal(ctrl, yong2009, tmp_path_factory):
    return _loop(ctrl, yong2009, tmp_path_factory, "nominal")


@pytest.fixture(scope="module", params=sorted(PLANTS))
def drifted(request, ctrl, yong2009, tmp_path_factory):
    return (request.param,) + _loop(ctrl, yong2009, tmp_path_factory, request.param, **PLANTS[request.param])


def _reference_v(stage, lines=16):
    """The raster ``run_scan`` scans (lead-in from rest, then the raster), in sensor volts."""
    r = make_raster(range_m=10e-6, lines=lines, rate_hz=100.0, fs_hz=stage.fs_hz)
    ref = np.vstack([lead_in(r.reference[0], stage.fs_hz, 0.05), r.reference])
    return ref / np.array([stage.sensor_gain(a) for a in "xy"])


def _header_consts(loop):
    h = (loop.exe.parent / "kw.h").read_text()
    val = lambda name: float(re.search(rf"#define KW_{name} ([-+0-9.eE]+)f?", h).group(1))  # noqa: E731
    return {"e_max": np.array([val("WD_E_MAX_X"), val("WD_E_MAX_Y")]), "env": int(val("WD_ENV_TRIP")),
            "sat": int(val("WD_SAT_TRIP")), "ramp": int(val("WD_RAMP_SAMPLES"))}


def _expected_trip(ref, rep, k_):
    """The sample the stated rule trips at, from the logged r, v (float32 as in the code) and u."""
    e = np.abs(ref.astype(np.float32) - rep.measured_v.astype(np.float32))
    lim = np.abs(rep.control).max()            # the limits are reached (the output saturates) on these plants
    env, cnt = np.zeros(2, int), np.zeros(2, int)
    for k in range(ref.shape[0]):
        sat = np.abs(rep.control[k]) >= lim * (1 - 1e-7)
        cnt = np.where(sat, cnt + 1, np.maximum(cnt - 1, 0))
        env = np.where(e[k] > k_["e_max"].astype(np.float32), env + 1, 0)
        if np.any(cnt >= k_["sat"]) or np.any(env >= k_["env"]):
            return k
    return None


def test_drifted_plants_are_unstable_by_the_guard(drifted, ctrl):
    name, plant, _ = drifted
    chk = check_loop(plant, ctrl)
    assert not chk.stable and chk.spectral_radius >= 1.0, (name, chk.spectral_radius)


def test_watchdog_trips_within_the_stated_samples_and_ramps_to_zero(drifted):
    name, plant, loop = drifted
    k_ = _header_consts(loop)
    assert (k_["env"], k_["sat"], k_["ramp"]) == (3, 100, 200)
    ref = _reference_v(plant)
    rep = loop.replay(ref, seed=1, flags=ALL)
    trip = rep.trip()
    assert trip is not None, f"{name}: no trip"
    assert trip == _expected_trip(ref, rep, k_), name
    u = rep.control
    lo, hi = -3.0 - 1e-6, 3.0 + 1e-6                 # the stage's output limits (yong2009: +-3 V amplifier input)
    assert np.all((u >= lo) & (u <= hi))
    mag = np.abs(u[trip:])
    assert np.all(np.diff(mag, axis=0) <= 0.0), f"{name}: the drive grows after the trip"
    zero = np.flatnonzero(np.all(mag == 0.0, axis=1))
    assert zero.size and zero[0] <= k_["ramp"] <= RAMP_BOUND and np.all(mag[zero[0]:] == 0.0)
    assert np.all(rep.fault[trip:] != 0) and np.all(rep.fault[:trip] == 0)          # latched


def test_fault_stays_latched_until_the_explicit_clear(drifted):
    name, plant, loop = drifted
    ref = _reference_v(plant)
    trip = loop.replay(ref, seed=1, flags=ALL).trip()
    clear = trip + 1000
    rep = loop.replay(ref, seed=1, flags=ALL, clear_at=clear)
    assert np.all(rep.fault[trip:clear] != 0), name
    assert rep.fault[clear] == 0 and rep.control[clear - 1].tolist() == [0.0, 0.0]
    # the clear restarts the counters: with the stage at rest and the reference away from it |e| is past
    # the envelope, so the still-unstable loop trips again, no earlier than ENV_TRIP samples after the clear
    again = clear + int(np.argmax(rep.fault[clear:] != 0))
    assert again >= clear + _header_consts(loop)["env"] - 1


def test_generated_step_has_no_libm_call_and_no_allocation(nominal, tmp_path):
    _, loop = nominal
    src = (loop.exe.parent / "kw.c").read_text()
    calls = set(re.findall(r"\b([A-Za-z_]\w*)\s*\(", re.sub(r"/\*.*?\*/", "", src, flags=re.S)))
    banned = {"malloc", "calloc", "realloc", "free", "alloca", "sqrt", "sqrtf", "fabs", "fabsf", "exp", "expf", "log",
              "sin", "sinf", "cos", "cosf", "pow", "powf", "floor", "ceil", "fmod", "round", "lround", "isnan"}
    assert not calls & banned, calls & banned
    cc = find_cc()
    obj = tmp_path / "kw.o"
    subprocess.run([cc, "-std=c99", "-O2", "-c", str(loop.exe.parent / "kw.c"), "-I", str(loop.exe.parent),
                    "-o", str(obj)], check=True)
    nm = shutil.which("nm")
    if nm:                                           # the object's undefined symbols: none at all
        und = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True, check=True).stdout.split()
        assert [s for s in und if s not in ("U",)] == [], und


def test_rt_dither_equals_the_drift_monitors_dither(nominal, yong2009):
    plant, loop = nominal
    ref = _reference_v(plant, lines=8)
    rep = loop.replay(ref, seed=1, flags=ALL, dither_mv=20.0)
    assert rep.trip() is None
    d = drift.dither(ref.shape[0], yong2009.fs_hz, yong2009.modes_of("x")[0].freq_hz)
    assert np.abs(rep.dither - d).max() <= 1e-12 and np.abs(d).max() > 0.02
    half = loop.replay(ref, seed=1, flags=ALL, dither_mv=10.0)
    assert np.abs(half.dither - d / 2).max() <= 1e-12


def test_rt_loop_refuses_a_dither_its_watchdog_was_not_derived_for(nominal):
    _, loop = nominal
    p = subprocess.run([str(loop.exe), "--seconds", "0.01", "--no-rt", "--dither-mv", "50"], capture_output=True,
                       text=True)
    assert p.returncode == 2 and "--dither-mv must be in [0, 20] mV rms with this watchdog" in p.stderr


def test_timed_run_writes_the_csv_log(nominal, tmp_path):
    _, loop = nominal
    log = tmp_path / "log.csv"
    loop.run(0.05, extra=("--no-rt", "--csv", str(log), "--dither-mv", "20"))
    head = log.read_text().splitlines()[0]
    assert head == "t,r_x,r_y,v_x,v_y,u_x,u_y,fault"
    data = np.loadtxt(log, delimiter=",", skiprows=1)
    assert data.shape == (2000, 8) and np.allclose(data[:, 0], np.arange(2000) / 40000.0, rtol=0, atol=1e-12)
    assert np.all(data[:, 7] == 0)


@pytest.mark.slow   # the drift fit: several seconds on 2 shared cores
def test_check_reads_the_csv_the_rt_loop_wrote(ctrl, yong2009, tmp_path_factory, tmp_path):
    from nanoscan.formats import controller_json as ctl
    from _cli import run_nanoscan
    import json

    plant, loop = _loop(ctrl, yong2009, tmp_path_factory, "f1x1.05", f1_scale=1.05)
    log, cf = tmp_path / "log.csv", tmp_path / "c.json"
    ctl.save(ctrl, cf)
    rep = loop.replay(_reference_v(plant, lines=64), seed=1, flags=ALL, dither_mv=20.0, csv=log)
    assert rep.trip() is None
    p = run_nanoscan("check", log, "--controller", cf, "--json")
    assert p.returncode in (0, 1), p.stderr          # 1: the margin to the x1.072 boundary is near 2 %
    out = json.loads(p.stdout)
    for a in "xy":
        true = yong2009.modes_of(a)[0].freq_hz * 1.05
        assert abs(out["axes"][a]["f1_hz"] / true - 1.0) < 0.01, (a, out["axes"][a]["f1_hz"], true)


def _periodic_reference(stage, lines=64):
    """Lead-in, raster, the raster backwards, lead-in backwards: continuous when repeated."""
    r = make_raster(range_m=10e-6, lines=lines, rate_hz=100.0, fs_hz=stage.fs_hz)
    pre = lead_in(r.reference[0], stage.fs_hz, 0.05)
    ref = np.vstack([pre, r.reference, r.reference[::-1], pre[::-1]])
    return ref / np.array([stage.sensor_gain(a) for a in "xy"])


@pytest.mark.slow   # 1e7 samples (250 s of loop time): the replay itself measured about 5 s here (build 10 s)
def test_nominal_plant_never_trips_in_1e7_samples_with_every_effect_and_noise(nominal):
    plant, loop = nominal
    ref = _periodic_reference(plant)
    repeat = int(np.ceil(1e7 / ref.shape[0]))
    s = loop.replay(ref, seed=7, flags=ALL, repeat=repeat, trajectories=False)
    assert s.samples == repeat * ref.shape[0] >= 10_000_000
    assert s.fault == 0 and s.trip == -1


@pytest.fixture(scope="module")
def held(ctrl, yong2009, tmp_path_factory):
    """The ``--safe-state hold`` export on the f1 x1.08 plant (unstable with the design controller)."""
    d = tmp_path_factory.mktemp("wd_hold")
    plant = vary_stage(yong2009, f1_scale=1.08)
    return plant, build_rt_on_plant(ctrl, yong2009, plant, d, "kh", CSRC, single=True, safe_state="hold")


@pytest.mark.slow   # a second RT build (about 20 s); in make test-all
def test_hold_safe_state_switches_bumplessly_to_the_integral_loop_and_holds_the_drifted_stage(held):
    plant, loop = held
    h = (loop.exe.parent / "kh.h").read_text()
    kit = np.array([float(re.search(rf"#define KH_WD_HOLD_KIT_{a} ([-+0-9.eE]+)f", h).group(1)) for a in "XY"],
                   dtype=np.float32)
    sigma = np.array([float(x) for x in re.search(r"6 x ([0-9.]+) = [0-9.]+ V, y 2 x [0-9.]+ \+ 6 x ([0-9.]+)", h).groups()])
    ref = _reference_v(plant)
    hold_s = 0.2                                   # then the reference stays where the raster ended
    ref = np.vstack([ref, np.repeat(ref[-1:], int(hold_s * plant.fs_hz), axis=0)])
    rep = loop.replay(ref, seed=1, flags=ALL)
    trip = rep.trip()
    assert trip is not None and trip < ref.shape[0] - int(hold_s * plant.fs_hz)
    assert np.all(rep.fault[trip:] != 0)
    u, v = rep.control, rep.measured_v
    # after the trip each output is the stated law, recomputed in float32 from the logged r and v:
    # u[k] = clamp(u[k-1] + k_i T (r[k] - v[k])), starting from the controller's output at the trip
    r32, v32, u32 = ref.astype(np.float32), v.astype(np.float32), u.astype(np.float32)
    law = np.clip(u32[trip:-1] + kit * (r32[trip + 1:] - v32[trip + 1:]), -3.0, 3.0)
    assert np.max(np.abs(law - u32[trip + 1:])) <= 1e-6
    # bumpless: the first held output moves by no more than one integral step from the controller's last
    assert np.all(np.abs(u[trip + 1] - u[trip]) <= np.abs(kit) * np.abs(r32[trip + 1] - v32[trip + 1]) + 1e-6)
    # the holding loop (40 Hz crossover, time constant 4 ms) keeps the drifted stage: never at the
    # +-3 V limits, and 50 ms before the end (12 time constants into the constant reference) only the
    # sensor noise is left in the error (sigma from the noise analysis, in the header's derivation)
    assert np.all(np.abs(u[trip:]) < 3.0 - 1e-6)
    tail = ref[-int(0.05 * plant.fs_hz):] - v[-int(0.05 * plant.fs_hz):]
    assert np.all(np.sqrt(np.mean(tail ** 2, axis=0)) <= 1.5 * sigma)
