"""nanoscan.lti/1 and nanoscan.controller/1 readers: number types, nesting, encodings (issue 15)."""
import json

import control as ct
import numpy as np
import pytest

from nanoscan.errors import FormatError
from nanoscan.formats import controller_json, lti_json


def _model():
    return lti_json.to_dict(ct.ss([[-1.0, 2.0], [0.0, -3.0]], [[1.0], [0.5]], [[1.0, 0.0]], [[0.1]],
                                  inputs=["u"], outputs=["v"]))


def _ctrl_doc():
    K = ct.ss([[0.5]], [[1.0]], [[0.2]], [[0.0]], 1 / 40000)
    return controller_json.to_dict(controller_json.Controller(fs_hz=40000.0, x=K, y=K))


def test_round_trip_matches_python_control(tmp_path):
    p = tmp_path / "m.json"
    lti_json.save(ct.ss(*[np.array(_model()[k]) for k in "ABCD"]), p)
    sys = lti_json.load(p)
    ref = ct.ss(np.array(_model()["A"]), np.array(_model()["B"]), np.array(_model()["C"]), np.array(_model()["D"]))
    w = np.geomspace(0.1, 100, 20)
    assert np.allclose(sys(1j * w), ref(1j * w), rtol=1e-14)


@pytest.mark.parametrize("key,i,j", [("A", 0, 1), ("B", 1, 0), ("C", 0, 0), ("D", 0, 0)])
def test_string_for_a_number_is_refused_naming_the_entry(key, i, j):
    """Issue 15 item 6: '"1"' was cast to 1.0 silently."""
    doc = _model()
    doc[key][i][j] = "1"
    with pytest.raises(FormatError, match=rf"^model\.{key}\[{i}\]\[{j}\]: entries must be numbers; got '1'$"):
        lti_json.from_dict(doc)


@pytest.mark.parametrize("bad", [True, None, [1.0], {"re": 1}])
def test_other_non_numbers_are_refused(bad):
    doc = _model()
    doc["A"][0][0] = bad
    with pytest.raises(FormatError, match=r"model\.A\[0\]\[0\]: entries must be numbers"):
        lti_json.from_dict(doc)


def test_dt_as_string_and_fs_as_string_are_refused():
    doc = _model()
    doc["dt"] = "0.001"
    with pytest.raises(FormatError, match=r"model\.dt: must be null .*got '0\.001'"):
        lti_json.from_dict(doc)
    c = _ctrl_doc()
    c["fs_hz"] = "40000"
    with pytest.raises(FormatError, match=r"controller\.fs_hz: must be a number > 0; got '40000'"):
        controller_json.from_dict(c)


def test_integer_beyond_float_range_is_one_line():
    doc = _model()
    doc["A"][0][0] = 10 ** 400
    with pytest.raises(FormatError, match=r"model\.A\[0\]\[0\]: entries must be finite|beyond the float range"):
        lti_json.from_dict(doc)


def test_string_inside_controller_part_names_the_part():
    c = _ctrl_doc()
    c["y"]["B"][0][0] = "1"
    with pytest.raises(FormatError, match=r"^controller\.y\.B\[0\]\[0\]: entries must be numbers"):
        controller_json.from_dict(c)


@pytest.mark.parametrize("reader,what", [(lti_json.load, "model file"), (controller_json.load, "controller file")])
def test_deep_nesting_bom_and_encoding(tmp_path, reader, what):
    deep = tmp_path / "deep.json"
    deep.write_text('{"format": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(FormatError, match=r"deep\.json: not valid JSON here: nested too deeply"):
        reader(deep)
    latin = tmp_path / "latin.json"
    latin.write_bytes(b'{"meta": {"who": "\xe9"}}')
    with pytest.raises(FormatError, match=rf"{what} .*latin\.json: not UTF-8 text"):
        reader(latin)
    bom = tmp_path / "bom.json"
    doc = _model() if reader is lti_json.load else _ctrl_doc()
    bom.write_bytes(b"\xef\xbb\xbf" + json.dumps(doc).encode())
    assert reader(bom) is not None


@pytest.mark.parametrize("old", ["nanoscan.lti", "nanoscan._io", "nanoscan.controller", "nanoscan.ident.frf_io"])
def test_the_old_shim_paths_are_gone(old):
    # Issue 20 item 1: nanoscan was never released; the defining modules are the only paths.
    import importlib
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(old)


def test_the_documented_reexports_are_the_defining_objects():
    from nanoscan import ident
    from nanoscan.formats import Controller, files, frf_csv
    assert ident.read_frf_csv is frf_csv.read_frf_csv and Controller is controller_json.Controller
    from nanoscan.stage import model
    from nanoscan.cli.stage import stage_summary
    from nanoscan.stage.summary import stage_summary as lib_summary
    import nanoscan.formats as fm
    assert model.AXES is fm.AXES and stage_summary is lib_summary and files.read_json is fm.read_json


@pytest.mark.parametrize("reader,doc", [(lti_json.from_dict, _model), (controller_json.from_dict, _ctrl_doc)])
def test_a_key_with_a_newline_stays_one_line(reader, doc):
    """Found by tests/test_readers_property.py (ci profile): an unknown key '\\n' split the message."""
    d = doc()
    d["\n"] = None
    with pytest.raises(FormatError, match=r"\.'\\n': unknown key") as e:
        reader(d)
    assert "\n" not in str(e.value)
