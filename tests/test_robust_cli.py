"""``nanoscan robust`` as a user runs it: JSON keys, the printed boundary, bad input."""
import json

import pytest

from nanoscan.formats import controller_json as controller_file


@pytest.fixture(scope="module")
def ctrl_path(tmp_path_factory, paper_design):
    p = tmp_path_factory.mktemp("robust") / "controller.json"
    controller_file.save(paper_design.controller, p)
    return p


@pytest.mark.slow
def test_json_has_the_published_keys(run_cli, ctrl_path, tmp_path):
    out = tmp_path / "map.png"
    proc = run_cli("robust", ctrl_path, "--stage", "yong2009", "--json", "--rays", "8", "--map", out, check=True)
    doc = json.loads(proc.stdout)
    for side in ("input", "output"):
        assert set(doc["disk_margin"][side]) >= {"gain_db", "phase_deg"}
    for name in ("f1_scale", "damping_scale", "gain_x_scale", "gain_y_scale", "extra_delay_samples"):
        b = doc["boundary"][name]
        assert b["low"] <= (0.0 if name == "extra_delay_samples" else 1.0) <= b["high"]
    assert doc["mu"]["peak"] > 0 and 10 < doc["mu"]["peak_hz"] < 20000
    assert len(doc["pairs"]) == 10
    assert out.stat().st_size > 10000


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_text_prints_the_boundary(run_cli, ctrl_path):
    proc = run_cli("robust", ctrl_path, "--stage", "yong2009", "--no-pairs", "--no-mu", "--no-plots",
                   "--parameters", "f1_scale", check=True)
    assert "stable for f1 x 0.7" in proc.stdout and "disk margin at plant input" in proc.stdout


@pytest.mark.parametrize("args, match", [
    (["--parameters", "f2_scale"], "unknown parameter 'f2_scale'"),
    (["--rays", "2"], "--rays must be an integer in"),
    (["--mu-f1", "1.5"], "--mu-f1 must be a number in"),
])
def test_bad_input_exits_2_in_one_line(run_cli, ctrl_path, args, match):
    proc = run_cli("robust", ctrl_path, "--stage", "yong2009", "--no-plots", *args)
    assert proc.returncode == 2
    assert match in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_missing_controller_exits_2(run_cli, tmp_path):
    proc = run_cli("robust", tmp_path / "nope.json", "--stage", "yong2009", "--no-plots")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
