"""The learned-signal file: round trip, and refusal (one line) for another rate, range, line count
or controller; through the CLI: --learned reused, refused without writing anything."""
import json

import numpy as np
import pytest

from nanoscan.errors import ConfigError, FormatError
from nanoscan.track import learned as L

SCAN = {"rate_hz": 270.0, "range_m": 1e-5, "lines": 32, "fs_hz": 40e3, "shape": "rounded", "lead_in_samples": 2000,
        "injection": "plant", "controller_sha256": "ab" * 32}


def _signal():
    rng = np.random.default_rng(1)
    return L.LearnedSignal(signal=rng.normal(size=(50, 2)), coef=rng.normal(size=(3, 2)) + 1j, k=np.arange(1, 4),
                           scan=dict(SCAN), history={"iterations": 4})


def test_round_trip_keeps_signal_coefficients_and_scan(tmp_path):
    s = _signal()
    L.save_learned(s, tmp_path / "l.npz")
    back = L.load_learned(tmp_path / "l.npz")
    np.testing.assert_array_equal(back.signal, s.signal)
    np.testing.assert_array_equal(back.coef, s.coef)
    assert back.scan == SCAN and back.history == {"iterations": 4}


@pytest.mark.parametrize("key, value, text", [
    ("rate_hz", 100.0, "rate_hz = 270.0, this scan has rate_hz = 100.0"),
    ("range_m", 5e-6, "range_m = 1e-05, this scan has range_m = 5e-06"),
    ("lines", 256, "lines = 32, this scan has lines = 256"),
    ("controller_sha256", "cd" * 32, "controller = abababababab..., this scan has controller = cdcdcdcdcdcd..."),
])
def test_refused_for_another_scan_in_one_line(key, value, text):
    other = dict(SCAN, **{key: value})
    with pytest.raises(ConfigError, match=text) as exc:
        _signal().check_matches(other, source="l.npz")
    assert "\n" not in str(exc.value)
    _signal().check_matches(dict(SCAN), source="l.npz")


def test_a_scan_file_is_not_a_learned_file(tmp_path):
    p = tmp_path / "x.npz"
    np.savez(p, meta=np.array(json.dumps({"format": "nanoscan.scan/1"})), signal=np.zeros((3, 2)),
             coef_re=np.zeros((0, 2)), coef_im=np.zeros((0, 2)), k=np.zeros(0, int))
    with pytest.raises(FormatError, match="format must be 'nanoscan.learned/1'; got 'nanoscan.scan/1'"):
        L.load_learned(p)


@pytest.mark.slow
def test_cli_learns_reuses_and_refuses(run_cli, tmp_path, yong2009, paper_design):
    from nanoscan.formats import controller_json as controller, lti_json as lti

    ctrl, model = tmp_path / "c.json", tmp_path / "m.json"
    controller.save(paper_design.controller, ctrl)
    lti.save(yong2009.linear(pade_order=6), model)
    learned, out = tmp_path / "l.npz", tmp_path / "s.npz"
    common = ["--controller", ctrl, "--model", model, "--lines", "24", "--shape", "rounded", "--no-plots", "--json"]
    args = ["scan", "yong2009", "--rate", "270", *common]
    p = run_cli(*args, "--feedforward", "ilc", "--iterations", "4", "--learned", learned, "--out", out, check=True)
    doc = json.loads(p.stdout)
    assert doc["feedforward"] == "ilc" and learned.is_file()
    assert len(doc["ilc"]["error_history_nm"]) == doc["ilc"]["iterations"]
    assert set(doc["ilc"]["error_history_nm"][0]) >= {"x", "y"}
    assert {"x_rms_true_nm", "y_line_rms_true_nm", "x_rms_measured_nm"} <= set(doc["metrics_nm"])
    again = json.loads(run_cli(*args, "--feedforward", "ilc", "--learned", learned, "--out", out, check=True).stdout)
    assert again["ilc"]["replayed"] is True
    bad_out = tmp_path / "never.npz"
    p = run_cli("scan", "yong2009", "--rate", "100", *common, "--feedforward", "ilc", "--learned", learned,
                "--out", bad_out)
    assert p.returncode == 2 and not bad_out.exists()
    assert p.stderr.strip().count("\n") == 0 and "rate_hz = 270.0, this scan has rate_hz = 100.0" in p.stderr


def test_cli_feedforward_needs_a_controller_and_a_model(run_cli, tmp_path):
    p = run_cli("scan", "yong2009", "--feedforward", "inversion", "--out", tmp_path / "s.npz", "--no-plots")
    assert p.returncode == 2 and "needs a --controller" in p.stderr and not (tmp_path / "s.npz").exists()


def test_track_scan_replays_a_learned_signal_and_refuses_another_controller(yong2009, paper_design):
    from nanoscan import track
    from nanoscan.track.holding import holding_controller

    model = yong2009.linear(pade_order=6)
    kw = dict(rate_hz=540.0, lines=16, shape="rounded")
    first = track.track_scan(yong2009, paper_design.controller, model, feedforward="ilc", iterations=2, **kw)
    again = track.track_scan(yong2009, paper_design.controller, model, feedforward="ilc", learned=first.learned, **kw)
    assert again.ilc is None
    np.testing.assert_array_equal(again.scan.position, first.scan.position)     # same signal, same seed
    other = holding_controller(model, yong2009.fs_hz)
    with pytest.raises(ConfigError, match="learned for controller = "):
        track.track_scan(yong2009, other, model, feedforward="ilc", learned=first.learned, **kw)
