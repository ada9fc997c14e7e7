"""The exported C controller equals the design's discrete controller to rounding.

Oracle: scipy.signal.dlsim on the controller's own (A, B, C, D) in its original
coordinates (independent of the modal realization and of the generated code).
"""
import ctypes
import json
import math
import subprocess

import numpy as np
import pytest
import scipy.signal as sps

import nanoscan.formats.controller_json as ctl
import nanoscan.stage as st
from nanoscan.export import examples, export_c, realize, run_reference, running_error_bound, stacked_ss
from nanoscan.export.harness import STRICT_FLAGS, build_harness, find_cc

pytestmark = pytest.mark.skipif(find_cc() is None, reason="no C compiler (gcc/cc) on PATH: cannot compile the generated code")

N = 100_000


def _controllers():
    base = examples.integral_notch()
    return {"per-axis": base, "mimo": examples.mimo_from(base)}


def _linear_inputs(ctrl, n=N, seed=11, peak_fraction=0.8):
    """White r, v scaled so the linear output peaks at peak_fraction of the smaller limit (2 V)."""
    A, B, C, D = stacked_ss(ctrl)
    rng = np.random.default_rng(seed)
    r = rng.standard_normal((n, 2))
    v = rng.standard_normal((n, 2))
    _, y, _ = sps.dlsim((A, B, C, D, 1.0 / ctrl.fs_hz), r - v)
    s = peak_fraction * 2.0 / np.abs(y).max()
    return r * s, v * s, y * s


@pytest.fixture(scope="module", params=["per-axis", "mimo"])
def case(request, tmp_path_factory):
    ctrl = _controllers()[request.param]
    r, v, y = _linear_inputs(ctrl)
    d = tmp_path_factory.mktemp(f"exp_{request.param}")
    return ctrl, r, v, y, d


def test_float64_step_matches_python_controller_to_1e12_relative(case):
    ctrl, r, v, y, d = case
    export_c(ctrl, d, prefix="k64", single=False)
    u, sat = build_harness(d, "k64").run(r, v, wide=True)
    assert not sat.any()
    rel = np.abs(u - y).max() / np.abs(y).max()
    assert rel <= 1e-12, f"float64 relative error {rel:.2e}"


def test_float32_step_within_1e4_of_output_range_and_within_its_bound(case):
    ctrl, r, v, y, d = case
    res = export_c(ctrl, d, prefix="k32", single=True)
    u, _ = build_harness(d, "k32").run(r, v, wide=True)
    err = np.abs(u - y)
    out_range = min(h - lo for h, lo in zip(res.u_max, res.u_min))  # 5 V for yong2009
    assert err.max() <= 1e-4 * out_range
    bound = running_error_bound(res.realization, r, v)
    assert np.all(err <= bound), f"error exceeds the running bound at {np.argmax((err > bound).any(axis=1))}"
    # the bound is informative, not vacuous: within 1e-4 of the range too
    assert bound.max() <= 1e-4 * out_range


def test_generated_code_compiles_with_strict_flags_and_without_fast_math(tmp_path):
    ctrl = examples.integral_notch()
    export_c(ctrl, tmp_path, prefix="k", single=True)
    cc = find_cc()
    ok = subprocess.run([cc, *STRICT_FLAGS, "-O2", "-c", str(tmp_path / "k.c"), "-o", str(tmp_path / "k.o")],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run([cc, *STRICT_FLAGS, "-O2", "-ffast-math", "-c", str(tmp_path / "k.c"), "-o",
                          str(tmp_path / "k2.o")], capture_output=True, text=True)
    assert bad.returncode != 0 and "fast-math" in bad.stderr


def test_output_saturates_to_converter_range_cut_to_actuator_limits(tmp_path):
    # yong2009: u_x in [(0-40)/20, (100-40)/20] = [-2, 3] V; u_y gain -20: [-3, 2] V (within +-10 V)
    ctrl = examples.integral_notch()
    res = export_c(ctrl, tmp_path, prefix="k", single=False)
    assert res.u_min == (-2.0, -3.0) and res.u_max == (3.0, 2.0)
    t = np.arange(20_000) / ctrl.fs_hz
    r = np.column_stack([np.sin(2 * np.pi * 10 * t), np.cos(2 * np.pi * 10 * t)])
    v = 0.05 * np.random.default_rng(5).standard_normal(r.shape)
    A, B, C, D = stacked_ss(ctrl)
    _, y, _ = sps.dlsim((A, B, C, D, 1.0 / ctrl.fs_hz), r - v)
    s = 8.0 / np.abs(y[10_000:]).max(axis=0).min()
    r, v = r * s, v * s                                    # the linear output would swing +-8 V
    u, sat = build_harness(tmp_path, "k").run(r, v)
    assert u[:, 0].min() == -2.0 and u[:, 0].max() == 3.0
    assert u[:, 1].min() == -3.0 and u[:, 1].max() == 2.0
    ref = run_reference(res.realization, r, v, res.u_min, res.u_max)
    assert np.array_equal(sat, ref.sat)
    assert np.abs(u - ref.u).max() <= 1e-12 * 3.0


def test_antiwindup_holds_integrator_so_output_leaves_saturation_at_once(tmp_path):
    ki = 4400.0                                         # 0.11 V per sample: no sample lands on 3 V
    ctrl = examples.integral(ki=ki)
    export_c(ctrl, tmp_path, prefix="ki", single=False)
    h = build_harness(tmp_path, "ki")
    fs = ctrl.fs_hz
    n_up, n_down = 4000, 50
    e = np.r_[np.ones(n_up), -np.ones(n_down)]          # +1 V error for 0.1 s, then -1 V
    r = np.column_stack([e, np.zeros_like(e)])
    u, sat = h.run(r, np.zeros_like(r))
    # closed form, forward-Euler integrator u[k] = ki/fs * sum_{j<k} e[j], clamped at 3 V:
    k_sat = math.ceil(3.0 / (ki / fs))                  # first sample above 3 V without a limit
    assert np.all(u[k_sat:n_up, 0] == 3.0) and sat[k_sat:n_up].all()
    # conditional integration stopped the integrator at its last unsaturated value
    # x = ki/fs * k_sat (the step at k_sat - 1 still integrated), so one step down leaves the limit
    x_hold = ki / fs * k_sat
    expect = np.maximum(x_hold - ki / fs * np.arange(1, n_down + 1), -2.0)   # down to the lower limit
    assert np.allclose(u[n_up + 1:, 0], expect[:-1], rtol=0, atol=1e-12)
    assert u[n_up + 1, 0] < 3.0
    # without anti-windup the integrator would sit at ki/fs*n_up = 400 V and stay saturated


def test_nonfinite_input_returns_error_and_keeps_state(tmp_path):
    ctrl = examples.integral(ki=1000.0)
    export_c(ctrl, tmp_path, prefix="kn", single=False)
    h = build_harness(tmp_path, "kn")
    r = np.zeros((4, 2))
    r[:, 0] = [1.0, np.nan, 1.0, 0.0]
    u, sat = h.run(r, np.zeros_like(r))
    assert sat[1] == -1 and u[1, 0] == 0.0
    step = 1000.0 / ctrl.fs_hz
    assert u[2, 0] == pytest.approx(step, abs=1e-15) and u[3, 0] == pytest.approx(2 * step, abs=1e-15)


def _shared_lib(tmp_path, prefix):
    cc = find_cc()
    so = tmp_path / f"lib{prefix}.so"
    subprocess.run([cc, *STRICT_FLAGS, "-O2", "-shared", "-fPIC", str(tmp_path / f"{prefix}.c"), "-o", str(so), "-lm"],
                   check=True, capture_output=True)
    return ctypes.CDLL(str(so))


def test_set_state_and_reset_act_on_realization_coordinates(tmp_path):
    ctrl = examples.integral_notch()
    res = export_c(ctrl, tmp_path, prefix="ks", single=False)
    lib = _shared_lib(tmp_path, "ks")
    buf = ctypes.create_string_buffer(1 << 16)           # opaque, larger than ks_t
    lib.ks_init(buf)
    n = res.n_states
    x = np.random.default_rng(2).standard_normal(n) * 1e-3
    dbl2 = ctypes.c_double * 2
    assert lib.ks_set_state(buf, (ctypes.c_double * n)(*x)) == 0
    u = dbl2()
    lib.ks_step(buf, dbl2(0.0, 0.0), dbl2(0.0, 0.0), u)
    assert np.allclose(list(u), res.realization.C @ x, rtol=1e-14, atol=0)
    # the same state in the design's coordinates gives the same output through the design's C
    A, B, C, D = stacked_ss(ctrl)
    assert np.allclose(list(u), C @ (res.realization.T @ x), rtol=1e-10, atol=0)
    xd = np.random.default_rng(3).standard_normal(n) * 1e-13     # a design-coordinate state (C has entries ~1e9)
    assert lib.ks_set_state(buf, (ctypes.c_double * n)(*res.realization.state_from_design(xd))) == 0
    lib.ks_step(buf, dbl2(0.0, 0.0), dbl2(0.0, 0.0), u)
    assert -2.0 < u[0] < 3.0 and -3.0 < u[1] < 2.0 and abs(u[0]) > 1e-6    # linear region, not trivial
    assert np.allclose(list(u), C @ xd, rtol=1e-9, atol=0)
    bad = x.copy()
    bad[3] = np.inf
    assert lib.ks_set_state(buf, (ctypes.c_double * n)(*bad)) == -1
    lib.ks_reset(buf)
    lib.ks_step(buf, dbl2(0.0, 0.0), dbl2(0.0, 0.0), u)
    assert list(u) == [0.0, 0.0]


def test_realization_is_block_diagonal_with_integrators_exact_and_slow_poles_kept_together():
    real = realize(examples.integral_notch())
    assert real.basis == "modal,modal"
    integ = [b for b in real.blocks if b.integrator]
    assert [b.axis for b in integ] == ["x", "y"]
    for b in integ:
        # the integrator (z = 1) and the 3.16 Hz lag (z = 0.9995) are 5e-4 apart: one
        # upper-triangular block, the integrator stored exactly at z = 1; both are below the
        # default 10 Hz, so both are anti-windup states
        assert b.size == 2 and b.integrator_states == (b.start, b.start + 1)
        d = sorted([real.Ad[b.start, b.start], real.Ad[b.start + 1, b.start + 1]])
        assert d[1] == 0.0 and real.Ad[b.start + 1, b.start] == 0.0
        assert d[0] == pytest.approx(np.exp(-2 * np.pi * 3.16 / 40000) - 1, rel=1e-3)
    others = [b for b in real.blocks if not b.integrator]
    assert all(b.size == 2 and real.Ad[b.start, b.start] == real.Ad[b.start + 1, b.start + 1] for b in others)
    # poles are the controller's: compare with the eigenvalues of the original A
    A, *_ = stacked_ss(examples.integral_notch())
    got = np.sort_complex(np.linalg.eigvals(real.A))
    want = np.sort_complex(np.linalg.eigvals(A))
    assert np.allclose(got, want, rtol=0, atol=1e-12)


def test_paper_hinf_design_exports_within_1e12_float64_and_1e4_float32(tmp_path):
    """The paper's H-inf design (nanoscan.design, Eq. 2-6 weights): the controller this is for."""
    design = pytest.importorskip("nanoscan.design")
    from nanoscan import paper

    dx = design.hinf_axis(paper.gxx(), axis="x")
    dy = design.hinf_axis(paper.gyy(), axis="y")
    ctrl = ctl.Controller(fs_hz=40000.0, x=dx.controller_d, y=dy.controller_d, meta={"gamma": dx.gamma})
    r, v, y = _linear_inputs(ctrl)
    export_c(ctrl, tmp_path, prefix="kp", single=False)
    u, _ = build_harness(tmp_path, "kp").run(r, v, wide=True)
    assert np.abs(u - y).max() / np.abs(y).max() <= 1e-12
    export_c(ctrl, tmp_path, prefix="kp32", single=True)
    u, _ = build_harness(tmp_path, "kp32").run(r, v, wide=True)
    assert np.abs(u - y).max() <= 1e-4 * 5.0


def test_header_carries_difference_equation_rate_and_design_record(tmp_path):
    base = examples.integral_notch()
    ctrl = ctl.Controller(fs_hz=base.fs_hz, x=base.x, y=base.y,
                          meta={"gamma": 1.234, "margins": {"gm_db": 8.1, "pm_deg": 45.0}, "bandwidth_hz": 310.0})
    export_c(ctrl, tmp_path, prefix="kh", single=True)
    h = (tmp_path / "kh.h").read_text()
    assert "gamma = 1.234" in h and "gm_db" in h and "bandwidth_hz = 310" in h
    assert "Sample rate 40000 Hz" in h and "x[k+1]   = x[k] + dx[k]" in h and "conditional integration" in h
    assert "float32 error bound" in h


def test_vectors_reproduced_by_compiled_code(tmp_path):
    ctrl = examples.integral_notch()
    res = export_c(ctrl, tmp_path, prefix="kv", single=False, vectors=5000)
    data = np.loadtxt(res.vectors_path, delimiter=",", comments="#", skiprows=4)
    assert data.shape == (5000, 8)
    r, v, u_exp, sat_exp = data[:, 1:3], data[:, 3:5], data[:, 5:7], data[:, 7]
    assert sat_exp[:4500].sum() == 0 and sat_exp[4500:].any()   # linear part, then saturation
    u, sat = build_harness(tmp_path, "kv").run(r, v)
    assert np.abs(u - u_exp).max() <= 1e-12 * np.abs(u_exp).max()
    assert np.array_equal(sat, sat_exp.astype(int))


# --------------------------------------------------------------------------- CLI


def test_cli_export_c_writes_sources(run_cli, tmp_path):
    cf = tmp_path / "c.json"
    ctl.save(examples.integral_notch(), cf)
    p = run_cli("export-c", cf, "--out", tmp_path / "gen", "--prefix", "kx", "--float32", "--vectors", 1000, check=True)
    assert (tmp_path / "gen" / "kx.h").exists() and (tmp_path / "gen" / "kx.c").exists()
    assert (tmp_path / "gen" / "kx_vectors.csv").exists()
    assert "float32" in p.stdout and "16 states" in p.stdout and "float32 error bound" in p.stdout
    build_harness(tmp_path / "gen", "kx")


def _one_line_error(proc, *needles):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_cli_rejects_continuous_time_controller(run_cli, tmp_path):
    doc = ctl.to_dict(examples.integral_notch())
    doc["x"]["dt"] = None
    cf = tmp_path / "c.json"
    cf.write_text(json.dumps(doc))
    _one_line_error(run_cli("export-c", cf, "--out", tmp_path / "o"), "continuous-time")


def test_cli_rejects_sample_rate_other_than_the_stage(run_cli, tmp_path):
    cf = tmp_path / "c.json"
    ctl.save(examples.integral_notch(fs_hz=20000.0), cf)
    _one_line_error(run_cli("export-c", cf, "--out", tmp_path / "o"), "fs_hz = 20000 Hz", "40000 Hz")


def test_cli_rejects_nonfinite_coefficient(run_cli, tmp_path):
    doc = ctl.to_dict(examples.integral_notch())
    doc["y"]["A"][0][0] = float("nan")
    cf = tmp_path / "c.json"
    cf.write_text(json.dumps(doc))                        # Python writes NaN as a bare token
    _one_line_error(run_cli("export-c", cf, "--out", tmp_path / "o"), "y.A", "finite")


@pytest.mark.parametrize("prefix", ["1abc", "my-ctrl", "int", "__x"])
def test_cli_rejects_prefix_that_is_not_a_c_identifier(run_cli, tmp_path, prefix):
    cf = tmp_path / "c.json"
    ctl.save(examples.integral_notch(), cf)
    _one_line_error(run_cli("export-c", cf, "--out", tmp_path / "o", "--prefix", prefix), "prefix", repr(prefix))
    assert not (tmp_path / "o").exists()


def test_cli_rejects_out_that_is_a_file_and_bad_numbers(run_cli, tmp_path):
    cf = tmp_path / "c.json"
    ctl.save(examples.integral(), cf)
    _one_line_error(run_cli("export-c", cf, "--out", cf), "--out must be a directory")
    _one_line_error(run_cli("export-c", cf, "--out", tmp_path / "o", "--vectors", "-5"),
                    "vectors must be an integer number of samples in [0, 1e7]; got -5")
    _one_line_error(run_cli("export-c", cf, "--out", tmp_path / "o", "--antiwindup-hz", "-1"),
                    "antiwindup_hz must be in [0, fs/2 = 20000); got -1.0")
    _one_line_error(run_cli("export-c", tmp_path / "missing.json", "--out", tmp_path / "o"), "not found")


def test_export_rejects_bad_form_and_a_stage_with_another_sample_rate(tmp_path):
    with pytest.raises(ValueError, match="form must be one of ss, sos; got 'df2'"):
        export_c(examples.integral(), tmp_path, form="df2")
    text = st.dumps(st.load("yong2009")).replace("sample_rate_hz = 40000.0", "sample_rate_hz = 20000.0")
    assert "sample_rate_hz = 20000.0" in text
    slow = st.loads(text)
    with pytest.raises(ValueError, match=r"controller fs_hz = 40000 Hz differs from the stage's sample rate 20000 Hz"):
        export_c(examples.integral(), tmp_path, stage=slow)


# --------------------------------------------------------------------------- --form sos


def test_sos_form_matches_python_controller_float64_1e12_float32_1e4_of_range(case):
    ctrl, r, v, y, d = case
    if ctrl.is_mimo:
        with pytest.raises(ValueError, match="--form sos supports per-axis"):
            export_c(ctrl, d, prefix="kq", form="sos")
        return
    for single, tol in ((False, None), (True, 1e-4 * 5.0)):
        res = export_c(ctrl, d, prefix="kq", single=single, form="sos")
        u, sat = build_harness(d, "kq").run(r, v, wide=True)
        assert not sat.any()
        if single:
            assert np.abs(u - y).max() <= tol
        else:
            assert np.abs(u - y).max() / np.abs(y).max() <= 1e-12
        assert res.form == "sos"


def test_sos_form_saturation_and_antiwindup_follow_its_reference(tmp_path):
    from nanoscan.export.sos import run_sos_reference

    ctrl = examples.notch_integral()
    res = export_c(ctrl, tmp_path, prefix="kq", single=False, form="sos", vectors=6000)
    data = np.loadtxt(res.vectors_path, delimiter=",", comments="#", skiprows=4)
    r, v = data[:, 1:3], data[:, 3:5]
    r = r.copy()
    r[3000:4500] += 5.0                                   # a long push into the upper x limit
    r[4500:] -= 5.0
    ref = run_sos_reference(res.realization, r, v, res.u_min, res.u_max)
    assert ref.sat.any()
    u, sat = build_harness(tmp_path, "kq").run(r, v)
    assert np.array_equal(sat, ref.sat)
    assert np.abs(u - ref.u).max() <= 1e-12 * 3.0
    # the integrator held while saturated: after the push reverses, x leaves the limit within 100 samples
    k_rev = 4500
    assert sat[k_rev - 1] & 1 and not np.all(sat[k_rev:k_rev + 100] & 1)


def test_sos_form_keeps_a_shifted_integrator_as_an_ordinary_pole(tmp_path):
    import control as ct

    dt = 1 / 40000.0
    k = ct.ss([[1 - 1e-7]], [[1.0]], [[0.01]], [[0.0]], dt)
    ctrl = ctl.Controller(fs_hz=40000.0, x=k, y=k)
    res = export_c(ctrl, tmp_path, prefix="kz", form="sos")
    assert all(ch.n_int == 0 for ch in res.realization.channels)     # only z = 1 exactly is an accumulator
    r = np.ones((20_000, 2)) * 1e-3
    u, _ = build_harness(tmp_path, "kz").run(r, np.zeros_like(r))
    _, y, _ = sps.dlsim((k.A, k.B, k.C, k.D, dt), r[:, :1])
    assert np.abs(u[:, 0] - y[:, 0]).max() <= 1e-12 * np.abs(y).max()


def test_cli_export_c_form_sos(run_cli, tmp_path):
    cf = tmp_path / "c.json"
    ctl.save(examples.notch_integral(), cf)
    p = run_cli("export-c", cf, "--out", tmp_path / "g", "--form", "sos", "--prefix", "kq", check=True)
    assert "form sos" in p.stdout and "max relative deviation" in p.stdout and "warning" not in p.stdout
    h = (tmp_path / "g" / "kq.h").read_text()
    assert "biquad" in h and "accumulator" in h
    build_harness(tmp_path / "g", "kq")


@pytest.mark.parametrize("single,form", [(False, "ss"), (True, "ss"), (True, "sos")])
def test_generated_check_program_passes_on_the_exported_vectors(tmp_path, single, form):
    ctrl = examples.notch_integral()
    res = export_c(ctrl, tmp_path, prefix="kk", single=single, form=form, vectors=4000)
    exe = tmp_path / "kk_check"
    subprocess.run([find_cc(), *STRICT_FLAGS, "-O2", str(tmp_path / "kk.c"), str(tmp_path / "kk_check.c"),
                    "-o", str(exe), "-lm"], check=True, capture_output=True)
    p = subprocess.run([str(exe)], stdin=open(res.vectors_path), capture_output=True, text=True)
    assert p.returncode == 0 and "PASS" in p.stdout and "0 saturation-flag mismatches" in p.stdout, p.stdout
    # and it does fail when the controller differs: perturb one coefficient of the source
    src = (tmp_path / "kk.c").read_text()
    table = "kk_sos0[" if form == "sos" else "kk_c0["       # first entry: b0 of a biquad / C of the integrator
    first = src.index("{", src.index("{", src.index(table)) + 1) + 1
    body = src[first:]
    num_end = min(i for i in (body.find(","), body.find("}")) if i >= 0)
    (tmp_path / "kk.c").write_text(src[:first] + body[:num_end] + " * 1.01" + body[num_end:])
    subprocess.run([find_cc(), "-std=c99", "-O2", str(tmp_path / "kk.c"), str(tmp_path / "kk_check.c"),
                    "-o", str(exe), "-lm"], check=True, capture_output=True)
    p = subprocess.run([str(exe)], stdin=open(res.vectors_path), capture_output=True, text=True)
    assert p.returncode == 1 and "FAIL" in p.stdout


def test_header_prints_per_axis_design_record_without_bulky_subrecords(tmp_path):
    base = examples.integral_notch()
    rec = {"method": "hinf", "gamma": 2.5839, "gain_margin_db": 9.18, "phase_margin_deg": 71.8,
           "s_bandwidth_hz": 308.3, "loops": {"design model": {"s_peak_db": 3.7}}, "riccati": {"cond": 1e3}}
    ctrl = ctl.Controller(fs_hz=base.fs_hz, x=base.x, y=base.y, meta={"x": rec, "y": dict(rec, gamma=4.78)})
    export_c(ctrl, tmp_path, prefix="kr", single=False)
    h = (tmp_path / "kr.h").read_text()
    assert "x: method = hinf, gamma = 2.5839" in h and "y: method = hinf, gamma = 4.78" in h
    assert "phase_margin_deg = 71.8" in h and "s_bandwidth_hz = 308.3" in h
    assert "loops" not in h and "riccati" not in h


def test_slow_poles_need_the_delta_form_in_float32(run_cli, tmp_path):
    """Poles at 1 and 2 Hz: one biquad stores a1 = -1.99953 (float32 ruins it), the delta form -1.6e-4."""
    ctrl = examples.slow_lags()
    cf = tmp_path / "lags.json"
    ctl.save(ctrl, cf)
    # issue 22: this example's loop on yong2009 is unstable (spectral radius 1.00026), so export-c
    # refuses it unless --allow-unstable; its watchdog cannot be derived (--no-watchdog). The
    # realization is what this test is about.
    unstable = ("--allow-unstable", "--no-watchdog")
    assert run_cli("export-c", cf, "--out", tmp_path / "g0", "--float32").returncode == 1
    p = run_cli("export-c", cf, "--out", tmp_path / "g", "--form", "sos", "--float32", *unstable, check=True)
    assert "warning: second-order sections lose accuracy" in p.stdout and "--form ss" in p.stdout
    p = run_cli("export-c", cf, "--out", tmp_path / "g2", "--float32", *unstable, check=True)
    assert "warning" not in p.stdout
    r, v, y = _linear_inputs(ctrl, n=40_000)
    u, _ = build_harness(tmp_path / "g2", "ns_ctrl").run(r, v, wide=True)
    assert np.abs(u - y).max() <= 1e-4 * 5.0               # the ss export meets the float32 requirement
    u, _ = build_harness(tmp_path / "g", "ns_ctrl").run(r, v, wide=True)
    assert np.abs(u - y).max() > 1e-4 * 5.0                # the biquads do not (that is what the warning says)


@pytest.mark.parametrize("form", ["ss", "sos"])
def test_generated_code_is_clean_under_address_and_undefined_behaviour_sanitizers(tmp_path, form):
    ctrl = examples.notch_integral()
    res = export_c(ctrl, tmp_path, prefix="ka", single=True, form=form, vectors=3000)
    probe = subprocess.run([find_cc(), "-fsanitize=address,undefined", "-x", "c", "-", "-o", str(tmp_path / "p")],
                           input="int main(void){return 0;}", capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip("the C compiler has no ASan/UBSan runtime")
    h = build_harness(tmp_path, "ka", opt="-O1",
                      extra_flags=("-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"))
    data = np.loadtxt(res.vectors_path, delimiter=",", comments="#", skiprows=4)
    r, v = data[:, 1:3], data[:, 3:5]
    r[100, 0] = np.nan                                    # the non-finite path too
    u, sat = h.run(r, v)                                  # check=True: a sanitizer report fails the run
    assert sat[100] == -1 and np.all(np.isfinite(u))
