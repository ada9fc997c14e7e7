"""Gwyddion Simple Field files: our writer read by independent readers (gsffile, Gwyddion itself)."""
import shutil
import subprocess

import gsffile
import numpy as np
import pytest
from PIL import Image

from nanoscan.errors import FormatError
from nanoscan.image.gsf import MAGIC, encode_gsf, read_gsf, write_gsf

GWYDDION_THUMBNAILER = shutil.which("gwyddion-thumbnailer")


def _png_text_and_pixels(path):
    """Return ({tEXt key: value}, (h, w, 3) uint8 pixels) of a PNG, read by Pillow."""
    with Image.open(path) as im:
        return dict(im.text), np.asarray(im.convert("RGB"))


@pytest.mark.parametrize("title", ["a", "ab", "abc", "abcd", "trace, closed loop"])
def test_header_ends_in_one_to_four_nuls_at_a_multiple_of_four(title):
    blob = encode_gsf(np.zeros((3, 5)), 5e-6, 3e-6, title=title)
    end = blob.index(b"\0")
    start = len(blob) - 4 * 15
    # Gwyddion user guide, GSF: "terminated by one to four NUL bytes, aligning the data start to a multiple of 4"
    assert start % 4 == 0 and 1 <= start - end <= 4 and blob[end:start] == b"\0" * (start - end)
    assert blob.startswith(MAGIC)


@pytest.mark.parametrize("shape", [(1, 1), (3, 7), (64, 128), (129, 65)])
def test_gsffile_reads_back_identical_data_and_sizes(tmp_path, shape):
    rng = np.random.default_rng(sum(shape))
    data = rng.normal(0, 20e-9, shape)
    path = write_gsf(tmp_path / "f.gsf", data, 10e-6, 7.5e-6, title="closed loop trace",
                     x_offset_m=-5e-6, y_offset_m=-3.75e-6)
    got, meta = gsffile.read_gsf(path)
    assert got.shape == shape and got.dtype == np.float32
    assert np.array_equal(got, data.astype("<f4"))
    assert meta["XReal"] == 10e-6 and meta["YReal"] == 7.5e-6
    assert meta["XOffset"] == -5e-6 and meta["YOffset"] == -3.75e-6
    assert (meta["XYUnits"], meta["ZUnits"], meta["Title"]) == ("m", "m", "closed loop trace")


def test_reads_a_file_written_by_gsffile(tmp_path):
    data = np.arange(35, dtype=np.float32).reshape(5, 7) * 1e-9
    gsffile.write_gsf(tmp_path / "g.gsf", data, {"XReal": 7e-6, "YReal": 5e-6, "XYUnits": "m", "ZUnits": "m",
                                                 "Title": "from gsffile", "Instrument": "none"})
    f = read_gsf(tmp_path / "g.gsf")
    assert np.array_equal(f.data, data)
    assert (f.x_real_m, f.y_real_m, f.title, f.z_scale_m) == (7e-6, 5e-6, "from gsffile", 1.0)
    assert f.extra == {"Instrument": "none"}


def test_reader_converts_micrometre_sizes(tmp_path):
    gsffile.write_gsf(tmp_path / "u.gsf", np.zeros((2, 2), np.float32), {"XReal": 4, "YReal": 2, "XYUnits": "um"})
    f = read_gsf(tmp_path / "u.gsf")
    assert f.x_real_m == pytest.approx(4e-6) and f.y_real_m == pytest.approx(2e-6)


def test_reader_rejects_truncated_data_and_bad_magic(tmp_path):
    blob = encode_gsf(np.ones((4, 4)), 1e-6, 1e-6)
    (tmp_path / "t.gsf").write_bytes(blob[:-4])
    with pytest.raises(FormatError, match=r"4 \* XRes \* YRes = 64 bytes; got 60"):
        read_gsf(tmp_path / "t.gsf")
    (tmp_path / "m.gsf").write_bytes(b"Gwyddion Simple Field 2.0\n" + blob[len(MAGIC):])
    with pytest.raises(FormatError, match="not a Gwyddion Simple Field"):
        read_gsf(tmp_path / "m.gsf")


def test_writer_refuses_an_equals_sign_in_the_title():
    with pytest.raises(FormatError, match="Title"):
        encode_gsf(np.ones((2, 2)), 1e-6, 1e-6, title="a=b")


@pytest.mark.skipif(GWYDDION_THUMBNAILER is None,
                    reason="Gwyddion not installed (CI: apt-get install -y gwyddion, for gwyddion-thumbnailer)")
def test_gwyddion_loads_the_file_with_its_sizes_and_data(tmp_path):
    # Gwyddion 2.62 loads the file and renders it at its own size (<= 128 px) with its default
    # grey gradient: pixel = round(255 (z - min) / (max - min)), row 0 at the top.
    rng = np.random.default_rng(7)
    data = rng.normal(0, 5e-9, (24, 40))
    path = write_gsf(tmp_path / "g.gsf", data, 4e-6, 2.4e-6, title="check")
    out = tmp_path / "thumb.png"
    proc = subprocess.run([GWYDDION_THUMBNAILER, "gnome2", "128", str(path), str(out)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    text, px = _png_text_and_pixels(out)
    assert (text["Thumb::Image::Width"], text["Thumb::Image::Height"]) == ("40", "24")
    assert text["Thumb::X-Gwyddion::RealSize"].startswith("4.00\u00d72.40")
    d = data.astype(np.float32).astype(float)
    expect = 255 * (d - d.min()) / (d.max() - d.min())
    assert px.shape == (24, 40, 3)
    assert np.max(np.abs(px[..., 0].astype(float) - expect)) <= 1.0
