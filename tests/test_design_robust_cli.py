"""``nanoscan design STAGE --robust BOX`` (issue 14 item 6): a controller stable over the box."""
import itertools
import json

import pytest

from nanoscan.formats import controller_json as ctl
from nanoscan.sim.loop import controller_ss, spectral_radius
from nanoscan.robust.vary import vary_stage
from nanoscan.scan import run_scan
from nanoscan.stage import load


def test_bad_box_exits_2_in_one_line(run_cli, tmp_path):
    p = run_cli("design", "yong2009", "--robust", "f1=1.3:0.7", "--out", tmp_path / "k.json")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "f1" in p.stderr
    assert not (tmp_path / "k.json").exists()


def test_robust_design_needs_the_exact_stage(run_cli, tmp_path):
    (tmp_path / "m.json").write_text("{}")
    p = run_cli("design", str(tmp_path / "m.json"), "--robust", "f1=0.9:1.1", "--out", tmp_path / "k.json")
    assert p.returncode == 2 and "STAGE" in p.stderr


@pytest.mark.slow
def test_yong2009_robust_design_holds_over_the_box_with_most_of_the_bandwidth(run_cli, tmp_path):
    out = tmp_path / "k.json"
    p = run_cli("design", "yong2009", "--robust", "f1=0.7:1.3,gain=0.9:1.1", "--out", out, check=True)
    assert "passes" in p.stdout
    k = ctl.load(out)
    stage = load("yong2009")
    K = controller_ss(k)
    # every vertex of the box: closed-loop eigenvalues inside the unit circle
    for f1, gx, gy in itertools.product((0.7, 1.3), (0.9, 1.1), (0.9, 1.1)):
        assert spectral_radius(vary_stage(stage, f1_scale=f1, gain_x_scale=gx, gain_y_scale=gy), K) < 1.0
    # the independent check: the C simulator scans the worst corner without diverging
    scan = run_scan(vary_stage(stage, f1_scale=1.3, gain_x_scale=1.1, gain_y_scale=1.1), k, lines=16, rate_hz=100.0)
    assert scan.metrics.y_line_rms_true < 50e-9 and not any(scan.saturated_samples)
    # the price in bandwidth: at least 60 % of the nominal design's |S| bandwidth (issue 14 target)
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("|S| bandwidth"))
    pct = float(line.split("(")[1].split("%")[0])
    assert pct >= 60.0
    assert json.loads(out.read_text())["meta"].get("robust")
