"""Sweep specs: validation in one line, deterministic points, hashes and changed keys."""
import math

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
