"""Hostile NPZ inputs (issue 21 items 1-2): every reader refuses them in one line naming the file."""
import json
import zipfile

import numpy as np
import pytest

from nanoscan.errors import FormatError
from nanoscan.formats.files import read_npz
from nanoscan.scan.raster_scan import load_scan
from nanoscan.track.learned import load_learned


def _npz(tmp_path, name="ok.npz", **arrays):
    p = tmp_path / name
    np.savez(p, **(arrays or {"signal": np.zeros((4000, 2)), "meta": np.array(json.dumps({"format": "x"}))}))
    return p


def _hostile(tmp_path, kind):
    p = tmp_path / f"{kind}.npz"
    if kind == "empty":
        p.write_bytes(b"")
    elif kind == "garbage":
        p.write_text("garbage\n")
    elif kind == "csv":
        p.write_text("t,u_x,u_y\n0,1,2\n")
    elif kind == "truncated":
        data = _npz(tmp_path).read_bytes()
        p.write_bytes(data[: len(data) // 2])
    elif kind == "pickled":
        np.savez(p, a=np.array([{"a": 1}], dtype=object))
    elif kind == "corrupt":
        data = bytearray(_npz(tmp_path).read_bytes())
        data[200:260] = b"\xff" * 60
        p.write_bytes(bytes(data))
    return p


KINDS = ["empty", "garbage", "csv", "truncated", "pickled", "corrupt"]
WORDS = {"empty": "is empty", "garbage": "an NPZ archive starts with 'PK'", "csv": "an NPZ archive starts with 'PK'",
         "truncated": "truncated or corrupt", "pickled": "pickled objects", "corrupt": "not a"}


@pytest.mark.parametrize("reader, what", [(load_learned, "learned-signal file"), (load_scan, "scan file")])
@pytest.mark.parametrize("kind", KINDS)
def test_hostile_npz_is_one_line_naming_the_file(tmp_path, reader, what, kind):
    p = _hostile(tmp_path, kind)
    with pytest.raises(FormatError) as info:
        reader(p)
    msg = str(info.value)
    assert "\n" not in msg and str(p) in msg and WORDS[kind] in msg


def test_npz_that_unpacks_beyond_the_limit_is_refused_before_unpacking(tmp_path):
    # A 64 MiB array of zeros deflates to ~64 kB: the limit is checked from the archive's
    # directory (the declared sizes), before any array is read.
    p = tmp_path / "bomb.npz"
    with zipfile.ZipFile(p, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("signal.npy", b"\0" * (64 * 2**20))
    assert p.stat().st_size < 2**20
    with pytest.raises(FormatError, match=r"unpacks to 0.0625 GiB; at most 0.0312 GiB"):
        read_npz(p, "learned-signal file", max_bytes=2**25)


def test_a_sound_archive_reads_back(tmp_path):
    p = _npz(tmp_path, a=np.arange(6.0).reshape(3, 2))
    np.testing.assert_array_equal(read_npz(p)["a"], np.arange(6.0).reshape(3, 2))


def test_missing_npz_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="learned-signal file not found"):
        load_learned(tmp_path / "nope.npz")
