"""Memory refused up front (issue 21 item 1): sizes, the limit and its overrides, and identify's estimate."""
import tracemalloc

import numpy as np
import pytest

from nanoscan.errors import ConfigError, MemoryLimitError
from nanoscan.formats import FRF, memory


@pytest.fixture(autouse=True)
def _default_limit(monkeypatch):
    monkeypatch.delenv(memory.ENV, raising=False)
    memory.set_limit(None)
    yield
    memory.set_limit(None)


@pytest.mark.parametrize("text, want", [("8G", 8 * 2**30), ("512M", 512 * 2**20), ("2e9", 2 * 10**9),
                                        ("1.5GiB", int(1.5 * 2**30)), ("100k", 102400), (" 7 ", 7)])
def test_sizes_parse(text, want):
    assert memory.parse_size(text) == want


@pytest.mark.parametrize("text", ["lots", "-1G", "0", "1e-3", "", "8X"])
def test_a_bad_size_is_one_line_naming_the_variable(text):
    with pytest.raises(MemoryLimitError, match=r"NANOSCAN_MAX_MEMORY must be") as info:
        memory.parse_size(text)
    assert "\n" not in str(info.value)
    assert isinstance(info.value, ConfigError)          # bad input: exit 2


def test_the_default_limit_is_half_of_what_is_available():
    limit, source = memory.memory_limit()
    assert source == "50% of the available memory"
    assert limit == pytest.approx(0.5 * memory.available_bytes(), rel=0.05)   # MemAvailable moves a little


def test_the_override_order_is_flag_then_environment_then_default(monkeypatch):
    monkeypatch.setenv(memory.ENV, "3G")
    assert memory.memory_limit() == (3 * 2**30, memory.ENV)
    memory.set_limit(2**20)
    assert memory.memory_limit() == (2**20, "--max-memory")


def test_a_request_above_the_limit_gives_estimate_and_limit():
    memory.set_limit(10 * 2**20)
    memory.check_memory(10 * 2**20, "exactly the limit")
    with pytest.raises(MemoryLimitError, match=r"^a test needs about 1.5 GiB of memory; the limit is 10 MiB "
                                               r"\(--max-memory; raise it"):
        memory.check_memory(1.5 * 2**30, "a test")


def _frf(k: int) -> FRF:
    f = np.linspace(10.0, 15e3, k)
    G = np.random.default_rng(0).normal(size=(k, 2, 2)) + 1j
    return FRF(freq_hz=f, G=G)


def test_identify_of_a_million_points_is_refused_before_it_allocates(monkeypatch):
    from nanoscan.ident import identify
    memory.set_limit(2 * 2**30)
    tracemalloc.start()
    with pytest.raises(MemoryLimitError, match=r"identify of 1000000 frequency points at 33 block rows needs about "
                                               r"15.7 GiB of memory; the limit is 2 GiB"):
        identify(_frf(1_000_000), order="auto")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 400 * 2**20          # the FRF itself (64 MB) and its band copies, no data matrix


def test_identify_estimate_bounds_the_subspace_steps_measured_peak():
    # The estimate (SUBSPACE_BYTES_PER_POINT_ROW) against tracemalloc's count of the step itself.
    from nanoscan.ident.identification import SUBSPACE_BYTES_PER_POINT_ROW
    from nanoscan.ident.subspace import subspace_basis
    k, q = 4000, 21
    frf = _frf(k)
    tracemalloc.start()
    subspace_basis(2 * np.pi * frf.freq_hz, frf.G, block_rows=q)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert 0.6 * SUBSPACE_BYTES_PER_POINT_ROW * q * k < peak < SUBSPACE_BYTES_PER_POINT_ROW * q * k


def test_a_raster_above_the_limit_is_refused_before_its_arrays():
    from nanoscan.scan.trajectory import SCAN_BYTES_PER_SAMPLE, raster
    memory.set_limit(100 * 2**20)
    n = round(4096 * 40e3 / 10.0)                      # 16.4 M samples
    with pytest.raises(MemoryLimitError, match=rf"a raster of 4096 lines at 10 Hz \({n} samples\) needs about "
                                               r"3.91 GiB of memory; the limit is 100 MiB"):
        raster(range_m=10e-6, lines=4096, rate_hz=10.0, fs_hz=40e3)
    assert SCAN_BYTES_PER_SAMPLE * n > 100 * 2**20
    r = raster(range_m=10e-6, lines=16, rate_hz=100.0, fs_hz=40e3)   # 6,400 samples: fine
    assert r.reference.shape == (6400, 2)


def test_the_discrete_loop_estimates_its_matrices_before_building_them(yong2009):
    from nanoscan.robust.vary import vary_stage
    from nanoscan.sim.loop import LOOP_BYTES_PER_STATE2, discrete_plant
    st = vary_stage(yong2009, extra_delay_samples=40)
    A = discrete_plant(st)[0]
    memory.set_limit(LOOP_BYTES_PER_STATE2 * A.shape[0] ** 2 // 2)
    with pytest.raises(MemoryLimitError, match=r"the discrete loop of stage .* states with its delays in samples\) "
                                               r"needs about"):
        discrete_plant(st)


def test_a_robust_box_beyond_the_parameter_bracket_is_refused():
    from nanoscan.robust.design import parse_box
    with pytest.raises(ConfigError, match=r"extra_delay_samples must lie within \[-inf, 40\]; got 0:1e\+09"):
        parse_box("delay=0:1e9")
    with pytest.raises(ConfigError, match=r"f1_scale is given twice"):
        parse_box("f1=0.9:1.1,f1=0.8:1.2")
