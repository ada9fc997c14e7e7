"""Coverage-guided fuzzing (atheris, libFuzzer) of the C core's entry points through ``nanoscan._core``.

The first byte of an input chooses the entry point, the rest drives a FuzzedDataProvider:
0-3 ``sim_run`` (a stage cfg mutated from yong2009's, controllers of any sizes, buffers of
any lengths, any n, seed and flags), 4 ``stage_work_len``, 5 ``randn``, 6 ``rand_u64``.
An input passes when the call returns (``sim_run``: a status of ns_common.h) or raises
TypeError, ValueError, KeyError, OverflowError or MemoryError with a one-line message; any
other exception is a finding that libFuzzer reports and saves (``crash-*``), and a memory
error in C kills the process (run it against an AddressSanitizer build of ``_core`` to see
every invalid access: docs/simulator.md, "Fuzzing").

Run (libFuzzer arguments; new inputs go into the corpus directory given first)::

    PYTHONPATH=src python fuzz/fuzz_core.py fuzz/corpus/core -max_total_time=60
    PYTHONPATH=src python fuzz/fuzz_core.py -runs=0 fuzz/corpus/core     # replay the corpus only
    PYTHONPATH=src python fuzz/fuzz_core.py --write-seeds fuzz/corpus/core # (re)write the seed inputs

libFuzzer's coverage comes from the Python side (the harness and nanoscan's modules); the C
core is not built with libFuzzer's instrumentation (that needs clang), so its branches are
reached through the structure of the inputs rather than learned.
"""
import os
import sys

import atheris

with atheris.instrument_imports(include=["nanoscan"]):
    import numpy as np

    import nanoscan.stage as stage_mod
    from nanoscan import _core
    from nanoscan.sim.coeffs import stage_coefficients

_BASE = stage_coefficients(stage_mod.load("yong2009")).cfg_dict()
_STATUS = {_core.NS_OK, _core.NS_ERR_ARG, _core.NS_ERR_NONFINITE, _core.NS_ERR_CAPACITY}
_ALLOWED = (TypeError, ValueError, KeyError, OverflowError, MemoryError)
_MAX_ITEMS = 4096          # per array: keeps one input's run short (no hangs by size)
_FLOATS = (0.0, -0.0, 1.0, -1.0, 1e-300, 5e-324, 1e300, 1.7976931348623157e308, float("nan"), float("inf"),
           -float("inf"), 2.5e-5, 0.5)


@atheris.instrument_func   # the harness's own branches guide libFuzzer too
def _float(fdp) -> float:
    if fdp.ConsumeBool():
        return _FLOATS[fdp.ConsumeIntInRange(0, len(_FLOATS) - 1)]
    return fdp.ConsumeRegularFloat() if fdp.ConsumeBool() else fdp.ConsumeFloatInRange(-2.0, 2.0)


@atheris.instrument_func
def _int(fdp, lo=-3, hi=64) -> int:
    if fdp.ConsumeIntInRange(0, 15) == 0:
        return fdp.ConsumeIntInRange(-2**31, 2**31 - 1)
    return fdp.ConsumeIntInRange(lo, hi)


@atheris.instrument_func
def _array(fdp, n: int, dtype=np.float64):
    """An array of about n items (sometimes off by a few, sometimes the wrong dtype or not an array)."""
    k = fdp.ConsumeIntInRange(0, 5)
    if k == 0:
        n = max(0, n + fdp.ConsumeIntInRange(-2, 2))
    n = min(max(n, 0), _MAX_ITEMS)
    if k == 1:
        return [_float(fdp) for _ in range(min(n, 8))]
    if k == 2:
        dtype = (np.float32, np.int32, np.int64, np.complex128)[fdp.ConsumeIntInRange(0, 3)]
    with np.errstate(all="ignore"):
        if np.dtype(dtype).kind == "i":
            a = np.array([_int(fdp) for _ in range(min(n, 64))] + [1] * max(0, n - 64)).astype(dtype)
        else:
            a = np.array([_float(fdp) for _ in range(min(n, 64))] + [0.1] * max(0, n - 64)).astype(dtype)
    return a if fdp.ConsumeIntInRange(0, 7) else a[::2]           # sometimes not contiguous


@atheris.instrument_func
def _values(fdp, n: int, scale: float = 1.0):
    """n float64 values (at most _MAX_ITEMS): mostly moderate (times scale), sometimes extreme."""
    out = np.full(min(max(n, 0), _MAX_ITEMS), 0.1 * scale)
    for i in range(min(n, 64)):
        out[i] = _float(fdp) if fdp.ConsumeIntInRange(0, 15) == 0 else scale * fdp.ConsumeFloatInRange(-1.0, 1.0)
    return out


@atheris.instrument_func
def _axis(fdp, base: dict, structural: bool) -> dict:
    ax = dict(base)
    for key in ("dac_range_v", "dac_lsb_v", "amp_gain", "amp_bias_v", "v_min", "v_max", "noise_sigma_v",
                "adc_range_v", "adc_lsb_v", "drift_rate_m_per_s", "drift_phi", "drift_sigma_m", "drift_innov_m",
                "sensor_gain_m_per_v"):
        if fdp.ConsumeIntInRange(0, 15) == 0:
            ax[key] = _float(fdp) if structural else ax[key] * fdp.ConsumeFloatInRange(0.0, 4.0)
    if fdp.ConsumeIntInRange(0, 3) == 0:                     # other play operators (sorted or not)
        n = _int(fdp, -1, 1100) if structural else fdp.ConsumeIntInRange(0, 12)
        r = np.abs(_values(fdp, n, 2.0))
        ax["n_play"], ax["play_r"] = n, (np.sort(r) if fdp.ConsumeBool() else r)
        ax["play_w"] = _values(fdp, n) if not structural else _array(fdp, n)
    if fdp.ConsumeIntInRange(0, 3) == 0:                     # other creep terms
        n = _int(fdp, -1, 1100) if structural else fdp.ConsumeIntInRange(0, 9)
        ax["n_creep"], ax["creep_a"] = n, 0.01 * _values(fdp, n)
        ax["creep_alpha"] = np.abs(_values(fdp, n)) if not structural else _array(fdp, n)
    if structural and fdp.ConsumeIntInRange(0, 31) == 31:
        ax.pop(list(ax)[fdp.ConsumeIntInRange(0, len(ax) - 1)])
    return ax


@atheris.instrument_func
def _linear(fdp, c: dict, structural: bool) -> None:
    """A new linear part: block sizes (sorted, or anything when structural) and their arrays."""
    nb = fdp.ConsumeIntInRange(0, 12)
    sizes = sorted(fdp.ConsumeIntInRange(1, 5) for _ in range(nb))
    if structural and fdp.ConsumeBool():
        sizes = [fdp.ConsumeIntInRange(-1, 6) for _ in range(nb)]
    ns = sum(sizes) + (fdp.ConsumeIntInRange(-1, 1) if structural else 0)
    mk = (lambda n: _array(fdp, n)) if structural else (lambda n: _values(fdp, n, 0.7))
    c.update(n_states=ns, n_blocks=nb, block_size=np.array(sizes, dtype=np.int32),
             phi=mk(sum(s * s for s in sizes)), gamma=mk(2 * ns), c_v=mk(2 * ns), c_p=mk(2 * ns))
    if structural and fdp.ConsumeBool():
        c["block_size"] = _array(fdp, nb, np.int32)


@atheris.instrument_func
def _cfg(fdp, structural: bool) -> dict:
    """yong2009's cfg with values changed (or, when structural, sizes, types and keys too)."""
    c = dict(_BASE)
    if fdp.ConsumeIntInRange(0, 2) == 0:
        _linear(fdp, c, structural)
    if fdp.ConsumeIntInRange(0, 5) == 0:
        c["dt_s"] = _float(fdp) if structural else fdp.ConsumeFloatInRange(1e-6, 1e-3)
    if fdp.ConsumeIntInRange(0, 3) == 0:
        c["oversample"] = _int(fdp, -1, 300) if structural else fdp.ConsumeIntInRange(1, 8)
    if fdp.ConsumeIntInRange(0, 3) == 0:
        c["drift_decim"] = _int(fdp, -1, 300) if structural else fdp.ConsumeIntInRange(1, 100)
    if structural and fdp.ConsumeIntInRange(0, 3) == 0:
        c[("n_states", "n_blocks")[fdp.ConsumeIntInRange(0, 1)]] = _int(fdp, -1, 300)
    if fdp.ConsumeIntInRange(0, 3) == 0:
        c["delay_sub"] = (_int(fdp, -1, 5000), _int(fdp, -1, 5000)) if structural else \
            (fdp.ConsumeIntInRange(0, 40), fdp.ConsumeIntInRange(0, 40))
        if structural and fdp.ConsumeIntInRange(0, 7) == 0:
            c["delay_sub"] = [1, 2]
    if fdp.ConsumeIntInRange(0, 3) == 0:
        n = fdp.ConsumeIntInRange(3, 5) if structural else 4
        c[("d_v", "d_p")[fdp.ConsumeIntInRange(0, 1)]] = tuple(_float(fdp) for _ in range(n))
    if fdp.ConsumeBool():
        c["axis"] = (_axis(fdp, _BASE["axis"][0], structural), _axis(fdp, _BASE["axis"][1], structural))
    if structural and fdp.ConsumeIntInRange(0, 31) == 31:
        c.pop(list(c)[fdp.ConsumeIntInRange(0, len(c) - 1)])
    return c


@atheris.instrument_func
def _controller(fdp, structural: bool):
    kind = fdp.ConsumeIntInRange(0, 3 if structural else 1)
    if kind == 0:
        if structural:
            nx, nu, ny = _int(fdp, -1, 8), _int(fdp, 0, 3), _int(fdp, 0, 3)
            return ("ss", nx, nu, ny, _array(fdp, nx * nx), _array(fdp, nx * nu), _array(fdp, ny * nx),
                    _array(fdp, ny * nu), fdp.ConsumeBool())
        nx = fdp.ConsumeIntInRange(0, 6)
        return ("ss", nx, 1, 1, _values(fdp, nx * nx, 0.5), _values(fdp, nx), _values(fdp, nx), _values(fdp, 1),
                fdp.ConsumeBool())
    if kind == 1:
        n1, n2 = (_int(fdp, -1, 40), _int(fdp, -1, 20)) if structural else \
            (fdp.ConsumeIntInRange(0, 6), fdp.ConsumeIntInRange(0, 4))
        coef = _array(fdp, 3 * n1 + 8 * n2) if structural else _values(fdp, 3 * n1 + 8 * n2, 0.6)
        return ("modal", n1, n2, coef, _float(fdp) if structural else fdp.ConsumeFloatInRange(-1, 1))
    if kind == 2:
        return ("ss", 1, 1, 1, np.array([0.5]), np.array([1.0]), np.array([0.1]), np.array([0.0]), False)
    return (fdp.ConsumeUnicodeNoSurrogates(4), _int(fdp))


@atheris.instrument_func
def _controllers(fdp, structural: bool) -> tuple:
    k = fdp.ConsumeIntInRange(0, 3)
    if k == 0 or structural:
        return tuple(_controller(fdp, structural) for _ in range(fdp.ConsumeIntInRange(0, 3)))
    if k == 1:                                                   # one 2x2 state space
        nx = fdp.ConsumeIntInRange(0, 6)
        return (("ss", nx, 2, 2, _values(fdp, nx * nx, 0.5), _values(fdp, 2 * nx), _values(fdp, 2 * nx),
                 _values(fdp, 4), fdp.ConsumeBool()),)
    if k == 2:                                                   # a modal pair of one shape (paired kernel)
        n1, n2 = fdp.ConsumeIntInRange(0, 6), fdp.ConsumeIntInRange(0, 4)
        return tuple(("modal", n1, n2, _values(fdp, 3 * n1 + 8 * n2, 0.6), fdp.ConsumeFloatInRange(-1, 1))
                     for _ in range(2))
    first = _controller(fdp, False)                              # two per-axis SISO of one kind
    second = _controller(fdp, False)
    return (first, second) if second[0] == first[0] else (first, first)


@atheris.instrument_func
def _sim_run(fdp) -> None:
    # the scalars first (from the front of the input, so that they survive a short input), the
    # common case where the input runs out (FuzzedDataProvider then gives 0)
    structural = fdp.ConsumeIntInRange(0, 3) == 3
    n = _int(fdp) if fdp.ConsumeIntInRange(0, 15) == 15 else fdp.ConsumeIntInRange(0, 300)
    seed = fdp.ConsumeIntInRange(0, 2**64 - 1)
    flags = fdp.ConsumeIntInRange(0, 2**32 - 1) if fdp.ConsumeIntInRange(0, 7) == 7 else fdp.ConsumeIntInRange(0, 127)
    ctrl = _controllers(fdp, structural)
    cfg = _cfg(fdp, structural)
    if structural:
        bufs = [None if i < 2 and fdp.ConsumeBool() else _array(fdp, 2 * n) for i in range(5)]
    else:
        nb = n if 0 <= n <= _MAX_ITEMS else 8      # a huge n gets short buffers (refused), not 16 GB
        bufs = [None if fdp.ConsumeBool() else _values(fdp, 2 * nb, 3.0) for _ in range(2)]
        bufs += [np.empty(2 * nb) for _ in range(3)]
    res = _core.sim_run(cfg, ctrl, bufs[0], bufs[1], bufs[2], bufs[3], bufs[4], n, seed, flags)
    if not (isinstance(res, tuple) and len(res) == 6 and res[0] in _STATUS and 0 <= res[1] <= n):
        raise AssertionError(f"sim_run returned {res!r} for n = {n}")


@atheris.instrument_func
def TestOneInput(data: bytes) -> None:
    """Run the entry point chosen by ``data[0]`` on arguments drawn from ``data[1:]``."""
    if not data:
        return
    fdp = atheris.FuzzedDataProvider(data[1:])
    which = data[0] % 7
    try:
        if which <= 3:
            _sim_run(fdp)
        elif which == 4:
            _core.stage_work_len(_cfg(fdp, fdp.ConsumeBool()))
        elif which == 5:
            _core.randn(fdp.ConsumeIntInRange(0, 2**64 - 1), _array(fdp, fdp.ConsumeIntInRange(0, 300)))
        else:
            _core.rand_u64(fdp.ConsumeIntInRange(0, 2**64 - 1), _int(fdp, -5, 2000))
    except _ALLOWED as exc:
        msg = str(exc)
        if "\n" in msg:
            raise AssertionError(f"{type(exc).__name__} message is not one line: {msg[:200]!r}") from exc


def write_seeds(directory: str) -> None:
    """Write a small seed corpus: one input per entry point, plus structured sim_run variants."""
    os.makedirs(directory, exist_ok=True)
    rng = np.random.default_rng(2024)
    for which in range(7):
        for j in range(3 if which <= 3 else 1):
            body = bytes([which]) + rng.integers(0, 256, size=64 * (j + 1), dtype=np.uint8).tobytes()
            with open(os.path.join(directory, f"seed_{which}_{j}"), "wb") as fh:
                fh.write(body)


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--write-seeds":
        write_seeds(sys.argv[2])
        return
    atheris.Setup(sys.argv, TestOneInput)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
