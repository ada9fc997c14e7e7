"""The uncertain plant (robust/lft.py): F_u(P, Delta) against the varied stage's own frequency response."""
import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.robust.design import parse_box
from nanoscan.robust.lft import delay_weight_gap, disk_alpha, uncertain_lft, unmodelled_weight
from nanoscan.robust.vary import vary_stage
from nanoscan.stage.family import random_stage


def _freqs(stage):
    """A log grid to fs/2 plus every mode frequency (where the response is steepest)."""
    modes = [m.freq_hz for m in stage.modes]
    return np.unique(np.concatenate([np.geomspace(1.0, 0.5 * stage.fs_hz, 60), modes, np.multiply(modes, 1.3)]))


def _max_rel_error(stage, box, points):
    lft = uncertain_lft(stage, box)
    f = _freqs(stage)
    worst = 0.0
    for values in points:
        ref = vary_stage(stage, **values).frf(f)     # the oracle: the stage model's closed-form response
        got = lft.frf(f, values)
        worst = max(worst, float(np.max(np.abs(got - ref)) / np.max(np.abs(ref))))
    return worst


def _sample(rng, box, n):
    names = list(box)
    pts = [{k: box[k][int(b)] for k, b in zip(names, bits)}            # every vertex
           for bits in np.ndindex(*(2,) * len(names))]
    pts += [{k: float(rng.uniform(*box[k])) for k in names} for _ in range(n)]
    return pts


@pytest.mark.parametrize("text", ["f1=0.7:1.3,gain=0.9:1.1", "f1=0.8:1.1", "gain_x=0.5:1.5,gain_y=0.95:1.2",
                                  "f1=0.6:1.05,gain_y=0.9:1.4"])
def test_lft_matches_vary_stage_on_yong2009(yong2009, text):
    box = parse_box(text)
    assert _max_rel_error(yong2009, box, _sample(np.random.default_rng(0), box, 12)) < 1e-9


@pytest.mark.parametrize("seed", [0, 3])
def test_lft_matches_vary_stage_on_family_stages(seed):
    stage = random_stage(seed)
    box = parse_box("f1=0.7:1.3,gain=0.9:1.1")
    assert _max_rel_error(stage, box, _sample(np.random.default_rng(seed), box, 8)) < 1e-9


def test_lft_is_exact_outside_the_box_too(yong2009):
    box = parse_box("f1=0.9:1.1,gain=0.9:1.1")      # delta = +-3: an LFT is exact for any delta, not only |delta| <= 1
    pts = [{"f1_scale": 1.3, "gain_x_scale": 0.7, "gain_y_scale": 1.3}, {"f1_scale": 0.7}]
    assert _max_rel_error(yong2009, box, pts) < 1e-9


def test_channels_and_centres(yong2009):
    lft = uncertain_lft(yong2009, parse_box("f1=0.7:1.1,gain_x=0.9:1.3"))
    assert [(b.name, b.size) for b in lft.blocks] == [("f1_scale", 8), ("gain_x_scale", 1)]   # 8 first-mode rows
    f1, gx = lft.blocks
    assert (f1.centre, f1.radius) == pytest.approx((0.9, 0.2)) and (gx.centre, gx.radius) == pytest.approx((1.1, 0.2))
    assert np.all(lft.delta({"f1_scale": 1.1, "gain_x_scale": 0.9}) == pytest.approx([1.0] * 8 + [-1.0]))


def test_refuses_a_parameter_outside_the_lft(yong2009):
    with pytest.raises(ConfigError, match="damping_scale: not in the uncertain plant"):
        uncertain_lft(yong2009, parse_box("damping=0.5:2"))


@pytest.mark.parametrize("rho", [0.0, -0.1, 1.5])
def test_refuses_an_unmodelled_error_outside_its_range(yong2009, rho):
    with pytest.raises(ConfigError, match=r"unmodelled: the relative error must be in \(0, 1\]; got"):
        uncertain_lft(yong2009, {"unmodelled": (0.0, rho)})


@pytest.mark.parametrize("tau_samples", [0.1, 0.5, 2.0, 7.0])
def test_delay_weight_covers_every_delay_in_the_range(tau_samples):
    fs = 40e3
    f = np.geomspace(1.0, 0.5 * fs, 4000)
    tau_r = tau_samples / fs
    assert delay_weight_gap(tau_r, f) >= 0.0
    # independent oracle: |e^{-jw t} - 1| over 201 delays |t| <= tau_r against |W_d(jw)| evaluated by numpy
    t = np.linspace(-tau_r, tau_r, 201)
    err = np.abs(np.exp(-2j * np.pi * f[:, None] * t[None, :]) - 1).max(axis=1)
    s = 2j * np.pi * f
    assert np.all(np.abs(2.2 * tau_r * s / (tau_r * s + 1)) >= err)


def _delay_delta(lft, f, extra_samples, fs):
    """The frequency-wise delta that stands for the delay centre + extra: (e^{-s tau'} - 1) / W_d(s)."""
    b = next(b for b in lft.blocks if b.name == "extra_delay_samples")
    s = 2j * np.pi * f
    tau_r, tau = b.radius / fs, (extra_samples - b.centre) / fs
    return (np.exp(-s * tau) - 1) / (2.2 * tau_r * s / (tau_r * s + 1))


@pytest.mark.parametrize("seed", [None, 2])
def test_delay_block_centre_and_its_exact_delta(yong2009, seed):
    stage = yong2009 if seed is None else random_stage(seed)
    box = {**parse_box("f1=0.8:1.2,delay=0:2"), "unmodelled": (0.0, 0.2)}
    lft = uncertain_lft(stage, box)
    f = _freqs(stage)
    got = lft.frf(f, {"f1_scale": 1.1})                      # complex deltas 0: the centre delay, 1 sample
    ref = vary_stage(stage, f1_scale=1.1, extra_delay_samples=1.0).frf(f)
    assert np.max(np.abs(got - ref)) / np.max(np.abs(ref)) < 1e-9
    for extra in (0.0, 0.3, 2.0):
        dd = _delay_delta(lft, f, extra, stage.fs_hz)
        assert np.max(np.abs(dd)) <= 1.0                     # inside the block's unit ball: the weight covers it
        got = lft.frf(f, {"f1_scale": 0.85}, {"extra_delay_samples": dd})
        ref = vary_stage(stage, f1_scale=0.85, extra_delay_samples=extra).frf(f)
        assert np.max(np.abs(got - ref)) / np.max(np.abs(ref)) < 1e-9


def test_unmodelled_block_is_the_multiplicative_input_error(yong2009):
    box = {**parse_box("gain=0.9:1.1"), "unmodelled": (0.0, 0.3)}
    lft = uncertain_lft(yong2009, box)
    f = _freqs(yong2009)
    num, den = unmodelled_weight(yong2009, 0.3)
    wm = np.polyval(num, 2j * np.pi * f) / np.polyval(den, 2j * np.pi * f)
    assert abs(wm[0]) == pytest.approx(0.03, rel=1e-3) and abs(wm[-1]) > 0.29      # rho/10 at DC, rho high up
    d = 0.6 - 0.7j
    got = lft.frf(f, {"gain_x_scale": 1.05}, {"unmodelled": d})
    ref = vary_stage(yong2009, gain_x_scale=1.05).frf(f) * (1 + wm * d)[:, None, None]   # u_eff = (1 + W_m d) u
    assert np.max(np.abs(got - ref)) / np.max(np.abs(ref)) < 1e-9
    assert [(b.name, b.kind) for b in lft.blocks][-1] == ("unmodelled", "complex")


def test_disk_block_is_the_symmetric_disk_of_its_gain_margin(yong2009):
    # u_eff = f u, f = (1 + alpha d / 2) / (1 - alpha d / 2): d = +1, -1 give the gains 10^(+-DB/20) exactly,
    # d on the unit circle the disk's edge; the LFT against the varied stage times f (the same d on both axes).
    box = {**parse_box("f1=0.8:1.2"), "disk_margin_db": (0.0, 3.0)}
    lft = uncertain_lft(yong2009, box)
    assert disk_alpha(3.0) == pytest.approx(0.3420, abs=1e-4)
    f = _freqs(yong2009)
    a = disk_alpha(3.0)
    for d, gain in ((1.0, 10 ** (3 / 20)), (-1.0, 10 ** (-3 / 20)), (0.6 - 0.7j, None), (np.exp(1.2j), None)):
        fac = (1 + a * d / 2) / (1 - a * d / 2)
        if gain is not None:
            assert fac == pytest.approx(gain, rel=1e-12)
        got = lft.frf(f, {"f1_scale": 0.9}, {"disk_margin_db": d})
        ref = vary_stage(yong2009, f1_scale=0.9).frf(f) * fac
        assert np.max(np.abs(got - ref)) / np.max(np.abs(ref)) < 1e-9
    assert [(b.name, b.kind, b.size) for b in lft.blocks][-1] == ("disk_margin_db", "complex", 2)


@pytest.mark.parametrize("db", [0.0, -1.0, 25.0])
def test_refuses_a_disk_margin_outside_its_range(yong2009, db):
    with pytest.raises(ConfigError, match=r"disk: the gain margin must be in \(0, 20\] dB; got"):
        uncertain_lft(yong2009, {"disk_margin_db": (0.0, db)})
