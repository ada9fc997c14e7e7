"""Sample topographies and the --sample SPEC (nanoscan.image.samples / spec)."""
import gsffile
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image as PILImage
from scipy.interpolate import RegularGridInterpolator

from nanoscan.errors import ConfigError
from nanoscan.image import grating, load_map, parse_sample, rough, steps


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_bilinear_height_matches_scipy_regular_grid_interpolator(seed):
    rng = np.random.default_rng(seed)
    s = rough(3e-9, rng.uniform(50e-9, 400e-9), int(rng.integers(1000)), 2e-6, rng.uniform(10e-9, 60e-9))
    (x0, x1), (y0, y1) = s.extent_m
    xs = x0 + np.arange(s.height_m.shape[1]) * s.dx_m
    ys = y0 + np.arange(s.height_m.shape[0]) * s.dy_m
    oracle = RegularGridInterpolator((ys, xs), s.height_m, method="linear")
    px, py = rng.uniform(x0, x1, 500), rng.uniform(y0, y1, 500)
    assert np.allclose(s.height_at(px, py), oracle(np.column_stack([py, px])), rtol=0, atol=1e-21)


def test_height_holds_the_edge_value_outside_the_map():
    s = rough(1e-9, 100e-9, 1, 1e-6, 20e-9)
    (x0, _), (y0, _) = s.extent_m
    assert s.height_at(x0 - 1e-6, y0 - 5e-6) == s.height_m[0, 0]


@pytest.mark.parametrize("pitch, duty", [(2e-6, 0.5), (1e-6, 0.3), (0.7e-6, 0.8)])
def test_grating_raises_duty_of_each_period_by_height(pitch, duty):
    s = grating(pitch, duty, 20e-9, "x", 8e-6, 5e-9)
    x = s.x0_m + np.arange(s.height_m.shape[1]) * s.dx_m
    whole = np.abs(x) <= 2 * pitch * (1 - 1e-9)         # four whole periods, centred
    assert s.height_m[:, whole].max() == pytest.approx(20e-9) and s.height_m.min() >= 0
    assert np.mean(s.height_m[0, whole]) == pytest.approx(duty * 20e-9, rel=5e-3)
    # the lines start at x = k * pitch: the point a quarter of a line width in is raised
    assert s.height_at(pitch + duty * pitch / 4, 0.0) == pytest.approx(20e-9)
    assert s.height_at(pitch - (1 - duty) * pitch / 4, 0.0) == pytest.approx(0.0, abs=1e-15)
    assert s.period_m == (pitch, None)


def test_steps_rise_by_height_every_width():
    s = steps(5e-9, 1e-6, "y", 6e-6, 10e-9)
    assert s.height_at(0.0, 1.5e-6) - s.height_at(0.0, 0.5e-6) == pytest.approx(5e-9)
    assert s.height_at(-2e-6, 2.5e-6) - s.height_at(2e-6, -1.5e-6) == pytest.approx(20e-9)


def test_rough_surface_has_its_rms_and_correlation_length():
    corr = 200e-9
    s = rough(2e-9, corr, 3, 20e-6, 20e-9)
    h = s.height_m
    assert np.sqrt(np.mean(h ** 2)) == pytest.approx(2e-9, rel=1e-12) and abs(h.mean()) < 1e-24
    # autocorrelation at lag corr along x: exp(-1) for exp(-r^2/corr^2) (statistical, 1000^2 nodes)
    lag = int(round(corr / s.dx_m))
    acf = np.mean(h[:, :-lag] * h[:, lag:]) / np.mean(h ** 2)
    assert acf == pytest.approx(np.exp(-1.0), abs=0.03)
    assert np.array_equal(rough(2e-9, corr, 3, 4e-6, 20e-9).height_m, rough(2e-9, corr, 3, 4e-6, 20e-9).height_m)


def test_spec_parses_kind_and_parameters():
    s = parse_sample("grating:pitch=1e-6,height=10e-9,axis=xy,duty=0.25", 4e-6, 10e-9)
    assert s.kind == "grating" and s.params == {"pitch": 1e-6, "duty": 0.25, "height": 10e-9, "axis": "xy"}
    assert parse_sample("rough", 2e-6, 10e-9).params["rms"] == 2e-9


@pytest.mark.parametrize("spec, match", [
    ("sphere:r=1", "unknown kind 'sphere'"),
    ("grating:pitch=1e-6,depth=3", "unknown parameter 'depth'; allowed: pitch, duty, height, axis"),
    ("grating:pitch=-1e-6", "pitch must be in"),
    ("grating:duty=1.5", "duty must be in"),
    ("grating:axis=z", "axis must be one of x, y, xy"),
    ("rough:seed=1.5", "seed must be an integer"),
    ("steps:width=nan", "width must be in"),
    ("grating:pitch", "parameters are key=value"),
    # issue 21 items 4, 6: repeated and unresolvable values are refused, never silently used
    ("grating:pitch=2e-6,pitch=3e-6", "pitch is given twice"),
    ("grating:pitch=1e-300", r"pitch must be at least 2 pixels of the sample map \(2e-08 m at pixel 1e-08 m\); got 1e-300"),
    ("steps:width=5e-9", r"width must be at least 1 pixels .* got 5e-09"),
])
def test_spec_refuses_bad_kinds_and_parameters_in_one_line(spec, match):
    with pytest.raises(ConfigError, match=match) as e:
        parse_sample(spec, 4e-6, 10e-9)
    assert "\n" not in str(e.value) and "--sample" in str(e.value)


def test_maps_from_npy_png16_and_gsf_give_the_same_heights(tmp_path):
    counts = np.random.default_rng(0).integers(0, 65535, (40, 50)).astype(np.uint16)
    heights = counts * 1e-12
    np.save(tmp_path / "m.npy", heights)
    PILImage.fromarray(counts).save(tmp_path / "m.png")          # 16-bit greyscale ("I;16")
    gsffile.write_gsf(tmp_path / "m.gsf", heights.astype(np.float32), {"XReal": 50 * 25e-9, "YReal": 40 * 25e-9,
                                                                        "XYUnits": "m", "ZUnits": "m"})
    a = parse_sample(f"{tmp_path / 'm.npy'}:pixel=25e-9", 0.5e-6, 10e-9)
    b = parse_sample(f"{tmp_path / 'm.png'}:pixel=25e-9,zscale=1e-12", 0.5e-6, 10e-9)
    c = parse_sample(str(tmp_path / "m.gsf"), 0.5e-6, 10e-9)
    assert np.array_equal(a.height_m, heights) and np.allclose(b.height_m, heights, rtol=1e-15, atol=0)
    assert np.allclose(c.height_m, heights.astype(np.float32), rtol=0, atol=0)
    assert a.dx_m == b.dx_m == 25e-9 and c.dx_m == pytest.approx(25e-9)
    assert a.extent_m[0] == pytest.approx((-49 * 25e-9 / 2, 49 * 25e-9 / 2))


def test_map_with_nan_is_refused_naming_the_pixel(tmp_path):
    h = np.zeros((10, 10))
    h[3, 4] = np.nan
    np.save(tmp_path / "n.npy", h)
    with pytest.raises(ConfigError, match=r"heights must be finite; got nan at row 3, column 4"):
        load_map(tmp_path / "n.npy", pixel_m=1e-8)


def test_map_needs_pixel_size_16_bits_and_enough_extent(tmp_path):
    np.save(tmp_path / "a.npy", np.zeros((10, 10)))
    with pytest.raises(ConfigError, match="needs its pixel size"):
        parse_sample(str(tmp_path / "a.npy"), 1e-7, 1e-8)
    with pytest.raises(ConfigError, match="the scan needs"):
        parse_sample(f"{tmp_path / 'a.npy'}:pixel=1e-8", 1e-6, 1e-8)
    PILImage.fromarray(np.zeros((8, 8), np.uint8)).save(tmp_path / "b.png")
    with pytest.raises(ConfigError, match="16-bit greyscale PNG"):
        load_map(tmp_path / "b.png", pixel_m=1e-8, zscale=1e-12)
    with pytest.raises(FileNotFoundError):
        parse_sample(str(tmp_path / "absent.gsf"), 1e-6, 1e-8)
