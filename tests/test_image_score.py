"""Issue 25: images scored against the sample itself (NCC of the registered image), invalid pixels NaN,
the lag-compensated sensor placement of Lissajous and spiral scans, and coverage refused in one line."""
import dataclasses

import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.image import figures_of_merit, form_images, grating, ideal_acquisition, make_trajectory, read_gsf, write_gsf
from nanoscan.image.form import Image, ideal_image, pixel_centres
from nanoscan.image.merit import ncc, rank
from nanoscan.image.imaging_run import check_coverage, run_image

R, N = 10e-6, 64


@pytest.fixture(scope="module")
def pillars():
    return grating(2e-6, 0.5, 20e-9, "xy", 1.5 * R, R / 1024)


def _image(h, valid=None):
    c = pixel_centres(R, N)
    return Image(h, c, c.copy(), "image", np.ones(h.shape, bool) if valid is None else valid, "reference")


def test_ncc_matches_numpy_corrcoef():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=500), rng.normal(size=500)
    b = a + 0.5 * b
    assert ncc(a, b) == pytest.approx(np.corrcoef(a, b)[0, 1], rel=1e-12)


def test_a_shifted_clean_image_ranks_above_a_checkerboard_corrupted_one(pillars):
    """The Lissajous failure of issue 25: half the pixels at in-between heights. A clean image
    displaced by 300 nm (a lateral error the registration takes out) must rank better."""
    ideal = ideal_image(pillars, R, N)
    c = ideal.x_m
    shifted = _image(pillars.height_at(c[None, :] + 300e-9, c[:, None] + 0.0))
    j, i = np.indices((N, N))
    board = ideal.height_m.copy()
    odd = (i + j) % 2 == 1
    board[odd] = 0.5 * (board[odd] + np.mean(board))          # 50 % of pixels pulled to the middle height
    checker = _image(board)
    w = 0.9 * R
    fom = {"shifted": figures_of_merit(shifted, pillars, w), "checker": figures_of_merit(checker, pillars, w)}
    assert fom["shifted"].ncc > 0.97 > fom["checker"].ncc
    assert rank(fom) == ["shifted", "checker"]
    # the height error alone ranks them the other way: that is why the score is against the registered sample
    assert fom["shifted"].rms_height_error_m > fom["checker"].rms_height_error_m


def test_invalid_pixels_are_nan_in_npz_and_gsf(tmp_path, pillars):
    traj = make_trajectory("spiral-cav", 0.64, N, R, 40000.0)
    im = form_images(ideal_acquisition(traj, pillars))["image"]
    # the corners outside the spiral's disc: no sample within a pixel, so NaN, never filled
    assert not im.valid[0, 0] and np.isnan(im.height_m[0, 0]) and np.isnan(im.height_m[~im.valid]).all()
    assert np.isfinite(im.height_m[im.valid]).all()
    assert 0.70 < im.valid_fraction < np.pi / 4 + 0.05              # the disc is pi/4 of the square
    path = write_gsf(tmp_path / "s.gsf", im.height_m, *im.size_m)
    back = read_gsf(path)
    assert np.array_equal(np.isnan(back.data), ~im.valid)
    gsffile = pytest.importorskip("gsffile")                        # an independent reader
    data, _ = gsffile.read_gsf(path)
    assert np.array_equal(np.isnan(data), ~im.valid)


def test_lissajous_sensor_placement_is_lag_compensated(pillars):
    """A lag in the reading (here imposed: the reading is the true path 75 us late) displaces the
    raw sensor image by speed x lag along the path; compensated it is the ideal image again."""
    traj = make_trajectory("lissajous", 0.64, N, R, 40000.0)
    acq = ideal_acquisition(traj, pillars)
    lag = 75e-6
    k = int(round(lag * traj.fs_hz))
    late = np.vstack([np.repeat(acq.measured_m[:1], k, axis=0), acq.measured_m[:-k]])
    raw = dataclasses.replace(acq, measured_m=late)
    comp = dataclasses.replace(acq, measured_m=late, sensor_lag_s=(k / traj.fs_hz, k / traj.fs_hz))
    w = traj.window_m
    f_ref = figures_of_merit(form_images(acq, "sensor")["image"], pillars, w)
    f_raw = figures_of_merit(form_images(raw, "sensor")["image"], pillars, w)
    f_comp = figures_of_merit(form_images(comp, "sensor")["image"], pillars, w)
    assert f_comp.ncc == pytest.approx(f_ref.ncc, abs=1e-6)
    assert f_raw.ncc < f_comp.ncc - 0.02


def test_an_image_its_samples_do_not_cover_is_refused_in_one_line(pillars, tmp_path):
    valid = np.zeros((N, N), bool)
    valid[: N // 3] = True
    im = _image(np.where(valid, 0.0, np.nan), valid)
    traj = make_trajectory("spiral-cav", 0.64, N, R, 40000.0)
    with pytest.raises(ConfigError, match=r"^the spiral-cav scan's samples cover 32\.8% of the image's 4096 "
                                          r"pixels .* below the 50% an image needs") as exc:
        check_coverage({"image": im}, traj)
    assert "\n" not in str(exc.value)


def test_image_json_keys_of_issue_25(pillars):
    traj = make_trajectory("lissajous", 0.64, N, R, 40000.0)
    run = run_image(None, None, traj, grating(2e-6, 0.5, 20e-9, "x", 1.5 * R, R / 1024), ideal=True)
    doc = run.summary_nm()
    assert doc["valid_fraction"] == pytest.approx(1.0) and doc["ncc_registered"] > 0.9
    assert doc["pitch_m"] == pytest.approx(2e-6, rel=1e-3) and 0 < doc["pitch_sigma_m"] < 2e-8
    assert doc["ranking"] == ["image"]
