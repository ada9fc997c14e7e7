"""Property tests over every reader of the formats layer and the stage (issue 15, Deliver).

Each reader gets generated malformed inputs, built by mutating a valid file (a value replaced by
another type, an extreme number, a key dropped or added, lines shuffled, bytes flipped) and by
raw text. Under CI (``CI=true``) the ``ci`` hypothesis profile of ``tests/conftest.py`` runs
2,000 inputs per reader; locally the ``dev`` profile runs 200. The property: every outcome is
a valid result or one of nanoscan's errors (``NanoscanError``, or ``FileNotFoundError``) whose
message is one line; never another exception, a hang (10 s per input) or a crash. A valid
result must also be usable: a stage's FRF is finite, a model converts back to its document.
"""
import json
import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as S  # noqa: E402

from _property import outcome  # noqa: E402

import nanoscan.stage as st  # noqa: E402
from nanoscan.errors import NanoscanError  # noqa: E402
from nanoscan.formats import controller_json, files, lti_json  # noqa: E402
from nanoscan.formats.frf_csv import FRF, read_frf_csv, write_frf_csv  # noqa: E402

_ok = settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _outcome(fn, *args):
    """Return fn(*args), or None after an allowed one-line error; fail on anything else."""
    return outcome(fn, *args)


# -- building blocks ------------------------------------------------------------------------

NUMBERS = S.one_of(
    S.integers(min_value=-10**30, max_value=10**30), S.floats(allow_nan=True, allow_infinity=True),
    S.sampled_from([0, -0.0, 1e308, -1e308, 1e-308, 5e-324, 10**400, -1, 2**63, float("nan"), float("inf")]))
JSON_LEAF = S.one_of(S.none(), S.booleans(), NUMBERS, S.text(max_size=8), S.sampled_from(["1", "", "nan", "1e3"]))
JSON_VALUE = S.recursive(JSON_LEAF, lambda inner: S.one_of(S.lists(inner, max_size=4),
                                                           S.dictionaries(S.text(max_size=6), inner, max_size=4)),
                         max_leaves=12)
TOML_LITERAL = S.one_of(
    S.sampled_from(["1e308", "-1e308", "1e-308", "inf", "-inf", "nan", "0", "-0.0", "99999999999999999999999",
                    '"1"', '""', "true", "[]", "[1, 2]", "{}", "{a = 1}", "1979-05-27", "'x'", "[[1]]", "0x10",
                    "1_000", "+1", "-1", "9" * 400]),
    S.floats(allow_nan=False, allow_infinity=False).map(repr), S.integers().map(str))


def _mutate_tree(doc, data):
    """Return a copy of the JSON object ``doc`` with one to three random edits."""
    doc = json.loads(json.dumps(doc))
    for _ in range(data.draw(S.integers(1, 3))):
        path, node = [], doc
        while isinstance(node, (dict, list)) and node and data.draw(S.booleans()):
            key = data.draw(S.sampled_from(sorted(node) if isinstance(node, dict) else range(len(node))))
            path.append((node, key))
            node = node[key]
        if not path:
            return data.draw(JSON_VALUE) if data.draw(S.booleans()) else doc
        parent, key = path[-1]
        op = data.draw(S.sampled_from(["replace", "delete", "add"]))
        if op == "replace":
            parent[key] = data.draw(JSON_VALUE)
        elif op == "delete":
            del parent[key]
        elif isinstance(parent, dict):
            parent[data.draw(S.text(max_size=6))] = data.draw(JSON_VALUE)
        else:
            parent.insert(key, data.draw(JSON_VALUE))
    return doc


def _mutate_lines(text, data, literal):
    """Return ``text`` with one to three line edits: a value replaced, a line dropped/duplicated/swapped."""
    lines = text.splitlines()
    for _ in range(data.draw(S.integers(1, 3))):
        if not lines:
            break
        i = data.draw(S.integers(0, len(lines) - 1))
        op = data.draw(S.sampled_from(["value", "value", "drop", "dup", "swap", "junk"]))
        if op == "value" and "=" in lines[i]:
            lines[i] = lines[i].split("=", 1)[0] + "= " + data.draw(literal)
        elif op == "value" and "," in lines[i]:
            cells = lines[i].split(",")
            cells[data.draw(S.integers(0, len(cells) - 1))] = data.draw(literal)
            lines[i] = ",".join(cells)
        elif op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "swap":
            j = data.draw(S.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        else:
            lines.insert(i, data.draw(S.text(max_size=20)))
    return "\n".join(lines) + "\n"


def _as_bytes(text, data):
    """Return ``text`` encoded, sometimes with a BOM, a flipped byte or a truncation."""
    raw = text.encode("utf-8", "surrogatepass")
    op = data.draw(S.sampled_from(["plain", "plain", "bom", "flip", "cut"]))
    if op == "bom":
        return b"\xef\xbb\xbf" + raw
    if raw and op == "flip":
        k = data.draw(S.integers(0, len(raw) - 1))
        return raw[:k] + bytes([data.draw(S.integers(0, 255))]) + raw[k + 1:]
    if raw and op == "cut":
        return raw[:data.draw(S.integers(0, len(raw) - 1))]
    return raw


# -- stage TOML -----------------------------------------------------------------------------

STAGE_TEXT = st.dumps(st.load("yong2009"))


def _load_stage_and_use(path):
    stage = st.load(path)
    G = stage.frf([0.0, 100.0, stage.modes[0].freq_hz, stage.fs_hz / 2])
    assert np.all(np.isfinite(G)), f"a stage the loader accepted has a non-finite FRF: {G}"
    st.stage_summary(stage)
    return stage


@_ok
@given(data=S.data())
def test_stage_reader_on_mutated_files(tmp_path, data):
    text = data.draw(S.one_of(S.just(STAGE_TEXT), S.text(max_size=200)), label="base")
    p = tmp_path / "stage.toml"
    p.write_bytes(_as_bytes(_mutate_lines(text, data, TOML_LITERAL), data))
    _outcome(_load_stage_and_use, p)


# -- FRF CSV --------------------------------------------------------------------------------

def _valid_csv(tmp_path, form, coherence):
    f = np.geomspace(10, 1e4, 6)
    rng = np.random.default_rng(0)
    G = rng.normal(size=(6, 2, 2)) + 1j * rng.normal(size=(6, 2, 2))
    frf = FRF(freq_hz=f, G=G, coherence=rng.uniform(0, 1, size=(6, 2, 2)) if coherence else None)
    p = tmp_path / f"valid_{form}_{coherence}.csv"
    if not p.exists():
        write_frf_csv(p, frf, form=form)
    return p.read_text()


CSV_CELL = S.one_of(TOML_LITERAL, S.sampled_from(["", " ", "nan", "inf", "-inf", "1e999", "0x1p3", "1,2", '"',
                                                  "freq_hz", "G_xx_re", "coh_xx", "#", "1e-400"]))


def _read_frf_and_use(path):
    frf = read_frf_csv(path)
    assert np.all(np.isfinite(frf.G)) and np.all(np.diff(frf.freq_hz) > 0) and frf.freq_hz[0] > 0
    return frf


@_ok
@given(data=S.data())
def test_frf_reader_on_mutated_files(tmp_path, data):
    base = _valid_csv(tmp_path, data.draw(S.sampled_from(["reim", "dbdeg"])), data.draw(S.booleans()))
    text = data.draw(S.one_of(S.just(base), S.text(max_size=200)), label="base")
    p = tmp_path / "frf.csv"
    p.write_bytes(_as_bytes(_mutate_lines(text, data, CSV_CELL), data))
    _outcome(_read_frf_and_use, p)


# -- model and controller JSON --------------------------------------------------------------

def _model_doc():
    import control as ct
    sys = ct.ss([[-1.0, 2.0], [0.0, -3.0]], [[1.0, 0.0], [0.5, 1.0]], [[1.0, 0.0], [0.0, 1.0]],
                [[0.1, 0.0], [0.0, 0.2]], inputs=["u_x", "u_y"], outputs=["v_x", "v_y"])
    return lti_json.to_dict(sys, meta={"design_models": {}, "note": "x"})


def _ctrl_doc():
    import control as ct
    K = ct.ss([[0.5, 0.1], [0.0, 0.2]], [[1.0], [0.0]], [[0.2, 0.3]], [[0.0]], 1 / 40000)
    return controller_json.to_dict(controller_json.Controller(fs_hz=40000.0, x=K, y=K, meta={"x": {"gamma": 1.9}}))


MODEL_DOC, CTRL_DOC = _model_doc(), _ctrl_doc()


def _json_text(doc, data):
    if data.draw(S.integers(0, 9)) == 0:
        return data.draw(S.text(max_size=200))
    if data.draw(S.integers(0, 19)) == 0:
        depth = data.draw(S.integers(1, 200_000))
        return "[" * depth + "]" * depth
    return json.dumps(_mutate_tree(doc, data), allow_nan=True)


def _load_model_and_use(path):
    sys = lti_json.load(path)
    again = lti_json.from_dict(lti_json.to_dict(sys))  # an accepted model writes and reads back unchanged
    assert np.array_equal(again.A, sys.A) and np.array_equal(again.D, sys.D)
    return sys


def _load_ctrl_and_use(path):
    ctrl = controller_json.load(path)
    controller_json.to_dict(ctrl)
    return ctrl


@_ok
@given(data=S.data())
def test_model_json_reader_on_mutated_files(tmp_path, data):
    p = tmp_path / "model.json"
    p.write_bytes(_as_bytes(_json_text(MODEL_DOC, data), data))
    _outcome(_load_model_and_use, p)


@_ok
@given(data=S.data())
def test_controller_json_reader_on_mutated_files(tmp_path, data):
    p = tmp_path / "controller.json"
    p.write_bytes(_as_bytes(_json_text(CTRL_DOC, data), data))
    _outcome(_load_ctrl_and_use, p)


@_ok
@given(doc=JSON_VALUE)
def test_from_dict_on_arbitrary_json_values(doc):
    _outcome(lti_json.from_dict, doc)
    _outcome(controller_json.from_dict, doc)


def test_the_mutators_reach_valid_and_invalid_outcomes(tmp_path):
    """The generators are not degenerate: unmutated bases load, and the errors are nanoscan's."""
    (tmp_path / "s.toml").write_text(STAGE_TEXT)
    assert _outcome(_load_stage_and_use, tmp_path / "s.toml") is not None
    (tmp_path / "m.json").write_text(json.dumps(MODEL_DOC))
    assert _outcome(_load_model_and_use, tmp_path / "m.json") is not None
    (tmp_path / "c.json").write_text(json.dumps(CTRL_DOC))
    assert _outcome(_load_ctrl_and_use, tmp_path / "c.json") is not None
    (tmp_path / "f.csv").write_text(_valid_csv(tmp_path, "reim", True))
    assert _outcome(_read_frf_and_use, tmp_path / "f.csv") is not None
    with pytest.raises(AssertionError, match="not one line"):
        _outcome(lambda: (_ for _ in ()).throw(NanoscanError("a\nb")))
    with pytest.raises(KeyError):
        _outcome(lambda: {}["x"])
    assert math.isfinite(files.parse_json("1.5", "x"))
