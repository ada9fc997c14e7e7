"""The uncertain plant (robust/lft.py): F_u(P, Delta) against the varied stage's own frequency response."""
import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.robust.design import parse_box
from nanoscan.robust.lft import uncertain_lft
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


@pytest.mark.parametrize("text, match", [("damping=0.5:2", "damping_scale: not in the uncertain plant"),
                                         ("delay=0:1", "extra_delay_samples: not in the uncertain plant")])
def test_refuses_a_parameter_outside_the_lft(yong2009, text, match):
    with pytest.raises(ConfigError, match=match):
        uncertain_lft(yong2009, parse_box(text))
