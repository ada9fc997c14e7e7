"""Model-inversion feedforward over the whole known scan (a non-causal, stable inverse).

The scan is known in advance: lead-in, raster, and (for the computation only) a smooth
return to rest. Extended that way the signal is periodic, so its DFT is exact, and the
inverse of the loop at every DFT bin is the stable inverse of the model: right-half-plane
zeros become anti-causal parts of the inverse's impulse response, which lands in the lead-in
(pre-actuation) rather than growing without bound. ``docs/tracking.md`` derives the two
injection points:

* ``"plant"``: u_ff = Q G_d^-1 v_aim, loop reference = v_aim; then e = 0 where the model is
  right and feedback corrects the rest through S.
* ``"reference"``: loop reference = v_aim + Q (T^-1 - I) v_aim; then v = T r = v_aim in band.

v_aim is the sensor's own response to the reference (the sensor chain of the stage file): a
true motion equal to the reference makes the sensor read exactly v_aim. Q is the zero-phase
band filter of :func:`choose_band`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.fft as sfft

from nanoscan.errors import ConfigError
from nanoscan.stage.model import AXES
from nanoscan.track.loop import Loop, continuous_frf, sensor_response

INJECTIONS = ("plant", "reference")
DELTA_MAX = 0.9          # largest relative model error inside the band: the inverse still removes 10 %
MIN_COHERENCE = 0.8      # direct-channel coherence below which the FRF data cannot vouch for the model
PERTURBATION = 0.10      # the stage spread the band must survive: resonances and gains +-10 % (issue 12)
PASS_FRACTION = 0.8      # Q is flat up to 0.8 x stop, a raised-cosine roll-off to 0 at stop
LEAD_OUT_S = 0.02        # smooth return to rest appended for the periodic extension [s]
U_MARGIN = 0.95          # predicted drive must stay within 95 % of the actuator limits


@dataclass(frozen=True)
class Band:
    """The band of the inverse: Q = 1 below ``pass_hz``, raised cosine to 0 at ``stop_hz``.

    Attributes
    ----------
    pass_hz, stop_hz : float
        Edges of the roll-off [Hz].
    reason : str
        One line: what limited the band.
    freq_hz, delta : ndarray
        The relative model error bound the choice was made on, per frequency.
    """

    pass_hz: float
    stop_hz: float
    reason: str = ""
    freq_hz: np.ndarray = field(default=None, repr=False)
    delta: np.ndarray = field(default=None, repr=False)

    def q(self, freq_hz) -> np.ndarray:
        """Return the (real, zero-phase) band filter Q at ``freq_hz`` (|f| used)."""
        f = np.abs(np.asarray(freq_hz, dtype=float))
        s = np.clip((f - self.pass_hz) / max(self.stop_hz - self.pass_hz, 1e-12), 0.0, 1.0)
        return 0.5 * (1.0 + np.cos(np.pi * s))


def _fit_and_coherence_error(model, frf, freq_hz) -> np.ndarray:
    """Return the (n, 2) relative fit error of the model against the FRF data (inf where coherence is low).

    The residual |G_model - G_data| / |G_data| of each direct channel, its worst over 11
    neighbouring points (the data's scatter is part of it), interpolated onto ``freq_hz``; where
    the data's coherence is below ``MIN_COHERENCE`` the data cannot vouch for the model and
    the error counts as infinite. Beyond the data's range it is infinite too.
    """
    f_req = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    if frf is None:
        return np.zeros((f_req.size, 2))
    f = np.asarray(frf.freq_hz, dtype=float)
    Gm = continuous_frf(model, f)
    out = np.zeros((f.size, 2))
    for a in range(2):
        g = frf.G[:, a, a]
        out[:, a] = np.abs(Gm[:, a, a] - g) / np.maximum(np.abs(g), 1e-300)
        if frf.coherence is not None:
            out[frf.coherence[:, a, a] < MIN_COHERENCE, a] = np.inf
    pad = np.pad(out, ((5, 5), (0, 0)), mode="edge")
    sm = np.lib.stride_tricks.sliding_window_view(pad, 11, axis=0).max(axis=-1)
    res = np.column_stack([np.interp(f_req, f, sm[:, a], left=sm[0, a], right=np.inf) for a in range(2)])
    res[f_req > f[-1]] = np.inf
    return res


def model_error(loop: Loop, freq_hz, *, frf=None, injection: str = "plant") -> np.ndarray:
    """Return the (n,) bound on the relative error of the inverted loop response at ``freq_hz``.

    delta(f) = max over the +-10 % spread of resonances and gains of |1 - H_pert / H| (H = P
    for plant injection, T for reference injection; diagonal entries, worst axis), plus the
    model's relative fit error against the FRF data (infinite where the coherence is low).

    Parameters
    ----------
    loop : Loop
        The loop model.
    freq_hz : (n,) array
        Frequencies [Hz].
    frf : nanoscan.formats.FRF, optional
        The measured FRF the model was fitted to (without it only the spread counts).
    injection : {"plant", "reference"}
        Which response the inverse inverts.

    Returns
    -------
    (n,) ndarray
    """
    key = "P" if injection == "plant" else "T"
    nom = loop.responses(freq_hz)[key]
    worst = np.zeros(np.size(freq_hz))
    for fs_hz in (1 - PERTURBATION, 1 + PERTURBATION):
        for gs in (1 - PERTURBATION, 1 + PERTURBATION):
            H = loop.perturbed(fs_hz, gs).responses(freq_hz)[key]
            for a in range(2):
                worst = np.maximum(worst, np.abs(1.0 - H[:, a, a] / nom[:, a, a]))
    return worst + _fit_and_coherence_error(loop.model, frf, freq_hz).max(axis=1)


def choose_band(loop: Loop, *, frf=None, injection: str = "plant", delta_max: float = DELTA_MAX) -> Band:
    """Return the :class:`Band` of the inverse: up to where the model error bound reaches ``delta_max``.

    Inside the band the feedforward leaves at most ``delta`` of the error it removes, and a
    learning filter L = H^-1 keeps |1 - L H_true| <= delta < 1 (monotone convergence); the
    first frequency where the bound reaches ``delta_max`` is the stop edge.

    Parameters
    ----------
    loop : Loop
        The loop model.
    frf : FRF, optional
        The FRF data of the identification (fit error, coherence).
    injection : {"plant", "reference"}
        The inverted response.
    delta_max : float
        Largest accepted relative error, in (0, 1).

    Returns
    -------
    Band
    """
    f = np.geomspace(10.0, 0.45 * loop.fs_hz, 600)
    d = model_error(loop, f, frf=frf, injection=injection)
    over = np.nonzero(d >= delta_max)[0]
    if over.size == 0:
        stop, why = f[-1], f"the model error stays below {delta_max:g} up to 0.45 fs"
    elif over[0] == 0:
        raise ConfigError(f"model error bound is {d[0]:.2f} at {f[0]:g} Hz, above delta_max {delta_max:g}: "
                          "the model cannot be inverted (identify it again)")
    else:
        stop = f[over[0]]
        why = (f"model error bound (+-{PERTURBATION:.0%} resonances and gains, fit, coherence) reaches "
               f"{delta_max:g} at {stop:.0f} Hz")
    return Band(pass_hz=PASS_FRACTION * stop, stop_hz=stop, reason=why, freq_hz=f, delta=d)


def _extend(reference_m: np.ndarray, fs_hz: float) -> np.ndarray:
    """Return the reference followed by a raised-cosine return to rest and zeros (periodic extension)."""
    n_out = int(round(LEAD_OUT_S * fs_hz))
    s = (np.arange(n_out) + 1.0) / n_out
    back = reference_m[-1][None, :] * (0.5 * (1.0 + np.cos(np.pi * s)))[:, None]
    total = sfft.next_fast_len(reference_m.shape[0] + 2 * n_out, real=True)
    out = np.zeros((total, 2))
    out[:reference_m.shape[0]] = reference_m
    out[reference_m.shape[0]:reference_m.shape[0] + n_out] = back
    return out


@dataclass(frozen=True)
class Feedforward:
    """A feedforward over one whole scan (lead-in included), ready for the simulator.

    Attributes
    ----------
    reference_m : (M, 2) ndarray
        Reference for the loop [m] (the sensor-aim, or the inverse-T reference).
    u_ff_v : (M, 2) ndarray or None
        Plant-input feedforward [V] (``"plant"`` injection), else None.
    aim_m : (M, 2) ndarray
        The sensor's response to the scan reference [m]: what the reading should be.
    drive_v : (M, 2) ndarray
        Predicted drive u = G_d^-1 (band-limited aim) [V] (the check against the limits).
    injection : str
        "plant" or "reference".
    band : Band
        The band of the inverse.
    """

    reference_m: np.ndarray
    u_ff_v: np.ndarray | None
    aim_m: np.ndarray
    drive_v: np.ndarray
    injection: str
    band: Band


def inversion_feedforward(loop: Loop, stage, reference_m, band: Band, *, injection: str = "plant") -> Feedforward:
    """Return the :class:`Feedforward` that makes the true motion follow ``reference_m`` in ``band``.

    Parameters
    ----------
    loop : Loop
        The loop model (identified plant, controller, hold, delay).
    stage : nanoscan.stage.Stage
        The stage (its sensor chain defines the aim; its sensor gains convert metres to volts).
    reference_m : (M, 2) array
        The whole scan reference, lead-in first [m] (``nanoscan.scan.raster_scan.scan_reference``).
    band : Band
        Band of the inverse (:func:`choose_band`).
    injection : {"plant", "reference"}
        Where the feedforward enters.

    Returns
    -------
    Feedforward

    Raises
    ------
    ConfigError
        For an unknown injection or a reference-path inverse without a controller.
    """
    if injection not in INJECTIONS:
        raise ConfigError(f"injection must be one of {', '.join(INJECTIONS)}; got {injection!r}")
    if injection == "reference" and loop.controller is None:
        raise ConfigError("injection 'reference' inverts the closed loop T and needs a controller; got none")
    ref = np.asarray(reference_m, dtype=float)
    m = ref.shape[0]
    sg = np.array([stage.sensor_gain(a) for a in AXES])
    ext = _extend(ref, loop.fs_hz) / sg
    R = sfft.rfft(ext, axis=0)
    f = sfft.rfftfreq(ext.shape[0], 1.0 / loop.fs_hz)
    aim = R * sensor_response(stage, f)
    inb = np.nonzero(f < band.stop_hz)[0]
    q = band.q(f[inb])[:, None]
    resp = loop.responses(f[inb])
    drive = np.zeros_like(aim)
    drive[inb] = q * np.linalg.solve(resp["G"], aim[inb][:, :, None])[:, :, 0]
    def back(X):
        return sfft.irfft(X, n=ext.shape[0], axis=0)[:m]

    aim_t, drive_t = back(aim), back(drive)
    if injection == "plant":
        r_loop, u_ff = aim_t, drive_t
    else:
        corr = np.zeros_like(aim)
        corr[inb] = q * (np.linalg.solve(resp["T"], aim[inb][:, :, None])[:, :, 0] - aim[inb])
        r_loop, u_ff = back(aim + corr), None
    return Feedforward(reference_m=r_loop * sg, u_ff_v=u_ff, aim_m=aim_t * sg, drive_v=drive_t,
                       injection=injection, band=band)


def check_drive(stage, drive_v: np.ndarray, rate_hz: float) -> None:
    """Raise a one-line ConfigError if the predicted drive leaves the actuator or DAC limits.

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The stage (amplifier limits, DAC range).
    drive_v : (M, 2) array
        Predicted amplifier-input voltage u [V] about the bias.
    rate_hz : float
        The scan rate (named in the message).

    Raises
    ------
    ConfigError
        Naming the axis, the needed peak, the limit and the excess in percent.
    """
    dac = stage.converters.range_v
    for a, ax in enumerate(AXES):
        lo, hi = stage.axes[ax].amplifier.u_limits()
        lo, hi = max(lo, -dac) * U_MARGIN, min(hi, dac) * U_MARGIN
        peak_hi, peak_lo = float(drive_v[:, a].max()), float(drive_v[:, a].min())
        over = max(peak_hi / hi if peak_hi > 0 else 0.0, peak_lo / lo if peak_lo < 0 else 0.0)
        if over > 1.0:
            raise ConfigError(f"rate_hz {rate_hz:g}: the feedforward needs u_{ax} in [{peak_lo:.2f}, {peak_hi:.2f}] V, "
                              f"beyond the actuator limits [{lo:.2f}, {hi:.2f}] V (95 % of range) by "
                              f"{(over - 1) * 100:.0f} %; lower the rate or the range")
