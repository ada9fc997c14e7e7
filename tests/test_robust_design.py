"""Robust design over a box: parsing the box, verifying a controller over it (against scans)."""
import pytest

from nanoscan.errors import ConfigError, DivergenceError
from nanoscan.robust import vary_stage
from nanoscan.robust.design import parse_box, robust_design, verify_box
from nanoscan.scan import run_scan


def test_parse_box_names_and_aliases():
    box = parse_box("f1=0.7:1.3,gain=0.9:1.1,delay=0:1")
    assert box == {"f1_scale": (0.7, 1.3), "gain_x_scale": (0.9, 1.1), "gain_y_scale": (0.9, 1.1),
                   "extra_delay_samples": (0.0, 1.0)}


@pytest.mark.parametrize("text, match", [
    ("mass=0.9:1.1", "unknown parameter"), ("f1=0.9", "NAME=LOW:HIGH"), ("f1=1.1:1.3", "contain the nominal 1"),
    ("gain=-1:1.1", "must be > 0"), ("", "at least one"),
])
def test_parse_box_rejects_bad_items(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_box(text)


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_verify_box_of_the_paper_design(yong2009, paper_design):
    ctrl = paper_design.controller
    ok, why, vertices, _ = verify_box(yong2009, ctrl, {"f1_scale": (0.9, 1.02)})
    assert ok and why == "" and len(vertices) == 2
    ok, why, vertices, _ = verify_box(yong2009, ctrl, {"f1_scale": (0.9, 1.05), "gain_x_scale": (0.9, 1.2)})
    worst = min(vertices, key=lambda v: v["disk_margin_db"])      # stable; 2.93 dB at (0.9, 1.2), 0.58 at (1.05, 1.2)
    assert not ok and "disk margin" in why and max(v["spectral_radius"] for v in vertices) < 1
    assert why.startswith(f"vertex {worst['values']}: disk margin {worst['disk_margin_db']:.2f} dB")   # the worst
    assert sum(v["disk_margin_db"] < 3 for v in vertices) >= 2                # not the only failing one
    ok, why, vertices, _ = verify_box(yong2009, ctrl, {"f1_scale": (0.7, 1.3)})
    assert not ok and "unstable" in why
    # the vertex it calls unstable loses the loop in a scan with every effect on (the guard, which uses
    # the same linear loop, waived: the simulator's own supervision is the independent witness)
    bad = next(v for v in vertices if v["spectral_radius"] >= 1)
    with pytest.raises(DivergenceError, match="the loop diverged"):
        run_scan(vary_stage(yong2009, **bad["values"]), ctrl, rate_hz=100.0, lines=32, allow_unstable=True)


@pytest.mark.slow
def test_robust_design_is_stable_over_the_box(yong2009):
    res = robust_design(yong2009, {"f1_scale": (0.8, 1.2)}, iterations=3)
    assert res.intervals["f1_scale"].low <= 0.8 and res.intervals["f1_scale"].high >= 1.2
    for f in (0.8, 1.2):
        r = run_scan(vary_stage(yong2009, f1_scale=f), res.controller, rate_hz=100.0, lines=32)
        assert r.saturated_samples.sum() == 0 and r.metrics.to_dict_nm()["x_rms_true_nm"] < 5000
    assert 0 < res.bandwidth_ratio < 1
