"""Bad input to the identification commands: one line naming the problem and the value, exit 2,
nothing written (issue 15 items 6, 7 and the any-stage "Bad input" list of issue 11)."""
import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.formats import FRF, write_frf_csv
from nanoscan.ident import check_model, estimate_frf, identify
from nanoscan.ident.modal import ModalModel

FS = 40000.0


def write_log(path, t, u, v):
    with open(path, "w") as fh:
        fh.write("t,u_x,u_y,v_x,v_y\n")
        for row in np.column_stack([t, u, v]):
            fh.write(",".join(f"{x:.17g}" for x in row) + "\n")


def one_line_exit_2(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def test_frf_from_logs_refuses_outputs_that_never_move(run_cli, tmp_path):
    rng = np.random.default_rng(0)
    n = 4096
    log = tmp_path / "log.csv"
    write_log(log, np.arange(n) / FS, rng.normal(size=(n, 2)), np.zeros((n, 2)))
    out = tmp_path / "frf.csv"
    one_line_exit_2(run_cli("frf-from-logs", log, "--out", out), "output v_x is constant (0 V)", "4096 samples")
    assert not out.exists()


@pytest.mark.parametrize("rows", [1, 10, 63])
def test_frf_from_logs_names_the_minimum_record_length(run_cli, tmp_path, rows):
    rng = np.random.default_rng(1)
    log = tmp_path / "log.csv"
    u = rng.normal(size=(rows, 2))
    write_log(log, np.arange(rows) / FS, u, u @ [[1.0, 0.1], [0.2, 1.0]])
    out = tmp_path / "frf.csv"
    one_line_exit_2(run_cli("frf-from-logs", log, "--out", out), f"has {rows} samples", "at least 64")
    assert not out.exists()


def test_a_64_sample_log_is_estimated_with_short_segments():
    rng = np.random.default_rng(2)
    u = rng.normal(size=(64, 2))
    frf = estimate_frf(u=u, v=u @ np.array([[1.0, 0.0], [0.0, 2.0]]).T, fs_hz=FS, mode="mimo")
    assert frf.meta["nperseg"] == 32 and frf.meta["fs_hz"] == FS
    np.testing.assert_allclose(frf.G, np.broadcast_to(np.diag([1.0, 2.0]), frf.G.shape), atol=1e-9)


def yong_frf(stage, f, coh=None):
    return FRF(f, stage.frf(f), coherence=coh)


def test_identify_refuses_coherence_weights_when_all_coherence_is_zero(run_cli, tmp_path, yong2009):
    f = np.arange(10, 10000, 9.765625)
    frf = yong_frf(yong2009, f, coh=np.zeros((f.size, 2, 2)))
    with pytest.raises(ConfigError, match="coherence is below 0.001 at every point"):
        identify(frf, order=18, weight="coherence")
    path = tmp_path / "frf.csv"
    write_frf_csv(path, frf)
    out = tmp_path / "m.json"
    one_line_exit_2(run_cli("identify", path, "--weight", "coherence", "--out", out, "--no-plots"),
                    "weight='coherence'", "largest 0")
    assert not out.exists()


def test_identify_refuses_to_overwrite_its_input(run_cli, tmp_path, yong2009):
    path = tmp_path / "f.csv"
    write_frf_csv(path, yong_frf(yong2009, np.arange(10, 10000, 9.765625)))
    before = path.read_bytes()
    one_line_exit_2(run_cli("identify", path, "--out", path), "is also an input")
    assert path.read_bytes() == before


def test_identify_refuses_an_frf_without_a_resonance_in_its_band(run_cli, tmp_path, yong2009):
    # yong2009's first modes are at 2682 / 2713 Hz: a 10 Hz - 1 kHz measurement holds none.
    path = tmp_path / "f.csv"
    write_frf_csv(path, yong_frf(yong2009, np.arange(10, 1000, 2.44140625)))
    out = tmp_path / "m.json"
    one_line_exit_2(run_cli("identify", path, "--out", out), "no resonance of G_xx in its band [10, 998.77] Hz")
    assert not out.exists()


def test_identify_refuses_a_first_resonance_above_a_quarter_of_the_sample_rate(run_cli, tmp_path, yong2009):
    path = tmp_path / "f.csv"
    # The sample rate comes from the FRF's own comment, as measure-frf and frf-from-logs write it.
    write_frf_csv(path, yong_frf(yong2009, np.arange(10, 10000, 4.8828125)), comments=["fs_hz: 8000.0"])
    out = tmp_path / "m.json"
    one_line_exit_2(run_cli("identify", path, "--order", "18", "--out", out, "--no-plots"),
                    "first resonance of G_xx at 2682", "above fs/4 = 2000 Hz")
    assert not out.exists()
    # Given on the command line, the loop's rate wins over the file's.
    proc = run_cli("identify", path, "--order", "18", "--out", out, "--no-plots", "--fs-hz", "40000")
    assert proc.returncode == 0, proc.stderr


def test_identify_refuses_a_model_that_stays_unstable_after_reflection(run_cli, tmp_path, yong2009):
    # An integrating response (a pole at 0 Hz in every direct channel) cannot be reflected
    # into a stable one: the identified pole sits on the imaginary axis.
    f = np.linspace(10, 8000, 800)
    G = yong2009.frf(f) + (2 * np.pi * 50 / (2j * np.pi * f))[:, None, None] * np.eye(2)
    path = tmp_path / "f.csv"
    write_frf_csv(path, FRF(f, G))
    out = tmp_path / "m.json"
    one_line_exit_2(run_cli("identify", path, "--out", out, "--no-plots"),
                    "not stable after reflection", "rad/s")
    assert not out.exists()


def test_check_model_names_a_pole_on_the_imaginary_axis():
    md = ModalModel(np.array([0.0 + 1.0j, -0.01 + 0.5j]), np.ones((2, 2), complex), np.ones((2, 2), complex),
                    np.zeros(0), np.zeros((2, 0)), np.zeros((0, 2)), np.zeros((2, 2)), 2 * np.pi * 1000)
    with pytest.raises(ConfigError, match=r"pole at 1000 Hz has real part 0 rad/s"):
        check_model(md, 10.0, 5000.0)


def test_auto_order_without_refinement_runs(yong2009):
    # order="auto" with refine=False compared the string 'auto' with an int (TypeError) before.
    res = identify(yong_frf(yong2009, np.arange(10, 10000, 9.765625)), refine=False)
    assert not res.refined and res.order >= 12


def test_estimate_refuses_values_whose_spectra_overflow():
    # Found by tests/test_ident_readers_property.py: 1e300 V samples made numpy's SVD fail
    # ("SVD did not converge") inside the matrix H1 estimate.
    u = np.full((256, 2), 1e300)
    u[::2] *= -1.0
    with pytest.raises(ConfigError, match=r"within \+-1e\+100 V .*got 1e\+300"):
        estimate_frf(FS, u, u)
