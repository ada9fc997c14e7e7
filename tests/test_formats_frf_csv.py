"""The FRF CSV format: round trips in both forms, and the reader's errors naming the line."""
import numpy as np
import pytest

from nanoscan.errors import FormatError
from nanoscan.formats.frf_csv import FRF, read_frf_csv, write_frf_csv


def _frf(coh=True):
    f = np.geomspace(10, 1e4, 50)
    rng = np.random.default_rng(1)
    G = rng.normal(size=(50, 2, 2)) + 1j * rng.normal(size=(50, 2, 2))
    c = rng.uniform(0, 1, size=(50, 2, 2)) if coh else None
    return FRF(freq_hz=f, G=G, coherence=c)


@pytest.mark.parametrize("form", ["reim", "dbdeg"])
def test_round_trip(tmp_path, form):
    frf = _frf()
    p = tmp_path / "f.csv"
    write_frf_csv(p, frf, form=form)
    back = read_frf_csv(p)
    assert np.allclose(back.freq_hz, frf.freq_hz, rtol=1e-15)
    assert np.allclose(back.G, frf.G, rtol=1e-12, atol=0)
    assert np.allclose(back.coherence, frf.coherence)


def test_round_trip_without_coherence(tmp_path):
    frf = _frf(coh=False)
    write_frf_csv(tmp_path / "f.csv", frf)
    assert read_frf_csv(tmp_path / "f.csv").coherence is None


def _write(tmp_path, text):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    return p


HDR = "freq_hz,G_xx_re,G_xx_im,G_xy_re,G_xy_im,G_yx_re,G_yx_im,G_yy_re,G_yy_im\n"


@pytest.mark.parametrize("body,match", [
    (HDR + "10,1,0,0,0,0,0,1,0\n10,1,0,0,0,0,0,1,0\n", r"bad\.csv:3: freq_hz must increase strictly"),
    (HDR + "10,1,0,0,0,0,0,1,0\n20,nan,0,0,0,0,0,1,0\n", r"bad\.csv:3: NaN or inf"),
    (HDR + "10,1,0,0,0,0,0,1,0\n20,1,0,0,0,0,0,1\n", r"bad\.csv:3: expected 9 values, got 8"),
    ("freq_hz,G_xx_re,G_xx_im,G_xy_re,G_xy_im,G_yx_re,G_yx_im\n10,1,0,0,0,0,0\n", r"missing channel yy"),
    ("# c\n" + HDR + "10,1,0,0,0,0,0,1,x\n", r"bad\.csv:3: not a number: 'x'"),
    ("f,G\n1,2\n", r"first column must be 'freq_hz'"),
    (HDR, r"no data rows"),
    (HDR.strip() + ",coh_xx\n10,1,0,0,0,0,0,1,0,0.5\n", r"missing coh_xy"),
])
def test_reader_rejects_bad_files_naming_the_line(tmp_path, body, match):
    with pytest.raises(FormatError, match=match):
        read_frf_csv(_write(tmp_path, body))


def test_comments_are_skipped_and_db_deg_form_is_read(tmp_path):
    text = ("# a comment\nfreq_hz,G_xx_db,G_xx_deg,G_xy_db,G_xy_deg,G_yx_db,G_yx_deg,G_yy_db,G_yy_deg\n"
            "# another\n100,20,-90,0,0,0,0,-6.0206,180\n200,0,0,0,0,0,0,0,0\n")
    frf = read_frf_csv(_write(tmp_path, text))
    assert frf.G[0, 0, 0] == pytest.approx(-10j, abs=1e-12)
    assert frf.G[0, 1, 1] == pytest.approx(-0.5, rel=1e-4)


def test_write_is_atomic_on_failure(tmp_path):
    p = tmp_path / "f.csv"
    p.write_text("old")
    bad = FRF(freq_hz=[1.0], G=np.zeros((1, 2, 2)))
    with pytest.raises(FormatError):
        write_frf_csv(p, bad, form="dbdeg")
    assert p.read_text() == "old"
    assert list(tmp_path.iterdir()) == [p]


# -- issue 15 items 3 and 7 -----------------------------------------------------------------

def test_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbf" + (HDR + "10,1,0,0,0,0,0,1,0\n20,2,0,0,0,0,0,1,0\n").encode())
    frf = read_frf_csv(p)
    assert frf.freq_hz.tolist() == [10.0, 20.0] and frf.G[1, 0, 0] == 2.0


def test_non_utf8_file_names_the_file(tmp_path):
    p = tmp_path / "latin.csv"
    p.write_bytes(("# mesur\u00e9\n" + HDR + "10,1,0,0,0,0,0,1,0\n").encode("latin-1"))
    with pytest.raises(FormatError, match=r"FRF file .*latin\.csv: not UTF-8 text \(byte 0xe9"):
        read_frf_csv(p)


def test_unreadable_file_names_the_file(tmp_path, monkeypatch):
    p = _write(tmp_path, HDR + "10,1,0,0,0,0,0,1,0\n")

    def deny(self):
        raise PermissionError(13, "Permission denied", str(self))
    monkeypatch.setattr(type(p), "read_bytes", deny)
    with pytest.raises(FormatError, match=r"bad\.csv: permission denied"):
        read_frf_csv(p)


def test_one_row_is_refused_naming_the_file(tmp_path):
    """Issue 15 item 7: a one-row FRF reached identify, which blamed fmin=10.0, fmax=10.0."""
    with pytest.raises(FormatError, match=r"bad\.csv:2: an FRF needs at least 2 frequency points; got 1 data row"):
        read_frf_csv(_write(tmp_path, HDR + "10,1,0,0,0,0,0,1,0\n"))


def test_db_overflow_names_line_and_column(tmp_path):
    hdr = "freq_hz,G_xx_db,G_xx_deg,G_xy_db,G_xy_deg,G_yx_db,G_yx_deg,G_yy_db,G_yy_deg\n"
    with pytest.raises(FormatError, match=r"bad\.csv:3: G_xy_db must be in \[-6000, 6000\] dB; got 1e\+308"):
        read_frf_csv(_write(tmp_path, hdr + "10,0,0,0,0,0,0,0,0\n20,0,0,1e308,0,0,0,0,0\n"))


def test_huge_re_im_values_are_kept_exactly(tmp_path):
    frf = read_frf_csv(_write(tmp_path, HDR + "10,1e308,0,0,0,0,0,1,0\n20,1,-1e308,0,0,0,0,1,0\n"))
    assert frf.G[0, 0, 0] == 1e308 and frf.G[1, 0, 0] == 1 - 1e308j


def test_not_a_number_names_the_column(tmp_path):
    with pytest.raises(FormatError, match=r"bad\.csv:2: not a number: 'abc' \(column G_yx_im\)"):
        read_frf_csv(_write(tmp_path, HDR + "10,1,0,0,0,0,abc,1,0\n"))
