"""The paper's printed models and weights, checked against hand-computed poles and zeros."""
import numpy as np
import pytest

from nanoscan import paper


def _roots_sorted(tf, which):
    r = tf.poles() if which == "p" else tf.zeros()
    return np.sort_complex(np.asarray(r))


def test_gxx_poles_match_hand_computation():
    # Eq. (2) denominator s^2 + 340.4 s + 2.84e8: s = -170.2 +- j sqrt(2.84e8 - 170.2^2)
    wd = np.sqrt(2.84e8 - 170.2**2)
    expected = np.sort_complex(np.array([-170.2 - 1j * wd, -170.2 + 1j * wd]))
    assert np.allclose(_roots_sorted(paper.gxx(), "p"), expected, rtol=1e-12)
    # natural frequency 2682.13 Hz, damping 0.0101
    wn = np.sqrt(2.84e8)
    assert wn / (2 * np.pi) == pytest.approx(2682.13, abs=0.01)
    assert 340.4 / (2 * wn) == pytest.approx(0.0101, abs=5e-5)


def test_gxx_zeros_are_complex_in_right_half_plane():
    # Eq. (2) numerator 1.563 s^2 - 3.623e4 s + 4.851e8: s = (3.623e4 +- j sqrt(4*1.563*4.851e8 - 3.623e4^2)) / (2*1.563)
    re = 3.623e4 / (2 * 1.563)
    im = np.sqrt(4 * 1.563 * 4.851e8 - 3.623e4**2) / (2 * 1.563)
    z = _roots_sorted(paper.gxx(), "z")
    assert np.allclose(z, np.sort_complex(np.array([re - 1j * im, re + 1j * im])), rtol=1e-12)
    assert np.all(z.real > 0)


def test_gyy_has_negative_dc_gain_and_same_structure():
    g = paper.gyy()
    assert g.dcgain() == pytest.approx(-4.632e8 / 2.905e8, rel=1e-12)
    wn = np.sqrt(2.905e8)
    assert wn / (2 * np.pi) == pytest.approx(2712.65, abs=0.01)
    assert np.all(np.asarray(g.zeros()).real > 0)


def test_weights_poles_and_peaks():
    # Eq. (4): second-order factor peaks at sqrt(2.878e8) rad/s = 2700 Hz
    assert np.sqrt(2.878e8) / (2 * np.pi) == pytest.approx(2700.0, abs=1.0)
    poles = np.sort(np.abs(np.asarray(paper.w_bpx().poles())))
    assert np.allclose(poles, np.sort([np.sqrt(2.878e8)] * 2 + [np.sqrt(1.934e9)] * 2), rtol=1e-9)
    # Eq. (6): W_p = (0.3162 s + 6283)/(s + 19.87): DC gain 316.2 (50 dB), HF gain 0.3162 (-10 dB)
    wp = paper.w_p()
    assert wp.dcgain() == pytest.approx(6283 / 19.87, rel=1e-12)
    assert abs(wp(1j * 1e9)) == pytest.approx(0.3162, rel=1e-6)


def test_table1_values_are_the_printed_ones():
    assert paper.TABLE1_OPEN_LOOP_NM == {40: 7.7, 60: 11.9, 100: 27.8}
    assert paper.TABLE1_CLOSED_LOOP_NM == {40: 5.0, 60: 5.1, 100: 5.4}
