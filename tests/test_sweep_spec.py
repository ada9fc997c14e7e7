"""Sweep specs: validation in one line, deterministic points, hashes and changed keys."""
import math
from pathlib import Path

import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.sweep.spec import changed_keys, parse_spec, point_values


def _doc(**over):
    doc = {"format": "nanoscan.sweep/1", "name": "t", "stage": "yong2009", "controller": __file__,
           "mode": "random", "points": 50, "seed": 5,
           "parameters": {"f1_scale": {"nominal": 1.0, "spread": 0.1, "law": "uniform"},
                          "rate_hz": {"values": [40.0, 100.0]}}}
    doc.update(over)
    return doc


@pytest.mark.parametrize("over, match", [
    ({"parameters": {"f2_scale": {"nominal": 1.0, "spread": 0.1}}}, r"parameters\.f2_scale: unknown parameter"),
    ({"parameters": {"f1_scale": {"nominal": 1.0, "spread": -0.1}}}, r"spread: must be >= 0; got -0.1"),
    ({"parameters": {"f1_scale": {"nominal": 1.0, "spread": 0.1, "law": "cauchy"}}}, r"law: must be one of"),
    ({"mode": "grid"}, r"a grid parameter needs 'values"),
    ({"mode": "spiral"}, r"mode: must be 'grid' or 'random'"),
    ({"points": 0}, r"points: must be an integer in \[1"),
    ({"design": {"weights": "paper"}}, r"controller: give exactly one of"),
    ({"extra": 1}, r"extra: unknown key"),
    ({"scan": {"rate": 10}}, r"scan\.rate: unknown key"),
    ({"controller": "/nonexistent/c.json"}, r"controller: file not found"),
])
def test_bad_specs_fail_in_one_line(over, match):
    with pytest.raises(ConfigError, match=match) as info:
        parse_spec(_doc(**over))
    assert "\n" not in str(info.value)


def test_random_points_do_not_depend_on_the_count():
    a, b = parse_spec(_doc(points=10)), parse_spec(_doc(points=1000))
    assert [point_values(a, i) for i in range(10)] == [point_values(b, i) for i in range(10)]


def test_uniform_draws_cover_their_range():
    s = parse_spec(_doc(points=2000))
    f = np.array([point_values(s, i)["f1_scale"] for i in range(2000)])
    assert 0.9 <= f.min() < 0.905 and 1.095 < f.max() <= 1.1
    assert abs(f.mean() - 1.0) < 0.005                      # uniform: mean 1, sd 0.1/sqrt(3)
    assert f.std() == pytest.approx(0.1 / math.sqrt(3), rel=0.05)


def test_grid_is_every_combination_row_major():
    s = parse_spec(_doc(mode="grid", parameters={"f1_scale": {"values": [0.9, 1.0, 1.1]},
                                                  "rate_hz": {"values": [40.0, 100.0]}}))
    pts = [point_values(s, i) for i in range(s.n_points())]
    assert s.n_points() == 6
    assert pts == [{"f1_scale": f, "rate_hz": r} for f in (0.9, 1.0, 1.1) for r in (40.0, 100.0)]


def test_hash_and_changed_keys():
    a, b = parse_spec(_doc()), parse_spec(_doc(seed=6))
    assert a.hash != b.hash and a.hash == parse_spec(_doc()).hash
    assert changed_keys(a.doc, b.doc) == ["seed"]
    c = parse_spec(_doc(parameters={"f1_scale": {"nominal": 1.0, "spread": 0.2, "law": "uniform"},
                                    "rate_hz": {"values": [40.0, 100.0]}}))
    assert changed_keys(a.doc, c.doc) == ["parameters.f1_scale.spread"]


# -- a spec is checked whole before its first point (issue 21 item 3) --------------------------

def _write(tmp_path, body: str, controller=None):
    ctrl = controller if controller is not None else tmp_path / "c.json"
    spec = tmp_path / "s.toml"
    spec.write_text(f'format = "nanoscan.sweep/1"\nstage = "yong2009"\ncontroller = "{ctrl}"\n' + body)
    return spec


@pytest.fixture(scope="module")
def ctrl_file(tmp_path_factory, paper_design):
    from nanoscan.formats import controller_json
    p = tmp_path_factory.mktemp("ctrl") / "c.json"
    controller_json.save(paper_design.controller, p)
    return p


@pytest.mark.parametrize("body, match", [
    ('mode = "random"\npoints = 5\n[scan]\nrate_hz = 0.0\n', r"scan\.rate_hz: must be a number in \(0, 4000\]; got 0.0"),
    ('mode = "random"\npoints = 5\n[scan]\nrate_hz = nan\n', r"scan\.rate_hz: must be a number in \(0, 4000\]; got nan"),
    ('mode = "random"\npoints = 5\n[scan]\nrate_hz = 1e9\n', r"scan\.rate_hz: .* got 1000000000"),
    ('mode = "random"\npoints = 5\n[scan]\nlines = 0\n', r"scan\.lines: must be an integer in \[1, 65536\]; got 0"),
    ('mode = "random"\npoints = 5\n[scan]\nlines = 1000000000\n', r"scan\.lines: .* got 1000000000"),
    ('mode = "random"\npoints = 5\n[scan]\nrange_m = -1e-6\n', r"scan\.range_m \(the travel of stage 'yong2009'\)"),
    ('mode = "grid"\n[parameters.rate_hz]\nvalues = [100.0, -10.0]\n', r"parameters\.rate_hz\.values: .* got -10.0"),
    ('mode = "grid"\n[parameters.rate_hz]\nvalues = ["fast"]\n', r"parameters\.rate_hz\.values: .* got 'fast'"),
    ('mode = "grid"\n[parameters.extra_delay_samples]\nvalues = [0.0, 1e6]\n',
     r"parameters\.extra_delay_samples\.values: .* 40\]; got 1000000.0"),
    ('mode = "random"\npoints = 5\n[parameters.f1_scale]\nnominal = -1.0\nspread = 0.1\n',
     r"parameters\.f1_scale\.nominal: must be a number in \(0.2, 5\]; got -1.0"),
    ('mode = "random"\npoints = 5\n[parameters.f1_scale]\nnominal = 1.0\nspread = 0.9\nlaw = "uniform"\n',
     r"parameters\.f1_scale: nominal \+- spread"),
])
def test_bad_values_are_refused_before_the_first_point(tmp_path, ctrl_file, body, match):
    from nanoscan.sweep.spec import load_spec
    with pytest.raises(ConfigError, match=match) as info:
        load_spec(_write(tmp_path, body, ctrl_file))
    assert "\n" not in str(info.value) and str(tmp_path / "s.toml") in str(info.value)


def test_a_grid_of_two_billion_points_is_refused(tmp_path, ctrl_file):
    from nanoscan.sweep.spec import load_spec
    values = ", ".join(str(1.0 + i / 10000) for i in range(1300))
    body = 'mode = "grid"\n' + "".join(f"[parameters.{k}]\nvalues = [{values}]\n"
                                      for k in ("f1_scale", "damping_scale", "gain_x_scale"))
    with pytest.raises(ConfigError, match=r"the grid has 2.2e\+09 points; at most 1e\+07"):
        load_spec(_write(tmp_path, body, ctrl_file))


@pytest.mark.parametrize("weights, wu, match", [
    ('"bogus"', "1e-3", r"design\.weights: must be one of paper, auto; got 'bogus'"),
    ('"paper"', "-1.0", r"design\.wu: must be a number in \(0, 1e\+06\]; got -1.0"),
    ('"paper"', "0.0", r"design\.wu: .* got 0.0"),
])
def test_bad_design_settings_are_refused(tmp_path, weights, wu, match):
    from nanoscan.sweep.spec import load_spec
    spec = tmp_path / "s.toml"
    spec.write_text('format = "nanoscan.sweep/1"\nstage = "yong2009"\nmode = "random"\npoints = 3\n'
                    f'[design]\nweights = {weights}\nwu = {wu}\n')
    with pytest.raises(ConfigError, match=match):
        load_spec(spec)


def test_missing_stage_corrupt_controller_and_nan_stage_are_refused(tmp_path, ctrl_file):
    from nanoscan.sweep.spec import load_spec
    spec = tmp_path / "s.toml"
    spec.write_text(f'format = "nanoscan.sweep/1"\nstage = "missing.toml"\ncontroller = "{ctrl_file}"\n')
    with pytest.raises(ConfigError, match=r"stage: .*missing\.toml"):
        load_spec(spec)
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "nanoscan.controller/1", "x": ')
    with pytest.raises(ConfigError, match=r"controller: .*bad\.json"):
        load_spec(_write(tmp_path, "", bad))
    preset = Path(__file__).resolve().parents[1] / "src" / "nanoscan" / "stage" / "presets" / "yong2009.toml"
    text = preset.read_text()
    assert "freq_hz = 2682.13" in text
    (tmp_path / "nan.toml").write_text(text.replace("freq_hz = 2682.13", "freq_hz = nan", 1))
    spec.write_text(f'format = "nanoscan.sweep/1"\nstage = "nan.toml"\ncontroller = "{ctrl_file}"\n')
    with pytest.raises(ConfigError, match=r"stage: .*freq_hz"):
        load_spec(spec)


def test_the_shipped_example_specs_pass_the_check():
    from nanoscan.sweep.spec import load_spec
    paths = sorted((Path(__file__).resolve().parents[1] / "examples" / "sweeps").glob("*.toml"))
    assert paths
    assert [load_spec(p).n_points() for p in paths] == [50, 1000]   # grid 10 x 5; random 1,000
