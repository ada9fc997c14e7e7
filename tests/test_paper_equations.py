"""nanoscan.paper against the paper's printed text (issue 15 item 9: no arithmetic on literals).

The oracle is the paper's own typeset equations and Table 1, quoted verbatim below from
``shared/seed/yong-liu-moheimani-hinf-xy-stage.txt`` (lines 115-129 and 173-178), parsed here by
a small independent reader of the LaTeX. A typo in ``nanoscan/paper.py`` (a coefficient, a sign,
an exponent) makes these fail; so does a change of the preset's first modes away from Eq. (2)/(3).
"""
import re

import numpy as np
import pytest

from nanoscan import paper

# Verbatim from the paper (shared/seed, lines 115, 117, 123, 125, 129).
PRINTED = {
    "gxx": r"G_{xx}(s) = \frac{1.563s^2 - 3.623 \times 10^4 s + 4.851 \times 10^8}{s^2 + 340.4s + 2.84 \times 10^8} \quad (2)",
    "gyy": r"G_{yy}(s) = \frac{-1.492s^2 + 3.459 \times 10^4 s - 4.632 \times 10^8}{s^2 + 344.3s + 2.905 \times 10^8} \quad (3)",
    "w_bpx": r"W_{bpx} = \frac{52464.6s}{s^2 + 848.2s + 2.878 \times 10^8} \times \frac{s^2 + 2133s + 5.54 \times 10^8}"
             r"{s^2 + 8796s + 1.934 \times 10^9} \quad (4)",
    "w_bpy": r"W_{bpy} = \frac{48757.6s}{s^2 + 678.6s + 2.878 \times 10^8} \times \frac{s^2 + 2938s + 7.461 \times 10^8}"
             r"{s^2 + 8796s + 1.934 \times 10^9} \quad (5)",
    "w_p": r"W_p = \frac{0.3162s + 6283}{s + 19.87} \quad (6)",
}
# Verbatim from Table 1 (lines 175-178) and Sec. 3/4 (lines 69, 89).
TABLE1 = "\t40Hz\t60Hz\t100Hz\nOpen loop\t7.7\t11.9\t27.8\nClosed loop\t5.0\t5.1\t5.4"
SEC4_RESONANCES = "The three resonance frequencies occur at 2.7kHz, 6kHz and 7.6kHz."
SEC3_RATE = "A sampling frequency of 40kHz was chosen"


def _poly(tex: str) -> np.ndarray:
    """Return the coefficients (highest power first) of a printed polynomial in s."""
    tex = tex.replace(" ", "").replace(r"\times10^", "e")
    terms = re.findall(r"([+-]?[0-9.]*(?:e[0-9]+)?)(s(?:\^([0-9]))?)?", tex)
    coef: dict[int, float] = {}
    for num, s, power in terms:
        if not num and not s:
            continue
        value = float(num) if num not in ("", "+", "-") else float(num + "1")
        coef[int(power) if power else (1 if s else 0)] = value
    return np.array([coef.get(k, 0.0) for k in range(max(coef), -1, -1)])


def _printed_tf(tex: str):
    """Return (num, den) of the printed product of fractions."""
    body = tex.split("=", 1)[1].split(r"\quad")[0]
    num, den = np.array([1.0]), np.array([1.0])
    for n, d in re.findall(r"\\frac\{([^}]*)\}\{([^}]*)\}", body):
        num, den = np.polymul(num, _poly(n)), np.polymul(den, _poly(d))
    return num, den


@pytest.mark.parametrize("name", sorted(PRINTED))
def test_every_model_and_weight_is_the_printed_one(name):
    num, den = _printed_tf(PRINTED[name])
    tf = getattr(paper, name)()
    assert np.allclose(np.asarray(tf.num[0][0], float), num, rtol=1e-12, atol=0)
    assert np.allclose(np.asarray(tf.den[0][0], float), den, rtol=1e-12, atol=0)


def test_the_parser_reads_what_is_printed():
    assert _poly(r"1.563s^2 - 3.623 \times 10^4 s + 4.851 \times 10^8").tolist() == [1.563, -3.623e4, 4.851e8]
    assert _poly("52464.6s").tolist() == [52464.6, 0.0]
    assert _poly("s + 19.87").tolist() == [1.0, 19.87]


@pytest.mark.parametrize("axis,eq", [("x", "gxx"), ("y", "gyy")])
def test_preset_first_mode_is_at_the_poles_of_the_printed_model(axis, eq):
    """The first mode of each axis (frequency, damping) comes from the poles of Eq. (2)/(3)."""
    import nanoscan.stage as st

    _, den = _printed_tf(PRINTED[eq])
    p = np.roots(den)
    wn, zeta = abs(p[0]), -p[0].real / abs(p[0])
    mode = st.load("yong2009").modes_of(axis)[0]
    assert mode.freq_hz == pytest.approx(wn / (2 * np.pi), abs=0.01)   # the preset prints 2 decimals
    assert mode.damping == pytest.approx(zeta, abs=5e-5)                # ... and 4 for damping
    # and near the paper's "2.7kHz" of Sec. 4 (printed to two figures)
    printed_khz = float(re.findall(r"([0-9.]+)kHz", SEC4_RESONANCES)[0])
    assert abs(mode.freq_hz / 1e3 - printed_khz) <= 0.05


def test_printed_models_have_complex_rhp_zeros_and_the_dc_gain_signs():
    for eq, sign in (("gxx", 1), ("gyy", -1)):
        num, den = _printed_tf(PRINTED[eq])
        z = getattr(paper, eq)().zeros()
        assert np.allclose(np.sort_complex(np.asarray(z)), np.sort_complex(np.roots(num)), rtol=1e-10)
        assert np.all(np.asarray(z).real > 0) and np.all(np.abs(np.asarray(z).imag) > 0)
        assert np.sign(getattr(paper, eq)().dcgain()) == sign == np.sign(num[-1] / den[-1])


def test_band_pass_weights_peak_near_the_first_resonance():
    """Eq. (4)/(5): the band-pass weights have their largest gain at the first modes (about 2.7 kHz)."""
    f = np.linspace(1000, 5000, 40001)
    printed_khz = float(re.findall(r"([0-9.]+)kHz", SEC4_RESONANCES)[0])
    for name in ("w_bpx", "w_bpy"):
        g = np.abs(getattr(paper, name)()(2j * np.pi * f))
        assert f[np.argmax(g)] / 1e3 == pytest.approx(printed_khz, rel=0.02)


def test_performance_weight_dc_and_high_frequency_gain():
    num, den = _printed_tf(PRINTED["w_p"])
    wp = paper.w_p()
    assert wp.dcgain() == pytest.approx(num[-1] / den[-1], rel=1e-12)
    assert abs(wp(1j * 1e9)) == pytest.approx(num[0] / den[0], rel=1e-6)


def test_table1_and_constants_are_the_printed_ones():
    rows = [r.split("\t") for r in TABLE1.splitlines()]
    rates = [int(c.removesuffix("Hz")) for c in rows[0][1:]]
    assert paper.TABLE1_OPEN_LOOP_NM == dict(zip(rates, map(float, rows[1][1:])))
    assert paper.TABLE1_CLOSED_LOOP_NM == dict(zip(rates, map(float, rows[2][1:])))
    assert paper.SCAN_RATES_HZ == tuple(float(r) for r in rates)
    assert paper.MODES_HZ == tuple(float(v) * 1e3 for v in re.findall(r"([0-9.]+)kHz", SEC4_RESONANCES))
    assert paper.SAMPLE_RATE_HZ == float(re.search(r"([0-9.]+)kHz", SEC3_RATE).group(1)) * 1e3


# Verbatim from Sec. 3 and 4 (lines 65, 73, 93).
SEC3_DRIVE = ("These actuators operate over a voltage range of 0 to 100V and produce a maximum stage motion of "
              r"$25\mu\text{m}$ at each axis. ... an equivalent voltage gain of 20. A voltage amplifier with a gain "
              "of -20 was used to drive the Y-axis piezoelectric stack actuators.")
SEC3_SENSOR = r"each with a static gain of $2.5\mu\text{m}/\text{V}$"
SEC4_BIAS = "These actuators are biased at 40V"


def test_drive_constants_are_the_printed_ones():
    lo, hi = map(float, re.search(r"range of ([0-9.]+) to ([0-9.]+)V", SEC3_DRIVE).groups())
    assert paper.ACTUATOR_RANGE_V == (lo, hi)
    travel_um = float(re.search(r"\$([0-9.]+)\\mu\\text\{m\}\$ at each axis", SEC3_DRIVE).group(1))
    assert paper.TRAVEL_M == pytest.approx(travel_um * 1e-6, rel=1e-15)
    assert paper.AMPLIFIER_GAIN["x"] == float(re.search(r"equivalent voltage gain of ([-0-9.]+)\.", SEC3_DRIVE).group(1))
    assert paper.AMPLIFIER_GAIN["y"] == float(re.search(r"with a gain of ([-0-9.]+) was used", SEC3_DRIVE).group(1))
    assert paper.ACTUATOR_BIAS_V == float(re.search(r"biased at ([0-9.]+)V", SEC4_BIAS).group(1))
    assert paper.SENSOR_GAIN_M_PER_V == pytest.approx(float(re.search(r"\$([0-9.]+)\\mu", SEC3_SENSOR).group(1)) * 1e-6,
                                                      rel=1e-15)
