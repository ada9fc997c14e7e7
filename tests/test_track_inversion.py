"""Model inversion: frequency responses against scipy, the stable inverse of a non-minimum-phase
system checked by simulating it with scipy, the band rule, and the drive check."""
from types import SimpleNamespace

import control as ct
import numpy as np
import pytest
import scipy.signal as sig

from nanoscan.errors import ConfigError
from nanoscan.track import inversion, loop as tloop

FS = 40e3


def _nmp_model():
    """2x2 diagonal G = k (1 - s/z) / (1 + s/p)^2 per axis: a right-half-plane zero at z = 2 pi 3 kHz."""
    z, p = 2 * np.pi * 3000.0, 2 * np.pi * 1500.0
    gx = ct.tf([-1.5 / z, 1.5], np.polymul([1 / p, 1], [1 / p, 1]))
    gy = ct.tf([0.8 / z, -0.8], np.polymul([1 / p, 1], [1 / p, 1]))
    sx, sy = ct.tf2ss(gx), ct.tf2ss(gy)
    return ct.append(sx, sy), (gx, gy)


def _wire_stage():
    """A stub with ideal sensors (no low-pass, no delay) and unit sensor gain."""
    sen = SimpleNamespace(lowpass_hz=1e4, lowpass_order=0, delay_s=0.0)
    axes = {a: SimpleNamespace(sensor=sen) for a in ("x", "y")}
    return SimpleNamespace(axes=axes, sensor_gain=lambda a: 1.0)


def test_continuous_frf_matches_scipy_freqresp():
    model, (gx, gy) = _nmp_model()
    f = np.array([1.0, 50.0, 700.0, 2900.0, 9000.0])
    G = tloop.continuous_frf(model, f)
    for a, g in enumerate((gx, gy)):
        num, den = np.asarray(g.num[0][0]), np.asarray(g.den[0][0])
        _, h = sig.freqs(num, den, worN=2 * np.pi * f)
        np.testing.assert_allclose(G[:, a, a], h, rtol=1e-10)
    np.testing.assert_allclose(G[:, 0, 1], 0, atol=1e-12)


def test_discrete_frf_matches_scipy_dfreqresp():
    Kd = ct.c2d(ct.tf2ss(ct.tf([1.0, 300.0], [1.0, 50.0, 2e5])), 1 / FS, "tustin")
    f = np.array([3.0, 120.0, 1500.0, 15000.0])
    H = tloop.discrete_frf(Kd, f, 1 / FS)[:, 0, 0]
    _, h = sig.dfreqresp((np.asarray(Kd.A), np.asarray(Kd.B), np.asarray(Kd.C), np.asarray(Kd.D), 1 / FS),
                         w=2 * np.pi * f / FS)
    np.testing.assert_allclose(H, h, rtol=1e-9)


@pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")
def test_stable_inverse_of_nonminimum_phase_plant_reproduces_the_aim_in_scipy():
    """u = G_d^-1 r over the whole signal; scipy's ZOH model of G driven by u gives r back (a causal
    inverse of this G would be unstable: its zero is in the right half plane)."""
    model, (gx, gy) = _nmp_model()
    loop = tloop.Loop(model=model, controller=None, fs_hz=FS, delay_samples=0)
    n = 8000
    t = np.arange(n) / FS
    w = np.clip((t - 0.02) / 0.1, 0, 1)
    env = np.sin(np.pi * w) ** 2                                # smooth burst, zero at both ends
    ref = np.column_stack([env * np.sin(2 * np.pi * 400 * t), env * np.cos(2 * np.pi * 250 * t) * 0.5])
    band = inversion.Band(pass_hz=5000.0, stop_hz=6000.0)
    ff = inversion.inversion_feedforward(loop, _wire_stage(), ref, band, injection="plant")
    for a, g in enumerate((gx, gy)):
        d = sig.cont2discrete((np.asarray(g.num[0][0]), np.asarray(g.den[0][0])), 1 / FS, method="zoh")
        _, y = sig.dlti(np.squeeze(d[0]), d[1], dt=1 / FS).output(ff.u_ff_v[:, a], t=t)[:2]
        y = np.squeeze(y)
        # the loop model's hold term (half a sample and the sinc) is what scipy's ZOH discretization does
        err = y[1000:7000] - ref[1000:7000, a]
        assert np.max(np.abs(err)) < 2e-3 * np.max(np.abs(ref[:, a]))
    np.testing.assert_allclose(ff.reference_m, ff.aim_m)


def test_reference_injection_inverts_T_on_the_model(yong2009, paper_design):
    """T (model) applied to the reference-path signal gives back the aim in band (frequency-domain check)."""
    model = yong2009.linear(pade_order=6)
    loop = tloop.make_loop(model, paper_design.controller, yong2009)
    band = inversion.Band(pass_hz=1500.0, stop_hz=2000.0)
    n = 16000
    t = np.arange(n) / FS
    env = np.sin(np.pi * np.clip((t - 0.05) / 0.3, 0, 1)) ** 2
    ref = np.column_stack([env * 1e-6 * np.sin(2 * np.pi * 300 * t), env * 0.5e-6 * np.sin(2 * np.pi * 170 * t)])
    ff = inversion.inversion_feedforward(loop, yong2009, ref, band, injection="reference")
    sg = np.array([yong2009.sensor_gain(a) for a in ("x", "y")])
    R, A = np.fft.rfft(ff.reference_m / sg, axis=0), np.fft.rfft(ff.aim_m / sg, axis=0)
    f = np.fft.rfftfreq(n, 1 / FS)
    keep = (f > 50) & (f < 1000) & (np.abs(A).max(axis=1) > 1e-3 * np.abs(A).max())
    T = loop.responses(f[keep])["T"]
    V = np.einsum("nab,nb->na", T, R[keep])
    assert np.max(np.abs(V - A[keep])) < 0.02 * np.abs(A[keep]).max()


def test_band_stops_where_the_coherence_drops(yong2009, paper_design):
    """FRF data whose coherence falls below 0.8 from 600 Hz cannot vouch for the model there."""
    from nanoscan.formats.frf_csv import FRF

    model = yong2009.linear(pade_order=6)
    loop = tloop.make_loop(model, paper_design.controller, yong2009)
    f = np.linspace(10, 10000, 2000)
    coh = np.ones((f.size, 2, 2))
    coh[f >= 600] = 0.5
    frf = FRF(freq_hz=f, G=tloop.continuous_frf(model, f), coherence=coh)
    band = inversion.choose_band(loop, frf=frf)
    assert band.stop_hz <= 600 * 1.02
    wide = inversion.choose_band(loop, frf=None)
    assert wide.stop_hz > band.stop_hz
    inside = wide.freq_hz < wide.stop_hz
    assert np.all(wide.delta[inside] < inversion.DELTA_MAX)


def test_drive_beyond_the_actuator_limits_is_refused_with_the_excess(yong2009):
    drive = np.zeros((100, 2))
    drive[10, 0] = 4.0                      # X: u in [-2, 3] V on yong2009 (20 x, bias 40 V of 0..100 V)
    with pytest.raises(ConfigError, match=r"rate_hz 540: the feedforward needs u_x in \[0.00, 4.00\] V.*by 40 %"):
        inversion.check_drive(yong2009, drive, 540.0)
    inversion.check_drive(yong2009, drive * 0.5, 540.0)


def test_unknown_injection_and_reference_without_controller_are_refused():
    model, _ = _nmp_model()
    loop = tloop.Loop(model=model, controller=None, fs_hz=FS)
    band = inversion.Band(1000.0, 1200.0)
    with pytest.raises(ConfigError, match="injection must be one of plant, reference; got 'input'"):
        inversion.inversion_feedforward(loop, _wire_stage(), np.zeros((10, 2)), band, injection="input")
    with pytest.raises(ConfigError, match="needs a controller"):
        inversion.inversion_feedforward(loop, _wire_stage(), np.zeros((10, 2)), band, injection="reference")
