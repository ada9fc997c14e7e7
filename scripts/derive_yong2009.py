"""Derive the fitted numbers of the `yong2009` preset from the paper's Eq. (2)/(3).

The paper prints 2nd-order design models of the direct paths (Eq. 2, 3) that encode
the measurement chain's phase lag in a large feed-through and complex RHP zeros.
The preset reconstructs each direct path physically:

    G_aa(s) = e^{-s tau} S(s) A(s) [ g1 M1(s) + g2 M2(s) + g3 M3(s) + d ]

with M_i(s) = w_i^2 / (s^2 + 2 z_i w_i s + w_i^2). Fixed by the paper: w1, z1 (the
poles of Eq. 2/3), w2 = 6 kHz, w3 = 7.6 kHz (Sec. 4). Fixed by stated assumptions
(see the preset): S = 2nd-order Butterworth sensor low-pass at 9 kHz, A = 1st-order
amplifier low-pass at 20 kHz, tau = 50 us (two 40 kHz samples), g2 = g3 = -0.2 sign(g1)
with z2 = z3 = 0.015 ("small in magnitude compared with the first resonance"). Fitted
here by least squares on log(G_model / G_eq) over 10 Hz - 4 kHz (outside +-3 % of the
first resonance): g1 and d.

Run: python scripts/derive_yong2009.py   (prints the numbers written into the preset)
"""
import numpy as np
from scipy.optimize import least_squares

EQ2 = ([1.563, -3.623e4, 4.851e8], [1.0, 340.4, 2.84e8])
EQ3 = ([-1.492, 3.459e4, -4.632e8], [1.0, 344.3, 2.905e8])
TAU, F_SENSOR, F_AMP, G23, Z23 = 50e-6, 9e3, 20e3, 0.2, 0.015


def mode(s, w, z):
    return w**2 / (s**2 + 2 * z * w * s + w**2)


def lag(s):
    ws, wa = 2 * np.pi * F_SENSOR, 2 * np.pi * F_AMP
    return np.exp(-s * TAU) * ws**2 / (s**2 + np.sqrt(2) * ws * s + ws**2) * wa / (s + wa)


def fit(num, den):
    w1 = np.sqrt(den[2])
    z1 = den[1] / (2 * w1)
    f = np.geomspace(10, 4000, 600)
    f = f[np.abs(f / (w1 / 2 / np.pi) - 1) > 0.03]
    s = 2j * np.pi * f
    target = np.polyval(num, s) / np.polyval(den, s)
    sg = np.sign(num[2])

    def model(p):
        g1, d = p
        rest = -sg * G23 * (mode(s, 2 * np.pi * 6e3, Z23) + mode(s, 2 * np.pi * 7.6e3, Z23))
        return lag(s) * (g1 * mode(s, w1, z1) + rest + d)

    def res(p):
        r = np.log(model(p) / target)
        return np.r_[r.real, r.imag]

    g1, d = least_squares(res, [sg * 2.2, 0.0]).x
    err = model([g1, d]) / target
    return dict(f1_hz=w1 / 2 / np.pi, zeta1=z1, g1=g1, d=d,
                max_db=np.max(np.abs(20 * np.log10(np.abs(err)))),
                max_deg=np.max(np.abs(np.degrees(np.angle(err)))))


if __name__ == "__main__":
    for name, eq in (("x (Eq. 2)", EQ2), ("y (Eq. 3)", EQ3)):
        r = fit(*eq)
        print(f"{name}: f1 = {r['f1_hz']:.2f} Hz, zeta1 = {r['zeta1']:.5f}, g1 = {r['g1']:.4f}, "
              f"d = {r['d']:.4f}; worst misfit {r['max_db']:.2f} dB, {r['max_deg']:.1f} deg")
