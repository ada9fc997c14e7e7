"""Issue 25, bad input: the linear span of each raster shape, against the reference's own speed."""
import numpy as np
import pytest

from nanoscan.errors import ConfigError
from nanoscan.scan.trajectory import raster
from nanoscan.track.shape import check_linear_window, is_linear_over_window, linear_span_m, shape_note

R, FS = 10e-6, 4e6        # a fine sample rate: the numeric span is known to a sample's travel


def _numeric_span_m(r) -> float:
    """The X span where the reference moves at the linear part's (the fastest) speed, from its samples."""
    x = r.reference[:, 0]
    v = np.abs(np.gradient(x)) * r.fs_hz
    lin = np.abs(v - v.max()) < 1e-6 * v.max()
    return float(x[lin].max() - x[lin].min()) if lin.sum() > 2 else 0.0


@pytest.mark.parametrize("shape, rate, band", [("triangle", 100, None), ("smoothed", 100, None),
                                               ("smoothed", 540, None), ("rounded", 40, 1319.0),
                                               ("rounded", 100, 1319.0), ("rounded", 270, 1319.0),
                                               ("rounded", 540, 2000.0), ("sine", 100, None)])
def test_linear_span_matches_the_references_constant_speed_part(shape, rate, band):
    r = raster(range_m=R, lines=4, rate_hz=rate, fs_hz=FS, shape=shape, bandwidth_hz=band)
    # slack: two samples' travel, and the top of a curve whose speed is within 1e-6 of its peak
    # (a sine's: R/2 * 2 sqrt(2e-6) = 1.4e-3 R)
    slack = 2 * (2 * R * rate / FS) + 1.5e-3 * R
    assert linear_span_m(r) == pytest.approx(_numeric_span_m(r), abs=max(slack, 0.01 * linear_span_m(r)))


def test_smoothed_is_linear_over_exactly_its_window_and_rounded_at_270_hz_is_not():
    smoothed = raster(range_m=R, lines=4, rate_hz=270, fs_hz=40e3, shape="smoothed")
    rounded = raster(range_m=R, lines=4, rate_hz=270, fs_hz=40e3, shape="rounded", bandwidth_hz=1319.0)
    assert linear_span_m(smoothed) == pytest.approx(0.9 * R, rel=1e-12) and is_linear_over_window(smoothed)
    assert not is_linear_over_window(rounded)
    assert shape_note(rounded) == ("rounded raster at 270 Hz: linear over 2.58 um of X, central window 9.00 um "
                                   "(curved inside the window)")
    check_linear_window(smoothed)


def test_a_raster_curved_inside_its_window_is_refused_in_one_line_naming_both_lengths():
    r = raster(range_m=R, lines=4, rate_hz=100, fs_hz=40e3, shape="rounded", bandwidth_hz=2000.0)
    with pytest.raises(ConfigError, match=r"^raster shape 'rounded' at 100 Hz is linear over 8\.63 um of X, shorter "
                                          r"than its 9\.00 um central window: an image would have unevenly spaced "
                                          r"samples across its pixels; use shape 'triangle' or 'smoothed'$") as exc:
        check_linear_window(r)
    assert "\n" not in str(exc.value)
