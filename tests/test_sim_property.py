"""Property: ``sim.simulate`` on malformed arguments (issue 15, Deliver).

Every outcome is a valid ``SimResult`` or one of nanoscan's error classes with a one-line
message; never another exception, a RuntimeWarning, a hang or a crash (the C core runs in
this process: a crash ends the run). Examples per property come from the hypothesis profile
of tests/conftest.py: ``ci`` (2,000, selected by CI=true) or ``dev`` (200).
"""
import math
import warnings

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
import control as ct  # noqa: E402
from hypothesis import given  # noqa: E402
from hypothesis import strategies as S  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

import nanoscan.stage as stage_mod  # noqa: E402
from nanoscan.errors import NanoscanError  # noqa: E402
from nanoscan.sim import EFFECTS, SimResult, simulate  # noqa: E402

STAGE = stage_mod.load("yong2009")
DT = STAGE.dt_s

floats = S.one_of(S.floats(allow_nan=True, allow_infinity=True, width=64),
                  S.sampled_from([0.0, 1e-6, -1e-6, 1e-3, 1e308, -1e308, 5e-324, math.nan, math.inf]))


def arrays_n2():
    """(N, 2) arrays of any dtype and odd shapes, values from tiny to huge, NaN and inf."""
    shapes = S.one_of(S.tuples(S.integers(0, 120), S.just(2)), hnp.array_shapes(min_dims=0, max_dims=3, max_side=5))
    real = hnp.arrays(np.float64, shapes, elements=floats)
    other = S.one_of(
        hnp.arrays(S.sampled_from([np.int64, np.int8, np.uint16, np.bool_, np.float32, np.complex128]),
                   S.tuples(S.integers(1, 40), S.just(2))),
        hnp.arrays(np.dtype("U3"), S.tuples(S.integers(1, 5), S.just(2))),
    )
    junk = S.one_of(S.none(), S.integers(), S.text(max_size=5), S.lists(S.lists(floats, max_size=3), max_size=4),
                    S.just(object()), S.just({"x": 1}))
    return S.one_of(real, real, other, junk)


@S.composite
def siso(draw):
    """A discrete SISO system, stable or not, finite or not, sometimes of the wrong period."""
    nx = draw(S.integers(0, 4))
    el = S.one_of(S.floats(-2, 2), floats) if draw(S.booleans()) else S.floats(-1.5, 1.5)
    A = draw(hnp.arrays(np.float64, (nx, nx), elements=el))
    B = draw(hnp.arrays(np.float64, (nx, 1), elements=el))
    C = draw(hnp.arrays(np.float64, (1, nx), elements=el))
    D = draw(hnp.arrays(np.float64, (1, 1), elements=el))
    dt = draw(S.sampled_from([DT, DT, DT, 2 * DT, None, True, 0]))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return ct.ss(A, B, C, D, dt)
    except Exception:      # python-control's own constructor refusing: not simulate's concern
        hypothesis.assume(False)


@S.composite
def mimo(draw):
    """Two SISO systems side by side (2x2), when python-control accepts them together."""
    a, b = draw(siso()), draw(siso())
    try:
        return ct.append(a, b)
    except Exception:      # incompatible periods: python-control's refusal
        hypothesis.assume(False)


def controllers():
    two = mimo()
    return S.one_of(
        S.none(),
        S.fixed_dictionaries({"x": siso(), "y": siso()}),
        S.dictionaries(S.sampled_from(["x", "y", "z", 1]), siso(), max_size=3),
        siso(), two,
        S.integers(), S.text(max_size=4), S.lists(siso(), max_size=2),
    )


effects = S.one_of(
    S.none(),
    S.dictionaries(S.sampled_from(list(EFFECTS) + ["bogus"]), S.one_of(S.booleans(), S.integers(0, 1), S.none()),
                   max_size=4),
    S.dictionaries(S.sampled_from(list(EFFECTS)), S.booleans()),
    S.integers(), S.text(max_size=3), S.lists(S.booleans(), max_size=2),
)
seeds = S.one_of(S.integers(0, 2**64 - 1), S.integers(-10, 10), S.integers(2**64, 2**65), S.booleans(), floats,
                 S.text(max_size=3), S.none())
oversamples = S.one_of(S.none(), S.integers(-3, 300), S.booleans(), floats, S.text(max_size=2))
stages = S.one_of(S.just(STAGE), S.just(STAGE), S.just(STAGE), S.none(), S.integers(), S.text(max_size=4),
                  S.just({"name": "yong2009"}))


def check_outcome(call):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        warnings.simplefilter("error", np.exceptions.ComplexWarning)
        try:
            res = call()
        except NanoscanError as e:
            msg = str(e)
            assert msg and "\n" not in msg, f"{type(e).__name__} message is not one line: {msg!r}"
            hypothesis.event(f"refused: {type(e).__name__}")
            return None
    hypothesis.event("ran")
    assert isinstance(res, SimResult)
    n = res.t.size
    for name in ("ref", "position", "measured", "measured_v", "control"):
        a = getattr(res, name)
        assert a.shape == (n, 2) and np.all(np.isfinite(a)), name
    return res


@given(stage=stages, reference=arrays_n2(), controller=controllers(), seed=seeds, eff=effects,
       oversample=oversamples, u_ff=S.one_of(S.none(), arrays_n2()))
def test_simulate_gives_a_result_or_a_one_line_nanoscan_error(stage, reference, controller, seed, eff, oversample,
                                                               u_ff):
    check_outcome(lambda: simulate(stage, reference, controller, seed=seed, effects=eff, oversample=oversample,
                                   u_ff=u_ff))


@given(reference=hnp.arrays(np.float64, S.tuples(S.integers(1, 200), S.just(2)), elements=floats),
       controller=S.one_of(S.none(), S.fixed_dictionaries({"x": siso(), "y": siso()})),
       eff=S.dictionaries(S.sampled_from(list(EFFECTS)), S.booleans()), seed=S.integers(0, 2**64 - 1),
       u_ff=S.one_of(S.none(), hnp.arrays(np.float64, S.tuples(S.integers(1, 200), S.just(2)), elements=floats)))
def test_well_typed_arguments_with_any_values_give_a_result_or_a_one_line_error(reference, controller, eff, seed,
                                                                                 u_ff):
    # The same, aimed past the type checks: right types and shapes, any values (huge, tiny,
    # NaN, unstable or non-finite controllers) reach the C core.
    if u_ff is not None and u_ff.shape[0] != reference.shape[0]:
        u_ff = np.resize(u_ff, reference.shape)
    check_outcome(lambda: simulate(STAGE, reference, controller, seed=seed, effects=eff, u_ff=u_ff))
