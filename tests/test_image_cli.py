"""``nanoscan image`` as a user runs it: files written, figures of merit, bad input refused."""
import contextlib
import io
import json

import gsffile
import numpy as np
import pytest
from PIL import Image as PILImage

from nanoscan.cli import main
from nanoscan.formats.controller_json import save as save_controller
from nanoscan.formats.lti_json import save as save_model

KEYS = ("rms_height_error_nm", "distortion_nm", "trace_retrace_shift_nm", "pixels", "frame_time_s")


@pytest.fixture(scope="module")
def controller_file(tmp_path_factory, paper_design):
    path = tmp_path_factory.mktemp("ctrl") / "controller.json"
    save_controller(paper_design.controller, path)
    return path


@pytest.fixture(scope="module")
def model_file(tmp_path_factory, yong2009):
    # the stage's own linear model (6th-order Pade delays) stands in for an identified model.json
    path = tmp_path_factory.mktemp("model") / "model.json"
    save_model(yong2009.linear(pade_order=6), path)
    return path


def test_raster_writes_gsf_png_npz_per_image_and_image_json(run_cli, tmp_path, controller_file):
    out = tmp_path / "img"
    proc = run_cli("image", "yong2009", "--controller", controller_file, "--sample", "grating:pitch=2e-6,height=20e-9",
                   "--scan", "raster", "--rate", "100", "--pixels", "64", "--out", out, check=True)
    assert "trace-retrace shift" in proc.stdout
    doc = json.loads((out / "image.json").read_text())
    assert all(k in doc for k in KEYS) and doc["pixels"] == 64 and doc["frame_time_s"] == pytest.approx(0.64)
    assert doc["loop"] == "closed" and doc["trace_retrace_shift_nm"] > 0
    for name in ("trace", "retrace", "ideal"):
        data, meta = gsffile.read_gsf(out / f"{name}.gsf")
        with np.load(out / f"{name}.npz") as z:
            assert np.array_equal(data, z["height_m"].astype(np.float32))
        assert data.shape == (64, 64) and meta["XReal"] == pytest.approx(10e-6) and meta["ZUnits"] == "m"
        with PILImage.open(out / f"{name}.png") as im:
            assert im.format == "PNG" and im.size[0] > 200
    assert sorted(doc["files"]) == sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    assert f"  wrote {out}/ ({', '.join(doc['files'])})" in proc.stdout.splitlines() and "replaced" not in proc.stdout


def test_out_with_a_slash_is_written_once_and_a_second_run_says_it_replaced_the_first(run_cli, tmp_path):
    out = f"{tmp_path / 'img'}/"
    args = ("image", "yong2009", "--ideal", "--pixels", "16", "--no-plots", "--out", out)
    first = run_cli(*args, check=True)
    assert f"  wrote {tmp_path / 'img'}/ (" in first.stdout and "//" not in first.stdout
    second = run_cli(*args, check=True)
    assert second.stdout.splitlines()[-1] == f"  replaced earlier images in {tmp_path / 'img'}/ (7 files)"
    assert len(json.loads(run_cli(*args, "--json", check=True).stdout)["replaced"]) == 7


@pytest.mark.parametrize("scan, extra", [("spiral", ["--spiral-velocity", "linear"]),
                                         pytest.param("lissajous", [], marks=pytest.mark.slow)])
def test_non_raster_scans_write_one_image(run_cli, tmp_path, scan, extra):
    out = tmp_path / scan
    run_cli("image", "yong2009", "--controller", "none", "--scan", scan, *extra, "--frame-time", "0.64",
            "--pixels", "64", "--no-plots", "--out", out, check=True)
    doc = json.loads((out / "image.json").read_text())
    assert doc["trace_retrace_shift_nm"] is None and doc["loop"] == "open" and doc["rms_height_error_nm"] > 0
    data, _ = gsffile.read_gsf(out / "image.gsf")
    assert data.shape == (64, 64)
    # pixels no sample comes near are NaN (a spiral's corners), never filled: as image.json counts them
    assert np.isfinite(data).mean() == pytest.approx(json.loads((out / "image.json").read_text())["valid_fraction"])


@pytest.mark.slow
def test_feedforward_images_beat_feedback_alone(run_cli, tmp_path, controller_file, model_file):
    docs = {}
    for ff in ("none", "ilc"):
        out = tmp_path / ff
        run_cli("image", "yong2009", "--controller", controller_file, "--feedforward", ff, "--model", model_file,
                "--pixels", "64", "--rate", "100", "--no-plots", "--out", out, check=True)
        docs[ff] = json.loads((out / "image.json").read_text())
    assert docs["ilc"]["feedforward"] == "ilc"
    # the lag of the X loop (hundreds of nm at 100 Hz) is what the learned feedforward removes
    assert docs["ilc"]["distortion_nm"] < 0.25 * docs["none"]["distortion_nm"]
    assert docs["ilc"]["trace_retrace_shift_nm"] < 0.25 * docs["none"]["trace_retrace_shift_nm"]


@pytest.mark.slow
def test_ideal_stage_images_the_sample_within_a_fraction_of_its_height(run_cli, tmp_path):
    out = tmp_path / "ideal"
    run_cli("image", "yong2009", "--ideal", "--sample", "rough:rms=2e-9,corr=400e-9", "--pixels", "64",
            "--no-plots", "--out", out, check=True)
    doc = json.loads((out / "image.json").read_text())
    assert doc["rms_height_error_nm"] < 0.05 * 2.0 and doc["distortion_nm"] < 1.0


@pytest.mark.parametrize("args, match", [
    (["--pixels", "256"], "0.78 samples per pixel"),
    (["--frame-time", "0"], "--frame-time must be a time > 0 s; got 0"),
    (["--frame-time", "-2"], "--frame-time must be a time > 0 s"),
    (["--rate", "0"], "--rate must be a line rate > 0 Hz"),
    (["--sample", "sphere:r=1e-6"], "unknown kind 'sphere'"),
    (["--sample", "grating:pitch=2e-6,depth=1"], "unknown parameter 'depth'"),
    (["--sample", "NAN.npy"], "nan at row 0, column 1"),
    (["--feedforward", "ilc"], "--feedforward ilc needs a closed loop"),
    (["--feedforward", "inversion", "--scan", "spiral"], "--feedforward inversion needs --scan raster"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(capsys, tmp_path, args, match):
    # in-process through the same entry point as `python -m nanoscan` (one subprocess case below)
    np.save(tmp_path / "nan.npy", np.array([[0.0, np.nan], [0.0, 0.0]]))
    args = [a.replace("NAN.npy", f"{tmp_path / 'nan.npy'}:pixel=1e-5") for a in args]
    out = tmp_path / "never"
    rc = main(["image", "yong2009", *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert match in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_bad_input_from_the_shell_exits_2(run_cli, tmp_path):
    proc = run_cli("image", "yong2009", "--pixels", "256", "--out", tmp_path / "never")
    assert proc.returncode == 2 and "0.78 samples per pixel" in proc.stderr and not (tmp_path / "never").exists()


def test_image_shape_is_refused_where_the_raster_curves_inside_its_window(tmp_path):
    """Issue 25 bad input: an image on a raster that is not linear over its pixel window is refused in
    one line naming both lengths; a smoothed raster is imaged; a spiral takes no shape."""
    out = tmp_path / "img"
    base = ["image", "yong2009", "--sample", "grating:pitch=2e-6,height=20e-9", "--pixels", "32", "--out", str(out)]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(base + ["--shape", "rounded", "--rate", "270"])
    assert rc == 2 and not out.exists()
    assert "raster shape 'rounded' at 270 Hz is linear over 5.72 um of X, shorter than its 9.00 um central window" \
        in err.getvalue()
    assert main(base + ["--shape", "smoothed"]) == 0 and (out / "image.json").is_file()
    with contextlib.redirect_stderr(io.StringIO()):
        assert main(base[:-1] + [str(tmp_path / "s"), "--scan", "spiral", "--shape", "smoothed"]) == 2
