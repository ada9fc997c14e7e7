"""The stage model and the yong2009 preset against the paper (acceptance of issue #2)."""
import math

import numpy as np
import pytest

import nanoscan.stage as st
from nanoscan import paper
from nanoscan.errors import ConfigError

F1 = {"x": np.sqrt(2.84e8) / (2 * np.pi), "y": np.sqrt(2.905e8) / (2 * np.pi)}  # poles of Eq. (2)/(3)


@pytest.fixture(scope="module")
def stage():
    return st.load("yong2009")


def _peak(stage, a, f1):
    f = np.linspace(0.97 * f1, 1.03 * f1, 20001)
    g = np.abs(stage.frf(f)[:, a, a])
    return f[np.argmax(g)], g.max()


@pytest.mark.parametrize("axis", ["x", "y"])
def test_first_resonance_at_poles_of_eq2_eq3(stage, axis):
    a = "xy".index(axis)
    fpk, _ = _peak(stage, a, F1[axis])
    assert fpk == pytest.approx(F1[axis], rel=0.01)
    assert stage.modes_of(axis)[0].freq_hz == pytest.approx(F1[axis], rel=0.01)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_further_modes_at_6_and_7_6_khz(stage, axis):
    f = [m.freq_hz for m in stage.modes_of(axis)]
    assert f[1] == pytest.approx(paper.MODES_HZ[1], rel=0.01) and f[2] == pytest.approx(paper.MODES_HZ[2], rel=0.01)


@pytest.mark.parametrize("axis,eq", [("x", paper.gxx), ("y", paper.gyy)])
def test_direct_paths_match_eq2_eq3(stage, axis, eq):
    a = "xy".index(axis)
    f = np.geomspace(10, 4000, 4000)
    f = f[np.abs(f / F1[axis] - 1) > 0.03]
    ratio = stage.frf(f)[:, a, a] / eq()(2j * np.pi * f)
    assert np.max(np.abs(20 * np.log10(np.abs(ratio)))) < 1.5
    assert np.max(np.abs(np.degrees(np.angle(ratio)))) < 10.0
    # within +-3 % of the resonance: peak frequency within 1 %, peak within 3 dB
    fpk, gpk = _peak(stage, a, F1[axis])
    fe = np.linspace(0.97 * F1[axis], 1.03 * F1[axis], 20001)
    ge = np.abs(eq()(2j * np.pi * fe))
    assert fpk == pytest.approx(fe[np.argmax(ge)], rel=0.01)
    assert abs(20 * np.log10(gpk / ge.max())) < 3.0


def test_cross_coupling_35_db_below_direct_at_low_frequency(stage):
    f = np.geomspace(10, 500, 500)
    G = stage.frf(f)
    assert np.max(20 * np.log10(np.abs(G[:, 1, 0] / G[:, 0, 0]))) < -35
    assert np.max(20 * np.log10(np.abs(G[:, 0, 1] / G[:, 1, 1]))) < -35


@pytest.mark.parametrize("b,a", [(0, 1), (1, 0)])
def test_cross_coupling_peaks_at_all_three_modes(stage, b, a):
    """Sec. 4: the cross-coupling FRFs peak at the three resonances, 2.7, 6 and 7.6 kHz.

    The first X and Y modes (2682 / 2713 Hz) overlap within their half-power bandwidths, so the
    cross path shows their shared peak between them, at the paper's 2.7 kHz.
    """
    assert len(stage.modes_of("xy"[b])) == 3
    for f0 in paper.MODES_HZ:
        f = np.linspace(0.9 * f0, 1.1 * f0, 4001)
        g = np.abs(stage.frf(f)[:, a, b])
        k = np.argmax(g)
        assert abs(f[k] / f0 - 1) < 0.01, f"no cross-coupling peak near {f0} Hz (largest at {f[k]:.0f} Hz)"
        # a real peak: well above the response 10 % either side
        assert g[k] > 2 * g[0] and g[k] > 2 * g[-1]


def test_first_modes_have_rank_one_gain_matrices(stage):
    """A physical mode shape phi and actuator participation b give gain = phi b^T (rank one)."""
    for m in stage.modes:
        g = np.array(m.gain)
        s = np.linalg.svd(g, compute_uv=False)
        assert s[1] <= 2e-3 * s[0], (m.name, s)


def test_cross_coupling_cancels_between_the_first_modes(stage):
    """The rotated near-degenerate pair: strong at resonance, weak on the mass line (1 kHz)."""
    G = stage.frf([1000.0, 2700.0])
    rel_1k = abs(G[0, 1, 0] / G[0, 0, 0])
    rel_res = abs(G[1, 1, 0] / G[1, 0, 0])
    assert 20 * np.log10(rel_1k) < -50 and 20 * np.log10(rel_res) > -25


def test_y_gain_negative_x_positive(stage):
    dc = stage.dc_gain()
    assert dc[0, 0] > 0 and dc[1, 1] < 0


def test_linear_model_matches_exact_frf(stage):
    sys = stage.linear(pade_order=8)
    assert sys.input_labels == ["u_x", "u_y"] and sys.output_labels == ["v_x", "v_y"]
    f = np.geomspace(10, 8000, 200)
    Gss = np.moveaxis(sys(2j * np.pi * f), -1, 0)
    assert np.max(np.abs(Gss - stage.frf(f)) / np.abs(stage.frf(f)).max()) < 1e-5
    assert np.all(np.real(sys.poles()) < 0)
    # balanced: A's entries stay on the scale of its fastest pole, and the resolvent is well conditioned
    assert np.abs(sys.A).max() < 10 * np.max(np.abs(sys.poles()))
    assert np.linalg.cond(2j * np.pi * 100 * np.eye(sys.nstates) - sys.A) < 1e6


def test_modal_form_reproduces_frf(stage):
    """The simulator's modal data, assembled independently here, gives the same FRF."""
    mf = stage.modal()
    f = np.geomspace(10, 9000, 300)
    s = 2j * np.pi * f
    G = np.zeros((f.size, 2, 2), complex)
    for b in range(2):
        amp = mf.amp_omega[b] / (s + mf.amp_omega[b])
        for a in range(2):
            m = np.full(f.size, mf.D[a, b], complex)
            for i in np.flatnonzero(mf.input_index == b):
                w, z = mf.omega[i], mf.zeta[i]
                m += mf.gain[i, a] * w**2 / (s**2 + 2 * z * w * s + w**2)
            A, B, C, D = mf.sensor_ss[a]
            S = np.array([(C @ np.linalg.solve(si * np.eye(A.shape[0]) - A, B) + D)[0, 0] for si in s])
            G[:, a, b] = amp * m * S * np.exp(-s * mf.delay_s[a])
    assert np.allclose(G, stage.frf(f), rtol=1e-10, atol=1e-12)


def test_toml_round_trip(stage, tmp_path):
    p = tmp_path / "s.toml"
    st.save(stage, p)
    again = st.load(p)
    assert again == stage
    assert np.allclose(again.frf([100.0, 2700.0]), stage.frf([100.0, 2700.0]), rtol=0, atol=0)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_drive_settings_are_the_papers(stage, axis):
    """Sec. 3/4: amplifier gains 20 / -20, actuators 0..100 V biased at 40 V, 25 um travel, 2.5 um/V."""
    a = stage.axes[axis]
    assert a.amplifier.gain == paper.AMPLIFIER_GAIN[axis]
    assert (a.amplifier.v_min, a.amplifier.v_max) == paper.ACTUATOR_RANGE_V
    assert a.amplifier.bias_v == paper.ACTUATOR_BIAS_V
    assert a.travel_m == paper.TRAVEL_M and a.sensor.gain_m_per_v == paper.SENSOR_GAIN_M_PER_V
    assert stage.fs_hz == paper.SAMPLE_RATE_HZ


@pytest.mark.parametrize("axis", ["x", "y"])
def test_u_limits_drive_the_actuator_exactly_to_its_limits(stage, axis):
    """Independent of the formula: the actuator voltage bias + gain * u over a fine u grid stays
    within [v_min, v_max] exactly on [u_lo, u_hi] and leaves it just outside."""
    amp = stage.axes[axis].amplifier
    lo, hi = amp.u_limits()
    u = np.linspace(-10, 10, 200001)
    v = amp.bias_v + amp.gain * u
    inside = u[(v >= amp.v_min - 1e-9) & (v <= amp.v_max + 1e-9)]
    assert inside.min() == pytest.approx(lo, abs=2e-4) and inside.max() == pytest.approx(hi, abs=2e-4)
    # with the paper's numbers: 40 V +- 20 u within 0..100 V
    g, b, (vmin, vmax) = paper.AMPLIFIER_GAIN[axis], paper.ACTUATOR_BIAS_V, paper.ACTUATOR_RANGE_V
    assert sorted([(vmin - b) / g, (vmax - b) / g]) == pytest.approx([lo, hi], rel=1e-12)


def _preset_text():
    return st.dumps(st.load("yong2009"))


@pytest.mark.parametrize("old,new,match", [
    ("bits = 16", "bits = 40", r"converters\.bits: must be in \[4, 32\]; got 40"),
    ("sample_rate_hz = 40000.0", "sample_rate_hz = -1.0", r"converters\.sample_rate_hz: must be in .*got -1\.0"),
    ('drive = "charge"', 'drive = "current"', r"axes\.x\.amplifier\.drive: must be one of 'charge', 'voltage'; got 'current'"),
    ("loop_width = 0.015", "loop_width = 0.9", r"axes\.x\.hysteresis\.loop_width: must be in \[0, 0\.5\]; got 0\.9"),
    ("travel_m = 2.5e-05", "travel_m = 2.5e-05\ncolour = 1", r"axes\.x\.colour: unknown key"),
    ("damping = 0.0101", "damping = 1.5", r"modes\[0\]\.damping: must be in \(0, 1\); got 1\.5"),
    ("xx = -0.1831", "", r"feedthrough\.xx: missing field"),
    ("v_max = 100.0", "v_max = -5.0", r"axes\.x\.amplifier\.v_max: must exceed v_min"),
    ("gain_xx = 2.2301", 'gain_xx = "big"', r"modes\[0\]\.gain_xx: must be a number .*got 'big'"),
])
def test_loader_rejects_bad_fields_naming_the_key(old, new, match):
    text = _preset_text()
    assert old in text, old
    with pytest.raises(ConfigError, match=match):
        st.loads(text.replace(old, new, 1))


def test_loader_rejects_unknown_top_level_key_and_bad_toml():
    with pytest.raises(ConfigError, match="extra: unknown key"):
        st.loads(_preset_text() + "\nextra = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        st.loads("format = ")


def test_load_unknown_name_says_what_exists():
    with pytest.raises(FileNotFoundError, match="yong2009"):
        st.load("no-such-stage")


def test_every_preset_number_has_a_source_comment():
    from importlib import resources
    text = (resources.files("nanoscan.stage") / "presets" / "yong2009.toml").read_text()
    for i, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if "=" in s and not s.startswith("#") and not s.startswith("["):
            key, val = s.split("=", 1)
            literal = val.split("#")[0].strip()
            if not literal.startswith('"') and any(ch.isdigit() for ch in literal):
                assert "#" in val, f"line {i} has a number without its source: {line!r}"


def test_pade_realization_is_scipys_even_with_slycot_importable():
    # python-control's tf2ss switches to SLICOT TD04AD when slycot imports (another realization);
    # the stage's delay block must not depend on that (issue 15 item 11)
    pytest.importorskip("slycot")
    import control as ct
    import scipy.signal as sg

    from nanoscan.stage.model import pade_ss

    num, den = ct.pade(1.0, 6)
    A, B, C, D = sg.tf2ss(num, den)
    P = pade_ss(50e-6, 6)
    np.testing.assert_array_equal(np.asarray(P.A), A / 50e-6)
    np.testing.assert_array_equal(np.asarray(P.C), C)


@pytest.mark.parametrize("seed", range(12))
def test_oscillator_blocks_sum_to_the_closed_form_mechanics(seed):
    # oracle: sum_m g_ab(m) w_m^2 / (s^2 + 2 z_m w_m s + w_m^2) + D_ab straight from stage.modes
    # (module docstring), against the blocks' resolvents; random family stages and yong2009
    from nanoscan.stage.family import random_stage

    stage = st.load("yong2009") if seed == 0 else random_stage(seed)
    mf = stage.modal()
    A, b, C = mf.oscillator_blocks()
    n = mf.omega.size
    assert A.shape == (n, 2, 2) and b.shape == (n, 2) and C.shape == (2, 2 * n)
    assert np.all(C[:, 1::2] == 0) and np.all(A[:, 0, 0] == 0)
    assert np.all(np.count_nonzero(b, axis=1) == 1)
    f_modes = np.array([m.freq_hz for m in stage.modes])
    s = 2j * np.pi * np.concatenate([[0.0, 37.0], f_modes, f_modes * 1.01, [3 * f_modes.max()]])
    for sk in s:
        G = np.array(stage.feedthrough, dtype=complex)
        for m in stage.modes:
            w = 2 * np.pi * m.freq_hz
            G += np.array(m.gain) * w**2 / (sk**2 + 2 * m.damping * w * sk + w**2)
        H = np.array(mf.D, dtype=complex)
        for i in range(n):
            Bi = np.zeros((2, 2))
            Bi[1] = b[i]
            H += C[:, 2 * i:2 * i + 2] @ np.linalg.solve(sk * np.eye(2) - A[i], Bi)
        np.testing.assert_allclose(H, G, rtol=1e-11, atol=1e-11 * np.max(np.abs(G)))
