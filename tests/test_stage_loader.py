"""The stage loader on bad files: one line naming the file or the key (issue 15 items 3, 6, 7)."""
import dataclasses
import pickle

import numpy as np
import pytest

import nanoscan.stage as st
from nanoscan.errors import ConfigError, FormatError


@pytest.fixture(scope="module")
def text():
    return st.dumps(st.load("yong2009"))


def _one_line(e):
    msg = str(e.value)
    assert msg and "\n" not in msg and len(msg) < 400, msg
    return msg


def test_utf8_byte_order_mark_is_accepted(tmp_path, text):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert st.load(p) == st.load("yong2009")
    assert st.loads("\ufeff" + text) == st.load("yong2009")


def test_non_utf8_stage_file_names_the_file(tmp_path, text):
    p = tmp_path / "latin.toml"
    p.write_bytes(text.replace('description = "', 'description = "caf\u00e9 ').encode("latin-1"))
    with pytest.raises(FormatError, match=r"stage file .*latin\.toml: not UTF-8 text") as e:
        st.load(p)
    _one_line(e)


def test_unreadable_stage_file_names_the_file(tmp_path, text, monkeypatch):
    p = tmp_path / "locked.toml"
    p.write_text(text)

    def deny(self):
        raise PermissionError(13, "Permission denied", str(self))
    monkeypatch.setattr(type(p), "read_bytes", deny)
    with pytest.raises(FormatError, match=r"locked\.toml: permission denied") as e:
        st.load(p)
    _one_line(e)


def test_deeply_nested_toml_is_one_line():
    with pytest.raises(ConfigError, match="nested too deeply") as e:
        st.loads("a = " + "[" * 100_000 + "]" * 100_000)
    _one_line(e)


@pytest.mark.parametrize("body", ["", "\n\n# only a comment\n"])
def test_empty_stage_file_says_it_is_empty(tmp_path, body):
    p = tmp_path / "empty.toml"
    p.write_text(body)
    with pytest.raises(ConfigError, match=r"the stage description is empty; it needs the keys format, name") as e:
        st.load(p)
    assert "feedthrough: missing" not in _one_line(e)


def test_missing_keys_are_named_in_file_order(text):
    with pytest.raises(ConfigError, match=r"^format: missing field$"):
        st.loads("name = 'a'\n")


@pytest.mark.parametrize("old,new,key", [
    ("lowpass_hz = 20000.0", "lowpass_hz = 1e308", "axes.x.amplifier.lowpass_hz"),
    ("delay_s = 5e-05", "delay_s = 1e-308", "axes.x.sensor.delay_s"),
    ("freq_hz = 6000.0", "freq_hz = 1e-308", "modes[2].freq_hz"),
    ("gain_xx = 2.2301", "gain_xx = 1e308", "modes[0].gain_xx"),
    ("xx = -0.1831", "xx = -1e308", "feedthrough.xx"),
    ("bits = 16", "bits = 99999999999999999999", "converters.bits"),
    ("gain = 20.0", "gain = " + "9" * 400, "axes.x.amplifier.gain"),
    ("tau_s = 20.0", "tau_s = inf", "axes.x.drift.tau_s"),
])
def test_extreme_entries_are_refused_naming_the_key(text, old, new, key):
    assert old in text
    with pytest.raises(ConfigError) as e:
        st.loads(text.replace(old, new, 1))
    assert _one_line(e).startswith(key + ": must be"), str(e.value)


def test_infinite_amplifier_bandwidth_is_still_the_ideal_amplifier(text):
    s = st.loads(text.replace("lowpass_hz = 20000.0", "lowpass_hz = inf"))
    f = np.array([100.0, 5000.0])
    # with the amplifier pole gone, x's response is the preset's divided by its 20 kHz pole
    pole = 1 / (1 + 1j * f / 20000.0)
    assert np.allclose(s.frf(f)[:, :, 0] * pole[:, None], st.load("yong2009").frf(f)[:, :, 0], rtol=1e-12)


def test_stage_is_immutable_and_keeps_its_read_api():
    s = st.load("yong2009")
    with pytest.raises(TypeError):
        s.axes["x"] = s.axes["y"]
    with pytest.raises(TypeError):
        s.feedthrough[0][0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.modes[0].gain = ((0, 0), (0, 0))
    with pytest.raises(TypeError):
        s.modes[0].gain[0][0] = 0.0
    assert s.axes["x"].sensor.gain_m_per_v == 2.5e-6 and list(s.axes) == ["x", "y"]
    assert s.fs_hz == s.fs_hz == 1 / s.dt_s == 40000.0
    assert pickle.loads(pickle.dumps(s)) == s
    changed = dataclasses.replace(s, axes={**s.axes, "x": dataclasses.replace(
        s.axes["x"], sensor=dataclasses.replace(s.axes["x"].sensor, delay_s=0.0))})
    assert changed.axes["x"].sensor.delay_s == 0.0 and s.axes["x"].sensor.delay_s == 50e-6
    with pytest.raises(TypeError):
        changed.axes["y"] = None


def test_a_stage_built_from_lists_is_frozen_too():
    s = st.load("yong2009")
    t = st.Stage(name="t", description="", converters=s.converters, axes=dict(s.axes),
                 modes=list(s.modes), feedthrough=[[0.1, 0.0], [0.0, 0.1]])
    assert isinstance(t.modes, tuple) and t.feedthrough == ((0.1, 0.0), (0.0, 0.1))
    m = st.Mode(name="m", freq_hz=1e3, damping=0.01, gain=[[1, 0], [0, 1]])
    assert m.gain == ((1.0, 0.0), (0.0, 1.0)) and isinstance(m.gain[0], tuple)
