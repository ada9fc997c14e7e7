"""Property tests over the identification readers: the log CSV, and FRFs and logs in .mat files
(issue 15, Deliver; the formats layer's readers are in tests/test_readers_property.py).

Inputs are generated malformed: a valid file mutated (a value replaced by another type, an
extreme number, NaN, a wrong shape, a variable renamed or dropped, bytes truncated or flipped)
or raw text/bytes. Under CI (``CI=true``) the ``ci`` hypothesis profile (tests/conftest.py)
runs 2,000 inputs per reader; locally ``dev`` runs 200. The property: every outcome is a valid
result or one of nanoscan's errors (``NanoscanError``, or ``FileNotFoundError``) with a one-line
message; never another exception, a hang (10 s per input) or a crash. A log that is read is
also handed to :func:`nanoscan.ident.estimate_frf`, whose outcome obeys the same rule, and a
valid result must be usable (finite arrays of the promised shapes).
"""
import io

import numpy as np
import pytest
import scipy.io

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as S  # noqa: E402

from _property import outcome  # noqa: E402

from nanoscan.errors import NanoscanError  # noqa: E402
from nanoscan.ident import estimate_frf  # noqa: E402
from nanoscan.ident.logs import read_log_csv  # noqa: E402
from nanoscan.ident.matfiles import read_frf_mat, read_log_mat  # noqa: E402

_ok = settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _outcome(fn, *args, **kw):
    """Return fn(*args), or None after an allowed one-line error; fail on anything else."""
    return outcome(fn, *args, on_valid=lambda: event(f"{fn.__name__}: valid"),
                   on_error=lambda exc: event(f"{fn.__name__}: {type(exc).__name__}"), **kw)


# -- values ---------------------------------------------------------------------------------------
_numbers = S.one_of(S.floats(allow_nan=True, allow_infinity=True), S.integers(-10**30, 10**30),
                    S.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 1e-300]))
_cells = S.one_of(_numbers.map(repr), S.sampled_from(["", "nan", "inf", "-inf", "1e999", "0x10", "1,2", '"3"',
                                                      "\ufeff1", "1_0", "True", "+", "-", ".", "e5", " 2 "]),
                  S.text(max_size=6))
_header_names = S.sampled_from(["t", "u_x", "u_y", "v_x", "v_y", "time", "U_X", "", "t ", "extra"])


@S.composite
def log_text(draw):
    """A log CSV, valid or mutated: shuffled/missing/extra columns, odd cells, comments, BOMs."""
    cols = ["t", "u_x", "u_y", "v_x", "v_y"]
    if draw(S.booleans()):
        cols = draw(S.permutations(cols))
    if draw(S.integers(0, 4)) == 0:
        cols = draw(S.lists(_header_names, min_size=0, max_size=7))
    n = draw(S.integers(0, 80))
    fs = draw(S.sampled_from([1.0, 40000.0, 1e-300, 1e300]))
    rng = np.random.default_rng(draw(S.integers(0, 2**32 - 1)))
    base = np.column_stack([np.arange(n) / fs, rng.normal(size=(n, 4))]) if n else np.zeros((0, 5))
    lines = [",".join(cols)]
    for row in base:
        cells = [repr(float(x)) for x in row][:len(cols)] + ["0"] * max(0, len(cols) - 5)
        if draw(S.integers(0, 9)) == 0 and cells:
            cells[draw(S.integers(0, len(cells) - 1))] = draw(_cells)
        if draw(S.integers(0, 19)) == 0:
            cells = cells[:-1] if draw(S.booleans()) else cells + ["1"]
        lines.append(",".join(cells))
    if draw(S.booleans()):
        lines.insert(draw(S.integers(0, len(lines))), "# " + draw(S.text(max_size=10)))
    text = ("\ufeff" if draw(S.booleans()) else "") + "\n".join(lines)
    data = text.encode("utf-8")
    if draw(S.integers(0, 9)) == 0:
        data = data + draw(S.binary(max_size=8))                   # possibly not UTF-8
    return data


@given(data=log_text())
@_ok
def test_log_csv_reader_gives_a_log_or_a_one_line_error(tmp_path_factory, data):
    path = tmp_path_factory.getbasetemp() / "prop_log.csv"
    path.write_bytes(data)
    got = _outcome(read_log_csv, path)
    if got is None:
        return
    t, u, v = got
    assert t.ndim == 1 and u.shape == (t.size, 2) and v.shape == (t.size, 2)
    assert np.all(np.isfinite(t)) and np.all(np.isfinite(u)) and np.all(np.isfinite(v))
    frf = _outcome(estimate_frf, t, u, v)
    if frf is not None:
        assert np.all(np.isfinite(frf.G)) and frf.G.shape == (frf.freq_hz.size, 2, 2)


# -- .mat files -------------------------------------------------------------------------------------
_dtypes = S.sampled_from([np.float64, np.float32, np.int16, np.uint8, np.complex128, np.bool_])


@S.composite
def arrays(draw, shapes):
    shape = draw(shapes)
    dtype = draw(_dtypes)
    rng = np.random.default_rng(draw(S.integers(0, 2**32 - 1)))
    x = rng.normal(size=shape) * draw(S.sampled_from([1.0, 1e-300, 1e300]))
    if dtype == np.complex128:
        x = x + 1j * rng.normal(size=shape)
    if draw(S.integers(0, 5)) == 0 and x.size:
        x.flat[draw(S.integers(0, x.size - 1))] = draw(S.sampled_from([np.nan, np.inf, -np.inf, 0.0]))
    with np.errstate(all="ignore"):
        return x.astype(dtype) if dtype != np.complex128 else x


def _odd_value(draw):
    return draw(S.one_of(S.text(max_size=5), S.just(np.array([[1, "a"]], dtype=object)),
                         S.just({"a": 1.0}), S.just(np.zeros((0,))), S.floats()))


@S.composite
def mat_bytes(draw, names, shape_of):
    """A .mat file (v4 or v5) of the variables ``names``, mutated; then bytes possibly corrupted."""
    K = draw(S.integers(1, 40))
    doc = {}
    for name in names:
        r = draw(S.integers(0, 9))
        if r == 0:
            continue                                                   # dropped
        if r == 2:
            value = _odd_value(draw)
        elif name in ("freq_hz", "t") and r >= 6:                      # a valid grid, in a drawn shape
            shape = draw(S.sampled_from(shape_of(name, K)[:3]))
            value = (np.arange(1, int(np.prod(shape)) + 1) * draw(S.sampled_from([10.0, 2.5e-5, 1e-300]))).reshape(shape)
        elif name == "coherence" and r >= 6:                            # valid values, in a drawn layout
            value = np.random.default_rng(K).uniform(size=draw(S.sampled_from(shape_of(name, K)[:2])))
        else:
            value = draw(arrays(S.sampled_from(shape_of(name, K))))
        doc[name if r != 1 else name + "_"] = value
    buf = io.BytesIO()
    fmt = draw(S.sampled_from(["5", "5", "4"]))
    try:
        scipy.io.savemat(buf, doc, format=fmt, do_compression=draw(S.booleans()))
    except Exception:  # noqa: BLE001 - a document savemat cannot write (v4 and objects): write raw bytes
        return draw(S.binary(max_size=300))
    data = bytearray(buf.getvalue())
    cut = draw(S.integers(0, 5))
    if cut == 1 and data:
        data = data[:draw(S.integers(0, len(data) - 1))]               # truncated
    elif cut == 2 and data:
        for _ in range(draw(S.integers(1, 8))):                        # bytes flipped
            data[draw(S.integers(0, len(data) - 1))] = draw(S.integers(0, 255))
    return bytes(data)


def _frf_shapes(name, K):
    if name == "freq_hz":
        return [(K,), (K, 1), (1, K), (K, 2), ()]
    return [(K, 2, 2), (2, 2, K), (K, 2), (K + 1, 2, 2), (2, 2), (K, 2, 2, 1)]


def _log_shapes(name, K):
    n = 8 * K
    if name == "t":
        return [(n,), (n, 1), (1, n), (n, 2)]
    return [(n, 2), (2, n), (n, 3), (n,), (n + 1, 2)]


@given(data=mat_bytes(("freq_hz", "G", "coherence"), _frf_shapes))
@_ok
def test_frf_mat_reader_gives_an_frf_or_a_one_line_error(tmp_path_factory, data):
    path = tmp_path_factory.getbasetemp() / "prop_frf.mat"
    path.write_bytes(data)
    frf = _outcome(read_frf_mat, path)
    if frf is not None:
        K = frf.freq_hz.size
        assert frf.G.shape == (K, 2, 2) and np.all(np.isfinite(frf.G)) and np.all(np.diff(frf.freq_hz) > 0)
        assert frf.coherence is None or (frf.coherence.shape == (K, 2, 2) and np.all(frf.coherence >= 0))


@given(data=mat_bytes(("t", "u", "v"), _log_shapes))
@_ok
def test_log_mat_reader_gives_a_log_or_a_one_line_error(tmp_path_factory, data):
    path = tmp_path_factory.getbasetemp() / "prop_log.mat"
    path.write_bytes(data)
    got = _outcome(read_log_mat, path)
    if got is None:
        return
    t, u, v = got
    assert u.shape == (t.size, 2) and v.shape == (t.size, 2) and np.all(np.isfinite(u))
    frf = _outcome(estimate_frf, t, u, v)
    if frf is not None:
        assert np.all(np.isfinite(frf.G))
