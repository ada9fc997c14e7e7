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
def _axis(fdp, base: dict) -> dict:
    ax = dict(base)
    for key in ("dac_range_v", "dac_lsb_v", "amp_gain", "amp_bias_v", "v_min", "v_max", "noise_sigma_v",
                "adc_lsb_v", "drift_phi", "drift_innov_m", "sensor_gain_m_per_v"):
        if fdp.ConsumeIntInRange(0, 7) == 0:
            ax[key] = _float(fdp)
    if fdp.ConsumeBool():
        ax["n_play"] = _int(fdp, -1, 1100)
        ax["play_r"], ax["play_w"] = _array(fdp, ax["n_play"]), _array(fdp, ax["n_play"])
    if fdp.ConsumeBool():
        ax["n_creep"] = _int(fdp, -1, 1100)
        ax["creep_a"], ax["creep_alpha"] = _array(fdp, ax["n_creep"]), _array(fdp, ax["n_creep"])
    if fdp.ConsumeIntInRange(0, 31) == 0:
        ax.pop(list(ax)[fdp.ConsumeIntInRange(0, len(ax) - 1)])
    return ax


@atheris.instrument_func
def _cfg(fdp) -> dict:
    c = dict(_BASE)
    if fdp.ConsumeBool():                         # a new linear part: sizes and arrays
        nb = fdp.ConsumeIntInRange(0, 12)
        sizes = sorted(fdp.ConsumeIntInRange(0, 5) for _ in range(nb)) if fdp.ConsumeIntInRange(0, 3) else \
            [fdp.ConsumeIntInRange(-1, 6) for _ in range(nb)]
        ns = sum(sizes) + (fdp.ConsumeIntInRange(-1, 1) if fdp.ConsumeIntInRange(0, 3) == 0 else 0)
        c.update(n_states=ns, n_blocks=nb, block_size=_array(fdp, nb, np.int32),
                 phi=_array(fdp, sum(s * s for s in sizes)), gamma=_array(fdp, 2 * ns), c_v=_array(fdp, 2 * ns),
                 c_p=_array(fdp, 2 * ns))
        if fdp.ConsumeBool():
            c["block_size"] = np.array(sizes, dtype=np.int32)
    for key in ("dt_s",):
        if fdp.ConsumeIntInRange(0, 5) == 0:
            c[key] = _float(fdp)
    for key in ("oversample", "drift_decim", "n_states", "n_blocks"):
        if fdp.ConsumeIntInRange(0, 7) == 0:
            c[key] = _int(fdp, -1, 300)
    if fdp.ConsumeIntInRange(0, 3) == 0:
        c["delay_sub"] = (_int(fdp, -1, 5000), _int(fdp, -1, 5000)) if fdp.ConsumeIntInRange(0, 7) else [1, 2]
    if fdp.ConsumeIntInRange(0, 3) == 0:
        c["d_v"] = tuple(_float(fdp) for _ in range(fdp.ConsumeIntInRange(3, 5)))
    if fdp.ConsumeBool():
        c["axis"] = (_axis(fdp, _BASE["axis"][0]), _axis(fdp, _BASE["axis"][1]))
    if fdp.ConsumeIntInRange(0, 31) == 0:
        c.pop(list(c)[fdp.ConsumeIntInRange(0, len(c) - 1)])
    return c


@atheris.instrument_func
def _controller(fdp):
    kind = fdp.ConsumeIntInRange(0, 3)
    if kind == 0:
        nx, nu, ny = _int(fdp, -1, 8), _int(fdp, 0, 3), _int(fdp, 0, 3)
        return ("ss", nx, nu, ny, _array(fdp, nx * nx), _array(fdp, nx * nu), _array(fdp, ny * nx),
                _array(fdp, ny * nu), fdp.ConsumeBool())
    if kind == 1:
        n1, n2 = _int(fdp, -1, 40), _int(fdp, -1, 20)
        return ("modal", n1, n2, _array(fdp, 3 * n1 + 8 * n2), _float(fdp))
    if kind == 2:
        return ("ss", 1, 1, 1, np.array([0.5]), np.array([1.0]), np.array([0.1]), np.array([0.0]), False)
    return (fdp.ConsumeUnicodeNoSurrogates(4), _int(fdp))


@atheris.instrument_func
def _sim_run(fdp) -> None:
    cfg = _cfg(fdp)
    ctrl = tuple(_controller(fdp) for _ in range(fdp.ConsumeIntInRange(0, 3)))
    if fdp.ConsumeIntInRange(0, 3) == 0 and len(ctrl) == 2:          # a matching modal pair
        n1, n2 = fdp.ConsumeIntInRange(0, 6), fdp.ConsumeIntInRange(0, 4)
        ctrl = tuple(("modal", n1, n2, _array(fdp, 3 * n1 + 8 * n2), _float(fdp)) for _ in range(2))
    n = fdp.ConsumeIntInRange(0, 300) if fdp.ConsumeIntInRange(0, 15) else _int(fdp)
    bufs = [None if i < 2 and fdp.ConsumeBool() else _array(fdp, 2 * n) for i in range(5)]
    seed = fdp.ConsumeIntInRange(0, 2**64 - 1)
    flags = fdp.ConsumeIntInRange(0, 2**32 - 1) if fdp.ConsumeIntInRange(0, 7) == 0 else fdp.ConsumeIntInRange(0, 127)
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
            _core.stage_work_len(_cfg(fdp))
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
