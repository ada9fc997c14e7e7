"""Stage.from_model: a simulatable stage from an identified model plus settings (issue 11 item 3).

The oracle is the stage the model was identified from: its exact FRF (``Stage.frf``, closed form
with the exact delay) and its linear simulation, on yong2009 and on random variants of it.
"""
import dataclasses
import math
import warnings

import numpy as np
import pytest

import nanoscan.stage as st
from nanoscan.errors import ConfigError
from nanoscan.formats import lti_json
from nanoscan.formats.frf_csv import FRF

LINEAR = {e: False for e in ("hysteresis", "creep", "drift", "noise", "quantization", "saturation")}
F = np.geomspace(10, 1e4, 3000)


@pytest.fixture(scope="module")
def yong():
    return st.load("yong2009")


@pytest.fixture(scope="module")
def model_path(yong, tmp_path_factory):
    """yong2009's exact FRF identified as ``nanoscan identify`` does, saved as model.json."""
    from nanoscan.ident import identify

    f = np.geomspace(10, 1e4, 2000)
    res = identify(FRF(freq_hz=f, G=yong.frf(f)))
    p = tmp_path_factory.mktemp("model") / "model.json"
    lti_json.save(res.model, p, meta={"kind": "identified stage model", "fmin_hz": res.fmin_hz,
                                      "fmax_hz": res.fmax_hz})
    return p


@pytest.fixture(scope="module")
def rebuilt(model_path):
    settings = {"amplifier": {"gain": 20.0}, "axes": {"y": {"amplifier": {"gain": -20.0}}}}
    return st.Stage.from_model(model_path, settings)


def _rel_err(Ga, Gb):
    return {ab: float(np.max(np.abs(Ga[:, a, b] - Gb[:, a, b])) / np.max(np.abs(Gb[:, a, b])))
            for ab, (a, b) in (("xx", (0, 0)), ("xy", (0, 1)), ("yx", (1, 0)), ("yy", (1, 1)))}


def test_rebuilt_stage_frf_matches_yong2009(rebuilt, yong):
    err = _rel_err(rebuilt.frf(F), yong.frf(F))
    # measured: xx 0.024, xy 0.019, yx 0.019, yy 0.012 of each channel's peak over 10 Hz-10 kHz
    assert max(err.values()) < 0.03, err
    # the modes are yong2009's (x2/y2 and x3/y3 share a frequency: one mode each), to 1e-6
    for m in yong.modes:
        assert min(abs(r.freq_hz / m.freq_hz - 1) for r in rebuilt.modes) < 1e-6
    assert len(rebuilt.modes) == len({m.freq_hz for m in yong.modes}) == 4
    for m in rebuilt.modes:
        ref = min(yong.modes, key=lambda r: abs(r.freq_hz - m.freq_hz))
        assert m.damping == pytest.approx(ref.damping, rel=1e-6)


def test_rebuilt_stage_scans_like_yong2009_in_linear_simulation(rebuilt, yong):
    from nanoscan.sim import simulate

    fs = yong.fs_hz
    k = np.arange(int(0.05 * fs))
    x = 10e-6 * (1 - 2 * np.abs((k / fs * 100.0) % 1.0 - 0.5))     # 100 Hz triangle over 10 um
    y = 1e-6 * np.floor(k / fs * 200.0)                              # a line every half period
    ref = np.column_stack([x, y])
    r_true = simulate(yong, ref, effects=LINEAR)
    r_model = simulate(rebuilt, ref, effects=LINEAR)
    skip = k.size // 5
    d = r_true.measured[skip:] - r_model.measured[skip:]
    scale = np.sqrt(np.mean((r_true.measured[skip:] - r_true.measured[skip:].mean(0)) ** 2, axis=0))
    # measured: 6.8 nm (x) and 12.3 nm (y) RMS on ~2.9 um RMS readings
    assert np.all(np.sqrt(np.mean(d**2, axis=0)) < 0.01 * scale)
    # the open-loop Y line error (cross-coupling + steps) agrees within 5 %: 479 vs 467 nm measured
    e_true = np.sqrt(np.mean((r_true.measured[skip:, 1] - y[skip:]) ** 2))
    e_model = np.sqrt(np.mean((r_model.measured[skip:, 1] - y[skip:]) ** 2))
    assert e_model == pytest.approx(e_true, rel=0.05)


def _variant(base, rng):
    """A random yong2009 variant: modes scaled 0.4-1.6x, damping 0.3-3x, delay 0-3 samples,
    sensor low-pass 6-30 kHz per axis, amplifier ideal or 10-50 kHz."""
    scale = rng.uniform(0.4, 1.6)
    modes = tuple(dataclasses.replace(m, freq_hz=m.freq_hz * scale * rng.uniform(0.97, 1.03),
                                      damping=m.damping * rng.uniform(0.3, 3)) for m in base.modes)
    delay = float(rng.integers(0, 4)) / base.fs_hz
    axes = {}
    for ax in "xy":
        a = base.axes[ax]
        amp_hz = float(np.inf if rng.uniform() < 0.5 else rng.uniform(1e4, 5e4))
        axes[ax] = dataclasses.replace(
            a, sensor=dataclasses.replace(a.sensor, delay_s=delay, lowpass_hz=float(rng.uniform(6e3, 30e3))),
            amplifier=dataclasses.replace(a.amplifier, lowpass_hz=amp_hz))
    return dataclasses.replace(base, name="variant", modes=modes, axes=axes)


@pytest.mark.parametrize("seed", [0, 1] + [pytest.param(s, marks=pytest.mark.slow) for s in range(2, 6)])
def test_random_stages_through_their_linear_models(yong, seed):
    """A stage's own high-order model (Pade delay) comes back as a stage with the same FRF."""
    true = _variant(yong, np.random.default_rng(100 + seed))
    doc = lti_json.to_dict(true.linear(pade_order=8), meta={"fmin_hz": 10.0, "fmax_hz": 1e4})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = st.Stage.from_model(doc)
    err = _rel_err(got.frf(F), true.frf(F))
    # measured over seeds 100..105: worst channel 0.010-0.051 of its peak
    assert max(err.values()) < 0.06, err
    assert len(got.modes) == len(true.modes)


def test_provenance_lists_every_value_and_its_source(rebuilt):
    prov = rebuilt.provenance
    assert prov["axes.x.amplifier.gain"]["source"].startswith("settings")
    assert prov["axes.y.amplifier.gain"] == {"value": -20.0, "source": "settings (settings: axes.y.amplifier.gain)"}
    assert prov["converters.sample_rate_hz"]["source"].startswith("default: 40 kHz")
    assert prov["axes.x.sensor.delay_s"]["source"].startswith("fit:")
    assert prov["axes.x.amplifier.lowpass_hz"]["source"].startswith("fit:")
    assert prov["axes.x.sensor.delay_s"]["value"] == rebuilt.axes["x"].sensor.delay_s
    # every key of the stage format (but modes/feed-through, which the fit gives) is listed
    from nanoscan.stage.loader import SCHEMA
    for ax in "xy":
        for sub in ("amplifier", "sensor", "hysteresis", "creep", "drift"):
            for key in SCHEMA[sub]:
                entry = prov[f"axes.{ax}.{sub}.{key}"]
                assert entry["source"] and entry["value"] == getattr(getattr(rebuilt.axes[ax], sub), key)
        assert prov[f"axes.{ax}.travel_m"]["value"] == rebuilt.axes[ax].travel_m
    for key in SCHEMA["converters"]:
        assert prov[f"converters.{key}"]["value"] == getattr(rebuilt.converters, key)
    assert set(prov["fit"]["rel_error"]) == {"xx", "xy", "yx", "yy"}
    with pytest.raises(TypeError):
        prov["fit"]["delay_s"] = 0


def test_default_travel_is_what_the_actuator_reaches(rebuilt):
    for a, ax in enumerate("xy"):
        lo, hi = rebuilt.axes[ax].amplifier.u_limits()
        reach = rebuilt.sensor_gain(ax) * abs(rebuilt.dc_gain()[a, a]) * (hi - lo)
        assert rebuilt.axes[ax].travel_m == pytest.approx(reach, rel=1e-12)


@pytest.mark.filterwarnings("ignore:.*reproduces the model")  # a fixed 50 us delay on y fits it less well
def test_settings_file_is_read(model_path, tmp_path):
    p = tmp_path / "settings.toml"
    p.write_bytes(b"\xef\xbb\xbf" + b'name = "lab-stage"\n[converters]\nsample_rate_hz = 50000.0\n'
                  b"[sensor]\ngain_m_per_v = 2e-6\nnoise_m_per_rthz = 1e-11\n[axes.y.sensor]\ndelay_s = 5e-5\n")
    s = st.Stage.from_model(model_path, p)
    assert s.name == "lab-stage" and s.fs_hz == 50000.0 and s.sensor_gain("x") == 2e-6
    assert s.axes["y"].sensor.delay_s == 5e-5 and s.axes["y"].sensor.noise_m_per_rthz == 1e-11
    assert s.provenance["axes.y.sensor.delay_s"]["source"] == f"settings ({p}: axes.y.sensor.delay_s)"


def _unstable(model_path):
    doc = lti_json.to_dict(lti_json.load(model_path))
    A = np.array(doc["A"])
    doc["A"] = (A + 1e5 * np.eye(A.shape[0])).tolist()
    return doc


@pytest.mark.parametrize("settings,match", [
    ({"sensor": {"gain_m_per_v": 0.0}}, r"^settings: sensor\.gain_m_per_v: must be in \(0, 0\.01\]; got 0\.0$"),
    ({"axes": {"y": {"travel_m": 5e-3}}}, r"axes\.y\.travel_m: the actuator cannot reach 0\.005 m"),
    ({"amplifier": {"gain": 0.0}}, r"axes\.x\.amplifier\.gain: must be nonzero"),
    ({"sensor": {"colour": 1}}, r"sensor\.colour: unknown key"),
    ({"axes": {"z": {}}}, r"axes\.z: unknown axis"),
    ({"converters": {"sample_rate_hz": "40k"}}, r"converters\.sample_rate_hz: must be a number"),
    ({"sensor": {"lowpass_order": 4}}, r"lowpass_order: a stage from a model has a low-pass of order 2 or none"),
    ({"converters": {"sample_rate_hz": 1000.0}}, r"modes\[\d\]\.freq_hz: must be below 4 x sample_rate_hz"),
])
def test_bad_settings_are_one_line(model_path, settings, match):
    with pytest.raises(ConfigError, match=match) as e:
        st.Stage.from_model(model_path, settings)
    assert "\n" not in str(e.value)


def test_bad_models_are_one_line(model_path):
    with pytest.raises(ConfigError, match=r"the model is unstable: pole at .* Hz\); a stage must be stable"):
        st.Stage.from_model(_unstable(model_path))
    import control as ct
    with pytest.raises(ConfigError, match=r"must be 2x2"):
        st.Stage.from_model(ct.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]))
    with pytest.raises(ConfigError, match=r"must be continuous-time"):
        st.Stage.from_model(ct.ss(-0.5 * np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)), 1e-3))
    with pytest.raises(ConfigError, match=r"has no resonance"):
        st.Stage.from_model(ct.ss(-100 * np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2))))
    with pytest.raises(FileNotFoundError, match="model file not found"):
        st.Stage.from_model(model_path.parent / "absent.json")
    with pytest.raises(FileNotFoundError, match="settings file not found"):
        st.Stage.from_model(model_path, model_path.parent / "absent.toml")


def test_rebuilt_stage_round_trips_through_toml(rebuilt, tmp_path):
    st.save(rebuilt, tmp_path / "rebuilt.toml")
    again = st.load(tmp_path / "rebuilt.toml")
    assert again == rebuilt
    assert math.isclose(again.modes_of("x")[0].freq_hz, rebuilt.modes_of("x")[0].freq_hz)


def test_a_measured_rate_fills_the_gap_and_a_contradicting_setting_is_refused(model_path):
    # issue 19 item 2: the FRF header's fs_hz reaches the stage; a settings value that differs is refused
    from nanoscan.stage.from_model import stage_from_model

    meas = {"converters.sample_rate_hz": (100e3, "FRF header (h.csv: fs_hz)")}
    s = stage_from_model(model_path, {}, name="out/model.json", measured=meas)
    assert s.fs_hz == 100e3
    assert dict(s.provenance["converters.sample_rate_hz"]) == {"value": 100e3, "source": "FRF header (h.csv: fs_hz)"}
    assert "out/model.json" in s.description and s.provenance["fit"]["model"] == "out/model.json"
    with pytest.raises(ConfigError) as e:
        stage_from_model(model_path, {"converters": {"sample_rate_hz": 40e3}}, measured=meas)
    assert "converters.sample_rate_hz = 40000 contradicts FRF header (h.csv: fs_hz), 100000" in str(e.value)


def test_a_model_without_its_band_takes_the_default_band_with_one_warning(model_path, tmp_path):
    from nanoscan.formats.meta import DefaultUsedWarning

    doc = lti_json.to_dict(lti_json.load(model_path), meta={"fmin_hz": None})
    with pytest.warns(DefaultUsedWarning) as rec:
        st.Stage.from_model(doc, {"amplifier": {"gain": 20.0}, "axes": {"y": {"amplifier": {"gain": -20.0}}}})
    msgs = [str(w.message) for w in rec if issubclass(w.category, DefaultUsedWarning)]
    assert len(msgs) == 1 and "meta.fmin_hz is null; using the default 10.0" in msgs[0] and "fmax_hz is missing" in msgs[0]
