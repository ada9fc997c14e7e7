"""FRFs and logs from MATLAB .mat files (issue 11 item 3), written by scipy.io.savemat."""
import base64
import os
import signal
import json

import numpy as np
import pytest
import scipy.io

from nanoscan.errors import FormatError
from nanoscan.formats import FRF, read_frf_csv, write_frf_csv
from nanoscan.ident import read_frf, read_log
from nanoscan.ident.matfiles import read_frf_mat, read_log_mat

FS = 20000.0


@pytest.fixture(scope="module")
def frf(yong2009):
    f = np.arange(10, 10000, 9.765625)
    rng = np.random.default_rng(3)
    return FRF(f, yong2009.frf(f), coherence=rng.uniform(0.5, 1.0, size=(f.size, 2, 2)))


@pytest.mark.parametrize("layout", ["K22", "22K"])
def test_frf_mat_reads_what_savemat_wrote_in_both_layouts(tmp_path, frf, layout):
    G = frf.G if layout == "K22" else np.transpose(frf.G, (1, 2, 0))      # MATLAB frd: ny x nu x nf
    C = frf.coherence if layout == "K22" else np.transpose(frf.coherence, (1, 2, 0))
    path = tmp_path / "frf.mat"
    scipy.io.savemat(path, {"f": frf.freq_hz[:, None], "H": G, "C": C, "fs_hz": 40000.0})
    got = read_frf_mat(path, freq="f", frf="H", coherence="C")
    np.testing.assert_array_equal(got.freq_hz, frf.freq_hz)
    np.testing.assert_array_equal(got.G, frf.G)
    np.testing.assert_array_equal(got.coherence, frf.coherence)
    assert got.meta["fs_hz"] == 40000.0 and got.meta["format"] == "mat"


def test_frf_mat_default_names_and_optional_coherence(tmp_path, frf):
    path = tmp_path / "frf.MAT"
    scipy.io.savemat(path, {"freq_hz": frf.freq_hz, "G": frf.G})
    got = read_frf(path)
    assert got.coherence is None
    np.testing.assert_array_equal(got.G, frf.G)
    with pytest.raises(FormatError, match=r"no variable 'coh' \(has: G, freq_hz\)"):
        read_frf(path, mat_names={"coherence": "coh"})


def test_identify_gives_the_same_model_from_mat_as_from_csv(run_cli, tmp_path, frf):
    csv = tmp_path / "frf.csv"
    write_frf_csv(csv, frf)
    mat = tmp_path / "frf.mat"
    scipy.io.savemat(mat, {"w": frf.freq_hz, "Gm": np.transpose(frf.G, (1, 2, 0)),
                           "cm": np.transpose(frf.coherence, (1, 2, 0))})
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for src, out, extra in ((csv, a, []), (mat, b, ["--mat-freq", "w", "--mat-frf", "Gm", "--mat-coherence", "cm"])):
        proc = run_cli("identify", src, "--order", "18", "--weight", "coherence", "--no-plots", "--out", out, *extra)
        assert proc.returncode == 0, proc.stderr
    ma, mb = (json.loads(p.read_text())["meta"] for p in (a, b))
    # The CSV stores repr() of every float, so both routes see the same numbers.
    np.testing.assert_allclose(mb["poles_hz"], ma["poles_hz"], rtol=1e-9)
    assert mb["weight"] == "coherence" and mb["source"].endswith("frf.mat")


def _log(n=2**14, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 2))
    v = np.column_stack([0.5 * u[:, 0] - 0.1 * u[:, 1], 2.0 * np.roll(u[:, 1], 2)])
    return np.arange(n) / FS, u, v


@pytest.mark.parametrize("transpose", [False, True])
def test_log_mat_reads_what_savemat_wrote(tmp_path, transpose):
    t, u, v = _log(1000)
    path = tmp_path / "log.mat"
    scipy.io.savemat(path, {"time": t, "U": u.T if transpose else u, "V": v.T if transpose else v})
    tt, uu, vv = read_log_mat(path, t="time", u="U", v="V")
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_array_equal(uu, u)
    np.testing.assert_array_equal(vv, v)


def test_frf_from_logs_mat_matches_the_csv_route_and_the_known_system(run_cli, tmp_path):
    t, u, v = _log()
    mat = tmp_path / "log.mat"
    scipy.io.savemat(mat, {"t": t, "u": u, "v": v})
    csv = tmp_path / "log.csv"
    with csv.open("w") as fh:
        fh.write("t,u_x,u_y,v_x,v_y\n")
        for row in np.column_stack([t, u, v]):
            fh.write(",".join(repr(float(x)) for x in row) + "\n")
    outs = []
    for src in (mat, csv):
        out = tmp_path / f"{src.suffix[1:]}_frf.csv"
        proc = run_cli("frf-from-logs", src, "--out", out, "--mode", "mimo")
        assert proc.returncode == 0, proc.stderr
        outs.append(read_frf_csv(out))
    np.testing.assert_array_equal(outs[0].G, outs[1].G)
    f = outs[0].freq_hz
    G = outs[0].G
    np.testing.assert_allclose(G[:, 0, 0], 0.5, atol=1e-9)
    np.testing.assert_allclose(G[:, 1, 1], 2.0 * np.exp(-2j * np.pi * f * 2 / FS), atol=0.05)


def test_log_mat_default_names_via_read_log(tmp_path):
    t, u, v = _log(200)
    path = tmp_path / "x.mat"
    scipy.io.savemat(path, {"t": t, "u": u, "v": v})
    tt, uu, vv = read_log(path)
    np.testing.assert_array_equal(vv, v)


@pytest.mark.parametrize("content, match", [
    ({"freq_hz": np.arange(1.0, 5.0), "G": np.ones((3, 2, 2))}, r"variable 'G' must be 4 x 2 x 2 or 2 x 2 x 4.*got 3 x 2 x 2"),
    ({"freq_hz": np.ones((2, 3)), "G": np.ones((6, 2, 2))}, r"variable 'freq_hz' must be a vector; got shape \(2, 3\)"),
    ({"freq_hz": np.arange(1.0, 5.0), "G": np.array([[1, 2]], dtype=object)}, r"variable 'G' must be a numeric array"),
    ({"freq_hz": np.arange(1.0, 5.0) * 1j, "G": np.ones((4, 2, 2))}, r"variable 'freq_hz' must be real"),
    ({"freq_hz": np.array([1.0, np.nan, 3, 4]), "G": np.ones((4, 2, 2))}, r"variable 'freq_hz' holds NaN or inf"),
    ({"freq_hz": np.array([3.0, 2, 1, 4]), "G": np.ones((4, 2, 2))}, r"frf.mat: freq_hz must be strictly increasing"),
    ({"freq_hz": "abc", "G": np.ones((4, 2, 2))}, r"variable 'freq_hz' must be a numeric array"),
    ({"f": np.arange(1.0, 5.0)}, r"no variable 'freq_hz' \(has: f\)"),
])
def test_frf_mat_refuses_bad_variables_in_one_line(tmp_path, content, match):
    path = tmp_path / "frf.mat"
    scipy.io.savemat(path, content)
    with pytest.raises(FormatError, match=match) as info:
        read_frf_mat(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("data, match", [
    (b"", r"not a readable MATLAB .mat file"),
    (b"freq_hz,G_xx_re\n1,2\n", r"not a readable MATLAB .mat file"),
    (b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: x HDF5 schema 1.00 ." + b"\0" * 80, r"v7.3 \(HDF5\)"),
])
def test_mat_readers_refuse_files_that_are_not_mat_files(tmp_path, data, match):
    path = tmp_path / "bad.mat"
    path.write_bytes(data)
    for reader in (read_frf_mat, read_log_mat):
        with pytest.raises(FormatError, match=match):
            reader(path)
    with pytest.raises(FileNotFoundError, match="not found"):
        read_frf_mat(tmp_path / "missing.mat")


# A 704-byte file (savemat output with flipped bytes) on which scipy 1.17's compiled reader
# crashes the interpreter (SIGSEGV/SIGBUS); found by tests/test_ident_readers_property.py.
CRASHING_MAT = "TUFUTEFCIDUuMCBNQVQtZmlsZSBQbGF0Zm9ybTogcG9zaXgsIENyZWF0ZWQgb246IFdlZCBEZWMgMTYgMDc6MDU6MzWbMjAyNgAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAADMAAAAAAAAAADCLAAAAAAAAAAAAAAAAAAABSU0OAAAAQAAAAAYAAAAIAAAABgAAAAAAAAAFAAAACAAAAAEAAAABAAAAAQAAAAcAAABmcmVxX2h6AAkAAAAIAAAAmTHKQllYbyYOAAAAYAEAAAYAAAAIAAAACgAAAAAAAAAFAAAADAAAACUAAAACAAAAAgAATAAAAAABAAEARwAAAAMGAAAoAQAAAQAAAAAAAAAAAAEAAAAAAAAAAAD//wAAAAAAAAAAAAAAAAAAAQAAAP//AAD//wEAAAABAAAA//8AAAAAAAAAAAAAAAAAAAAAAAAAAAEAAAAAAAAAAAAAAAEA//8AAAAAAQAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAQABAAAAAAAAAAAA/////wAAAAAAAAAAAgAAAAAAAAAAAP//AAAAAAAAAAAAAP3/AAD//wEAAAD//wAAAAAAAAAAAQAAAAEAAAABAAAAAAAAAAAAAAAAAAEA//8AAAAAAAAAAP//AAAAAAAAAQAAAAEAAQAAAP//AQBaAP///v8AAAAAAAABAAEAAAD//wAAAAAAAAAA//8BAAAAAAABAAAAAAABAAEAAAAAAAAA/v8OAAAAiAAAAAYAAAAIAAAABggAAAAAAAAFAAAACAAAAAIAAAACAAAAAQAAAAkAAABjb2hlcmVuY2UAAAAAAAAACQAAACAAAABE0oou5JFvgbiUMblXKpoBHMrqzCc6j4GRXOfI+4uagQkAAAAgAAAASqfnizxI3r+Q97uCvQEBQA4KximNCdY/uwg2IEndbr8="


def test_a_file_that_crashes_scipys_reader_is_refused_in_one_line(tmp_path):
    # whether scipy crashes on it or raises depends on the memory it reads past (undefined
    # behaviour): either way the outcome is one FormatError line naming the file
    path = tmp_path / "crash.mat"
    path.write_bytes(base64.b64decode(CRASHING_MAT))
    with pytest.raises(FormatError, match=r"crash.mat: not a readable MATLAB .mat file \(") as err:
        read_frf_mat(path)
    assert "\n" not in str(err.value)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the parse runs in-process without os.fork")
def test_a_crash_of_the_parser_becomes_a_one_line_refusal(tmp_path, monkeypatch):
    import nanoscan.ident.matfiles as mf

    def crash(_data):
        os.kill(os.getpid(), signal.SIGSEGV)

    monkeypatch.setattr(mf, "_parse", crash)   # the forked child inherits the patched parser
    path = tmp_path / "any.mat"
    path.write_bytes(base64.b64decode(CRASHING_MAT))
    with pytest.raises(FormatError, match=r"any.mat: not a readable MATLAB .mat file \(scipy's reader crashed"):
        read_frf_mat(path)
