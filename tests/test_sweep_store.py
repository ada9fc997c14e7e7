"""The results directory: atomic parts, one row per point after a kill, resume computes only the missing."""
import os

import pyarrow.parquet as pq
import pytest

from nanoscan.formats import controller_json as controller_file
from nanoscan.errors import ConfigError
from nanoscan.sweep import run_sweep
from nanoscan.sweep.spec import parse_spec
from nanoscan.sweep import store
from nanoscan.sweep.task import run_batch


@pytest.fixture(scope="module")
def raw(tmp_path_factory, paper_design):
    ctrl = tmp_path_factory.mktemp("sweep") / "controller.json"
    controller_file.save(paper_design.controller, ctrl)
    return {"format": "nanoscan.sweep/1", "name": "small", "stage": "yong2009", "controller": str(ctrl),
            "mode": "random", "points": 8, "seed": 2, "batch_size": 3, "scan": {"lines": 8},
            "parameters": {"f1_scale": {"nominal": 1.0, "spread": 0.2, "law": "uniform"},
                           "gain_x_scale": {"nominal": 1.0, "spread": 0.0, "law": "normal"}}}


@pytest.fixture(scope="module")
def spec(raw):
    return parse_spec(raw)


def test_resume_computes_only_missing_points(spec, tmp_path):
    first = run_sweep(spec, tmp_path, limit=3, serial=True, progress=False)
    assert (first.computed, first.skipped, first.table.num_rows) == (3, 0, 3)
    second = run_sweep(spec, tmp_path, serial=True, progress=False)
    assert (second.computed, second.skipped, second.table.num_rows) == (5, 3, 8)
    assert second.table["point"].to_pylist() == list(range(8))
    again = run_sweep(spec, tmp_path, serial=True, progress=False)
    assert again.computed == 0 and _cells(again.table) == _cells(second.table)


def _cells(t) -> dict:
    """The table's cells with NaN as None (pyarrow 16's Table.equals counts NaN cells as different)."""
    return {k: [None if isinstance(v, float) and v != v else v for v in c] for k, c in t.to_pydict().items()}


def _cells_of_rows(rows) -> dict:
    """Rows (dicts) as columns with NaN as None, to compare with :func:`_cells`."""
    return {k: [None if isinstance(r[k], float) and r[k] != r[k] else r[k] for r in rows] for k in rows[0]}


def test_left_over_parts_never_duplicate_rows(spec, tmp_path):
    """A kill after compaction but before the parts were deleted leaves parts that are in the table."""
    run_sweep(spec, tmp_path, serial=True, progress=False)
    sch = store.schema(spec)
    store.write_part(tmp_path, run_batch(spec.doc, [1, 2]), sch)
    store.write_part(tmp_path, run_batch(spec.doc, [2, 5]), sch)
    table = store.read_table(tmp_path, sch)
    assert table["point"].to_pylist() == list(range(8))
    assert store.compact(tmp_path, sch).num_rows == 8
    assert pq.read_table(tmp_path / "results.parquet").num_rows == 8 and not list((tmp_path / "parts").iterdir())


def test_failing_point_is_recorded_and_the_sweep_goes_on(raw, tmp_path):
    bad = parse_spec(dict(raw, mode="grid", parameters={"f1_scale": {"values": [1.0, -1.0, 0.9]}}))
    res = run_sweep(bad, tmp_path, serial=True, progress=False)
    err = res.table["error"].to_pylist()
    assert err[0] == "" and err[2] == "" and "f1_scale: must be > 0" in err[1]


def test_changed_spec_is_refused_naming_keys_and_results_stay(raw, spec, tmp_path):
    run_sweep(spec, tmp_path, serial=True, progress=False, limit=2)
    before = (tmp_path / "results.parquet").read_bytes()
    other = parse_spec(dict(raw, seed=9))
    with pytest.raises(ConfigError, match=r"changed: seed"):
        run_sweep(other, tmp_path, serial=True, progress=False)
    assert (tmp_path / "results.parquet").read_bytes() == before


@pytest.mark.slow
def test_command_killed_mid_sweep_resumes_without_loss(raw, tmp_path):
    """SIGKILL of `nanoscan sweep` after some parts: the rerun computes only the rest; rows equal serial."""
    import os
    import signal
    import subprocess
    import sys
    import time

    spec_path = tmp_path / "s.toml"
    spec_path.write_text(f'format = "nanoscan.sweep/1"\nstage = "yong2009"\ncontroller = "{raw["controller"]}"\n'
                         'mode = "random"\npoints = 30\nseed = 8\nbatch_size = 2\n[scan]\nlines = 16\nrate_hz = 20.0\n'
                         '[parameters.f1_scale]\nnominal = 1.0\nspread = 0.1\nlaw = "uniform"\n')
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "nanoscan", "sweep", str(spec_path), "--out", str(out),
                             "--serial", "--quiet", "--no-plots"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t_end = time.time() + 120
    while time.time() < t_end and len(list((out / "parts").glob("points-*.parquet"))) < 3:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = store.done_points(out)
    assert 6 <= len(done) < 30                                   # killed mid-sweep
    from nanoscan.sweep import load_spec

    spec = load_spec(spec_path)
    res = run_sweep(spec, out, serial=True, progress=False)
    assert res.skipped == len(done) and res.computed == 30 - len(done)
    want = [run_batch(spec.doc, [i])[0] for i in range(30)]
    assert res.table["point"].to_pylist() == list(range(30))
    assert _cells(res.table)["y_line_rms_nm"] == _cells_of_rows(want)["y_line_rms_nm"]


def _spec_file(raw, where):
    where.mkdir(parents=True, exist_ok=True)
    path = where / "s.toml"
    path.write_text(f'format = "nanoscan.sweep/1"\nstage = "yong2009"\ncontroller = "{raw["controller"]}"\n'
                    'mode = "grid"\n[scan]\nlines = 8\n[parameters.f1_scale]\nvalues = [1.0]\n')
    return path


@pytest.mark.parametrize("case", ["symlink", "read-only", "empty", "root", "cwd", "input-inside"])
def test_cli_refuses_a_bad_out_before_anything_starts(run_cli, raw, tmp_path, monkeypatch, case):
    """--out follows check_outputs' rules: exit 2, one line naming --out, nothing written, no cluster."""
    from nanoscan.sweep import runner

    monkeypatch.setattr(runner, "LocalCluster", lambda **kw: pytest.fail("a cluster was started"))
    spec = _spec_file(raw, tmp_path / "in")
    if case == "symlink":
        (tmp_path / "real").mkdir()
        out = tmp_path / "link"
        out.symlink_to(tmp_path / "real")
    elif case == "read-only":
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        out = ro / "out" if os.geteuid() != 0 else "/sys/nanoscan-sweep-out"   # root writes a 0555 folder; not /sys
    elif case == "input-inside":
        out, spec = tmp_path / "res", _spec_file(raw, tmp_path / "res")
    else:
        out = {"empty": "", "root": "/", "cwd": "."}[case]
        monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    proc = run_cli("sweep", spec, "--out", out, "--workers", "2", "--serial-below", "0", "--no-plots")
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "--out" in proc.stderr, proc.stderr
    assert sorted(p.name for p in tmp_path.rglob("*")) == before
