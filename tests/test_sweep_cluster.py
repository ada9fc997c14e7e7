"""Sweeps on a real dask.distributed LocalCluster of 2 worker processes."""
import os
import signal
import threading
import time

import numpy as np
import pytest

from nanoscan.formats import controller_json as controller_file
from nanoscan.sweep import run_sweep
from nanoscan.sweep.spec import parse_spec
from nanoscan.sweep.task import run_point

distributed = pytest.importorskip("distributed")

COMPARED = ("point", "f1_scale", "gain_y_scale", "y_line_rms_nm", "x_rms_nm", "spectral_radius", "diverged", "error")


@pytest.fixture(scope="module")
def raw(tmp_path_factory, paper_design):
    ctrl = tmp_path_factory.mktemp("cluster") / "controller.json"
    controller_file.save(paper_design.controller, ctrl)
    return {"format": "nanoscan.sweep/1", "name": "cluster", "stage": "yong2009", "controller": str(ctrl),
            "mode": "random", "points": 24, "seed": 4, "batch_size": 2, "scan": {"lines": 16, "rate_hz": 20.0},
            "parameters": {"f1_scale": {"nominal": 1.0, "spread": 0.15, "law": "uniform"},
                           "gain_y_scale": {"nominal": 1.0, "spread": 0.1, "law": "normal"}}}


@pytest.fixture(scope="module")
def serial_rows(raw):
    """The oracle: the same points run one after another in this process, without dask."""
    spec = parse_spec(raw)
    return [run_point(spec.doc, i) for i in range(spec.n_points())]


@pytest.fixture
def cluster():
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        with distributed.Client(c) as client:
            yield client


def _same_as_serial(table, rows):
    got = {name: table[name].to_pylist() for name in COMPARED}
    for name in COMPARED:
        want = [r[name] for r in rows]
        if name in ("point", "diverged", "error"):
            assert got[name] == want, name
        else:
            np.testing.assert_array_equal(np.array(got[name], float), np.array(want, float), err_msg=name)


@pytest.mark.slow
def test_two_workers_equal_a_serial_run(raw, serial_rows, cluster, tmp_path):
    res = run_sweep(parse_spec(raw), tmp_path, client=cluster, progress=False)
    assert res.computed == 24 and res.missing == 0 and res.workers == 2
    _same_as_serial(res.table, serial_rows)


@pytest.mark.slow
def test_killed_worker_loses_and_duplicates_nothing(raw, serial_rows, cluster, tmp_path):
    pids = list(cluster.run(os.getpid).values())
    parts = tmp_path / "parts"

    def kill_one_after_first_part():
        t_end = time.time() + 120
        while time.time() < t_end and not (parts.exists() and any(parts.glob("points-*.parquet"))):
            time.sleep(0.01)
        os.kill(pids[0], signal.SIGKILL)

    killer = threading.Thread(target=kill_one_after_first_part)
    killer.start()
    res = run_sweep(parse_spec(raw), tmp_path, client=cluster, progress=False)
    killer.join()
    with pytest.raises(ProcessLookupError):
        os.kill(pids[0], 0)                        # the worker really died mid-sweep
    assert res.missing == 0 and res.table.num_rows == 24
    assert res.table["point"].to_pylist() == list(range(24))
    _same_as_serial(res.table, serial_rows)


@pytest.mark.slow
def test_resumed_sweep_on_cluster_computes_only_missing(raw, serial_rows, cluster, tmp_path):
    spec = parse_spec(raw)
    first = run_sweep(spec, tmp_path, limit=10, serial=True, progress=False)
    assert first.computed == 10
    second = run_sweep(spec, tmp_path, client=cluster, progress=False)
    assert (second.computed, second.skipped) == (14, 10)
    _same_as_serial(second.table, serial_rows)


@pytest.mark.slow   # in make test-all (CI), out of the quick make test
def test_cli_unreachable_scheduler_fails_fast_in_one_line(run_cli, raw, tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(f'format = "nanoscan.sweep/1"\nstage = "yong2009"\ncontroller = "{raw["controller"]}"\n'
                    'mode = "grid"\n[parameters.f1_scale]\nvalues = [1.0]\n')
    t0 = time.time()
    proc = run_cli("sweep", spec, "--out", tmp_path / "out", "--scheduler", "tcp://127.0.0.1:9")
    assert proc.returncode == 2 and time.time() - t0 < 20
    assert "--scheduler" in proc.stderr and "127.0.0.1:9" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_cli_local_cluster_runs_and_writes_summary(run_cli, raw, tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(f'format = "nanoscan.sweep/1"\nstage = "yong2009"\ncontroller = "{raw["controller"]}"\n'
                    'mode = "grid"\n[scan]\nlines = 8\n[parameters.f1_scale]\nvalues = [0.9, 1.0]\n'
                    '[parameters.rate_hz]\nvalues = [40.0, 100.0]\n')
    proc = run_cli("sweep", spec, "--out", tmp_path / "out", "--workers", "2", "--serial-below", "0", "--quiet",
                   check=True)
    assert "4 points" in proc.stdout and "2 workers, LocalCluster" in proc.stdout and "already in use" not in proc.stderr
    for name in ("results.parquet", "summary.html", "heatmap.png", "metric_vs_parameter.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0


class _Terminal(__import__("io").StringIO):
    def isatty(self):
        return True


def test_a_resumed_sweep_shows_points_rate_and_eta_on_a_terminal_only(raw, tmp_path):
    from nanoscan import progress

    small = parse_spec({**raw, "points": 4})
    run_sweep(small, tmp_path, limit=2, serial=True)            # progress not configured: nothing shown
    term = _Terminal()
    progress.configure(enabled=None, stream=term)
    try:
        res = run_sweep(small, tmp_path, serial=True)
    finally:
        progress.configure(enabled=False)
    assert (res.computed, res.skipped) == (2, 2)
    text = term.getvalue()
    assert "sweep  [##########..........] 2/4 points" in text       # drawn at start: the 2 already there
    assert "4/4 points" in text and "points/s  ETA 0:00" in text


def test_the_port_in_use_warning_of_dask_is_swallowed(monkeypatch):
    import warnings

    from nanoscan.sweep import runner

    seen = {}

    class FakeCluster:
        def __init__(self, **kw):
            seen.update(kw)
            warnings.warn("Port 8787 is already in use.\nPerhaps you already have a cluster running?")

    class FakeClient:
        plugins = []

        def __init__(self, cluster):
            self.cluster = cluster

        def register_plugin(self, plugin):
            self.plugins.append(plugin)

    monkeypatch.setattr(runner, "LocalCluster", FakeCluster)
    monkeypatch.setattr(runner, "Client", FakeClient)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        client, cluster = runner.connect(None, 1)
    assert isinstance(client, FakeClient) and isinstance(cluster, FakeCluster)
    assert [type(p) for p in client.plugins] == [runner.SweepWorkerPlugin]   # every worker set up, also replacements
    # a free port where the dashboard can run (bokeh installed), else none
    assert seen["dashboard_address"] in (":0", None)


def test_a_small_sweep_runs_here_without_a_cluster_and_says_so(raw, serial_rows, monkeypatch, tmp_path):
    from nanoscan import progress
    from nanoscan.sweep import runner

    def no_cluster(**kw):
        raise AssertionError("a LocalCluster was started for a small sweep")

    monkeypatch.setattr(runner, "LocalCluster", no_cluster)
    term = _Terminal()
    progress.configure(enabled=None, stream=term)
    try:
        res = run_sweep(parse_spec(raw), tmp_path, workers=2, serial_below=25)     # 24 points < 25
    finally:
        progress.configure(enabled=False)
    assert (res.mode, res.workers, res.startup_s, res.computed) == ("serial-small", 1, 0.0, 24)
    assert "24 points to compute, fewer than 25: run in this process, no cluster started" in term.getvalue()
    _same_as_serial(res.table, serial_rows)


def test_serial_below_is_checked():
    from nanoscan.errors import ConfigError

    with pytest.raises(ConfigError, match=r"--serial-below must be an integer >= 0; got -1"):
        run_sweep(None, "unused", serial_below=-1)


@pytest.mark.slow
def test_forked_local_cluster_equals_serial_and_a_shorter_sweep(raw, tmp_path):
    """The first 200 rows of a 1,000-point run on 2 forked workers equal a 200-point serial run, bit for bit."""
    big, small = parse_spec({**raw, "points": 1000, "batch_size": 0}), parse_spec({**raw, "points": 200, "batch_size": 0})
    res = run_sweep(big, tmp_path / "big", workers=2, serial_below=0, progress=False)
    assert (res.mode, res.workers, res.missing) == ("local", 2, 0) and res.startup_s > 0
    ref = run_sweep(small, tmp_path / "small", serial=True, progress=False)
    got, want = res.table.slice(0, 200).to_pydict(), ref.table.to_pydict()
    for name in want:
        if name not in ("time_s", "spec_hash"):
            assert [_nan_none(v) for v in got[name]] == [_nan_none(v) for v in want[name]], name


def _nan_none(v):
    return None if isinstance(v, float) and v != v else v


def _minor_faults_per_point(doc, n):
    import resource

    from nanoscan.sweep.task import run_batch

    run_batch(doc, [0, 1])                        # warm: caches, the heap's first growth
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    run_batch(doc, list(range(n)))
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / n


@pytest.mark.slow
def test_sweep_workers_reuse_heap_pages(raw):
    """dask's MALLOC_TRIM_THRESHOLD_=65536 gave a worker ~3,700 fresh pages a 64-line point, against ~1,200
    in a plain process (docs/sweeps.md); a sweep's worker (malloc tuned) touches almost none."""
    from nanoscan.sweep.runner import connect

    spec = parse_spec({**raw, "scan": {"lines": 64, "rate_hz": 100.0}})
    client, cluster = connect(None, 1)
    try:
        faults = client.submit(_minor_faults_per_point, spec.doc, 20, pure=False).result()
    finally:
        client.close()
        cluster.close()
    assert faults < 100, faults


@pytest.mark.slow
def test_sweep_workers_run_one_blas_thread():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from nanoscan.sweep.runner import connect

    client, cluster = connect(None, 1)
    try:
        (pools,) = client.run(threadpoolctl.threadpool_info).values()
    finally:
        client.close()
        cluster.close()
    assert pools and all(p["num_threads"] == 1 for p in pools), pools
