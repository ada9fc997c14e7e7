"""`nanoscan identify` starts fast (issue 11 item 6): no python-control, matplotlib, scipy.signal
or scipy.io on its path, and the files it writes without them are the ones python-control's
objects give.

Oracles: the model file written by ``nanoscan.formats.lti_json`` from python-control models,
python-control's own frequency response, and the modules a fresh interpreter has loaded.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import control as ct
import numpy as np
import pytest

import nanoscan
from nanoscan.formats import FRF, read_frf_csv, write_frf_csv
from nanoscan.formats.lti_json import save as lti_save
from nanoscan.formats.lti_json import to_dict
from nanoscan.ident import identify, reduce_to_design, result_meta
from nanoscan.ident.identification import StateArrays, design_model_arrays
from nanoscan.ident.meta import lti_dict
from nanoscan.ident.plots import _decade_label, model_frf
from nanoscan.stage import load
from nanoscan.stage.family import random_stage

# Modules `identify` must not load: python-control (which loads matplotlib.pyplot),
# matplotlib, and scipy's signal and io packages (each 0.4-1 s of start-up).
HEAVY = ("control", "matplotlib", "scipy.signal", "scipy.io")


def _noisy_frf(stage, seed, points=1200):
    f = np.geomspace(20.0, 10000.0, points)
    rng = np.random.default_rng(seed)
    G = stage.frf(f)
    G = G * (1 + 0.01 * (rng.normal(size=G.shape) + 1j * rng.normal(size=G.shape)))
    return FRF(f, G, meta={"fs_hz": stage.fs_hz})


@pytest.fixture(scope="module")
def frf_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("startup") / "frf.csv"
    write_frf_csv(path, _noisy_frf(load("yong2009"), 0), comments=["fs_hz: 40000.0"])
    return path


def _loaded_after(args, tmp_path):
    """Return (exit code, stderr, {module: loaded?}) of `nanoscan ARGS` in a fresh interpreter."""
    code = ("import sys, json; from nanoscan import cli; rc = cli.main(sys.argv[1:]); "
            f"print(json.dumps({{m: m in sys.modules for m in {list(HEAVY)!r}}}))")
    # the package this test imported (the source tree), not another installed copy
    src = str(Path(nanoscan.__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([src, os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True,
                          cwd=tmp_path, env=env, timeout=300)
    loaded = json.loads(proc.stdout.strip().splitlines()[-1]) if proc.stdout.strip() else {}
    return proc.returncode, proc.stderr, loaded


def test_identify_loads_no_control_matplotlib_or_scipy_signal(frf_csv, tmp_path):
    rc, err, loaded = _loaded_after(["identify", frf_csv, "--out", tmp_path / "m.json", "--no-plots"], tmp_path)
    assert rc == 0, err
    assert (tmp_path / "m.json").is_file()
    assert loaded and not any(loaded.values()), f"identify --no-plots imported {[m for m, v in loaded.items() if v]}"


def test_identify_with_figures_loads_matplotlib_but_not_control(frf_csv, tmp_path):
    rc, err, loaded = _loaded_after(["identify", frf_csv, "--out", tmp_path / "m.json"], tmp_path)
    assert rc == 0, err
    assert loaded["matplotlib"] and not loaded["control"] and not loaded["scipy.signal"]
    assert (tmp_path / "m_fit.png").stat().st_size > 10_000 and (tmp_path / "m_sv.png").stat().st_size > 5_000


@pytest.mark.parametrize("seed", [None, 3, 11])
def test_model_file_is_what_lti_json_writes_from_control_models(seed, tmp_path, run_cli):
    stage = load("yong2009") if seed is None else random_stage(seed)
    frf = _noisy_frf(stage, 1)
    path = tmp_path / "frf.csv"
    write_frf_csv(path, frf, comments=[f"fs_hz: {stage.fs_hz!r}"])
    proc = run_cli("identify", path, "--out", tmp_path / "cli.json", "--no-plots")
    assert proc.returncode == 0, proc.stderr
    # the library path with python-control objects, written by the formats module
    res = identify(read_frf_csv(path))
    red = reduce_to_design(res)
    assert all(isinstance(m, ct.StateSpace) for m in (res.model, res.subspace_model, *red.values()))
    lti_save(res.model, tmp_path / "lib.json", meta=result_meta(res, source=str(path), design_models=red))
    assert json.loads((tmp_path / "cli.json").read_text()) == json.loads((tmp_path / "lib.json").read_text())


def test_lti_dict_equals_to_dict_on_control_models():
    rng = np.random.default_rng(5)
    for k in range(6):
        sys = ct.rss(int(rng.integers(1, 7)), int(rng.integers(1, 3)), int(rng.integers(1, 3)))
        if k % 2:
            sys = ct.c2d(sys, 1e-3)
        sys.nanoscan_meta = {"k": k}
        assert lti_dict(sys) == to_dict(sys)
        assert lti_dict(sys, meta={"x": 1}) == to_dict(sys, meta={"x": 1})
    tf = ct.tf([1.0], [1.0, 2.0, 3.0])
    assert lti_dict(tf) == to_dict(tf)


def test_design_model_arrays_are_reduce_to_design_as_arrays():
    res = identify(_noisy_frf(random_stage(7), 2))
    arrays, models = design_model_arrays(res), reduce_to_design(res)
    for ax in ("x", "y"):
        assert isinstance(arrays[ax], StateArrays)
        assert lti_dict(arrays[ax]) == to_dict(models[ax])
        assert arrays[ax].nanoscan_meta == models[ax].nanoscan_meta
    # from a python-control model, as from the result
    assert {ax: lti_dict(m) for ax, m in design_model_arrays(res.model).items()} == \
           {ax: to_dict(m) for ax, m in models.items()}


def test_model_frf_matches_control_frequency_response():
    f = np.geomspace(1.0, 1e4, 300)
    rng = np.random.default_rng(3)
    for _ in range(5):
        sys = ct.rss(int(rng.integers(1, 9)), 2, 2)
        ref = np.transpose(ct.frequency_response(sys, 2 * np.pi * f).complex, (2, 0, 1))
        np.testing.assert_allclose(model_frf(sys, f), ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(ref)))
        arr = StateArrays(sys.A, sys.B, sys.C, sys.D, ("a", "b"), ("c", "d"))
        np.testing.assert_allclose(model_frf(arr, f), ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(ref)))


def test_decade_labels_read_as_matplotlibs():
    assert [_decade_label(x) for x in (10.0, 100.0, 1e4, 1e-3, 1.0)] == ["10¹", "10²", "10⁴", "10⁻³", "10⁰"]
    assert _decade_label(20.0) == "" and _decade_label(0.0) == "" and _decade_label(-1.0) == ""
