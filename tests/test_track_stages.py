"""Feedforward and ILC on random stages (not only yong2009): modes, damping, gains and the sensor
chain drawn at random around the preset; the exact linear model as the model, a low-gain holding
loop (checked stable on the discrete closed loop) as the feedback."""
import tomllib

import numpy as np
import pytest

from nanoscan import track
from nanoscan.sim.loop import controller_ss, spectral_radius
from nanoscan.stage.loader import dumps, parse_stage
from nanoscan.track.holding import holding_controller


def _random_stage(base, rng):
    doc = tomllib.loads(dumps(base))
    f_scale = rng.uniform(0.6, 1.6)
    for mode in doc["modes"]:
        mode["freq_hz"] *= f_scale
        mode["damping"] *= rng.uniform(0.5, 2.0)
        g = rng.uniform(0.7, 1.3)
        for key in ("gain_xx", "gain_xy", "gain_yx", "gain_yy"):
            mode[key] *= g
    for ax in ("x", "y"):
        sen = doc["axes"][ax]["sensor"]
        sen["delay_s"] = float(rng.choice([25e-6, 50e-6, 75e-6]))
        sen["lowpass_hz"] = rng.uniform(6e3, 12e3)
    doc["name"] = f"random_{int(f_scale * 100)}"
    return parse_stage(doc, source="random stage (test)")


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_ilc_on_a_random_stage_learns_from_the_sensor_and_beats_the_inverse(yong2009, seed):
    rng = np.random.default_rng(seed)
    stage = _random_stage(yong2009, rng)
    model = stage.linear(pade_order=6)
    ctrl = holding_controller(model, stage.fs_hz, crossover_hz=30.0)
    assert spectral_radius(stage, controller_ss(ctrl)) < 1.0
    f1 = min(m.freq_hz for m in stage.modes)
    rate = round(0.05 * f1)
    kw = dict(rate_hz=rate, lines=32, range_m=8e-6, shape="rounded", seed=seed)
    none = track.track_scan(stage, ctrl, model, feedforward="none", **kw)
    inv = track.track_scan(stage, ctrl, model, feedforward="inversion", **kw)
    ilc = track.track_scan(stage, ctrl, model, feedforward="ilc", iterations=10, **kw)
    x = [t.scan.metrics.x_rms_true for t in (none, inv, ilc)]
    assert x[1] < 0.2 * x[0] and x[2] < x[1]
    rep = [h["x_repeatable"] for h in ilc.ilc.history]
    assert rep[-1] < 0.25 * rep[0]
    assert ilc.ilc.convergence.monotone and not ilc.ilc.diverged
    assert ilc.scan.saturated_samples.sum() == 0
