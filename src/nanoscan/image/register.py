"""Registration of an image on the sample: the lateral displacement that best explains it.

``register_on_sample`` finds d = (dx, dy) minimising the mean of
(image(x, y) - sample(x + dx, y + dy))^2 over the valid pixels: where the image shows the
sample at x + d, the tip was at x + d when the image put it at x. Both the image and the
shifted sample are low-passed alike (Gaussian, ``SMOOTH_PX``) first. Then the best whole-pixel
shift over a search range (sum of squared differences for every shift at once by FFT
correlation), then a continuous least-squares refinement (``scipy.optimize.least_squares``)
around it. An axis along which the sample does not vary (a line grating's lines) cannot be
registered; its displacement is reported as 0 and ``identified`` says so. On a periodic
sample a displacement is only known modulo the period: the search stays within half of it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.optimize import least_squares
from scipy.signal import correlate

from nanoscan.image.samples import Sample

#: An axis counts as structured when its share of the image's gradient energy exceeds this (our
#: choice: far above rounding, 1e-16, far below any real structure).
STRUCTURE_SHARE = 1e-6
#: Both images are low-passed (Gaussian, this sigma in pixels; our choice) before they are compared:
#: a symmetric blur moves no feature, and it hides how sharply the scan rendered the edges.
SMOOTH_PX = 1.0


@dataclass(frozen=True)
class Registration:
    """Result of :func:`register_on_sample`.

    Attributes
    ----------
    shift_m : (2,) tuple
        Displacement (dx, dy) [m] of the true tip position from the pixel position.
    identified : (2,) tuple of bool
        Whether the sample's structure determines dx, dy (else that component is 0).
    residual_rms_m : float
        RMS height difference of the low-passed images left after the shift [m].
    """

    shift_m: tuple
    identified: tuple
    residual_rms_m: float


def structured_axes(ideal_h: np.ndarray, mask: np.ndarray | None = None) -> tuple[bool, bool]:
    """Return (x varies, y varies) of a height image: each axis' share of the squared differences.

    Parameters
    ----------
    ideal_h : (ny, nx) array
        Heights [m].
    mask : (ny, nx) bool array, optional
        Only differences between two pixels of the mask count (default all).

    Returns
    -------
    (bool, bool)
        Whether each axis carries more than ``STRUCTURE_SHARE`` of the squared differences.
    """
    mask = np.ones(ideal_h.shape, bool) if mask is None else mask
    e = []
    for ax in (1, 0):
        both = mask[:, 1:] & mask[:, :-1] if ax == 1 else mask[1:, :] & mask[:-1, :]
        e.append(float(np.sum(np.diff(ideal_h, axis=ax)[both] ** 2)))
    ex, ey = e
    tot = ex + ey
    if tot == 0:
        return False, False
    return ex > STRUCTURE_SHARE * tot, ey > STRUCTURE_SHARE * tot


def _coarse(img, mask, x_m, y_m, sample: Sample, search_px: tuple, centre_px: tuple) -> tuple[int, int]:
    """Return the whole-pixel shift (a, b) in the search box with the least sum of squared differences."""
    dx, dy = x_m[1] - x_m[0], y_m[1] - y_m[0]
    sx, sy = search_px
    cx, cy = centre_px
    xs = x_m[0] + (np.arange(-sx, x_m.size + sx) + cx) * dx
    ys = y_m[0] + (np.arange(-sy, y_m.size + sy) + cy) * dy
    P = gaussian_filter(sample.height_at(xs[None, :], ys[:, None]), SMOOTH_PX, mode="nearest")
    m = mask.astype(float)
    mi = m * img
    cross = correlate(P, mi, mode="valid", method="fft")
    energy = correlate(P ** 2, m, mode="valid", method="fft")
    ssd = energy - 2 * cross          # + sum(m img^2), the same for every shift
    b, a = np.unravel_index(int(np.argmin(ssd)), ssd.shape)
    return int(a - sx + cx), int(b - sy + cy)


def register_on_sample(img: np.ndarray, x_m: np.ndarray, y_m: np.ndarray, sample: Sample, *, mask=None,
                       search_m: tuple = (math.inf, math.inf), centre_m: tuple = (0.0, 0.0)) -> Registration:
    """Return the :class:`Registration` of the image ``img`` (pixel centres x_m, y_m) on ``sample``.

    Parameters
    ----------
    img : (ny, nx) array
        Heights [m].
    x_m, y_m : arrays
        Pixel centres [m] (regular grid).
    sample : Sample
    mask : (ny, nx) bool array, optional
        Pixels to use (default all).
    search_m : (2,) tuple
        Largest |dx|, |dy| searched about ``centre_m`` [m]; also bounded by a quarter of the
        image and by half the sample's period.
    centre_m : (2,) tuple
        Centre of the search [m].

    Returns
    -------
    Registration
    """
    mask = np.ones(img.shape, bool) if mask is None else mask
    pix = (float(x_m[1] - x_m[0]), float(y_m[1] - y_m[0]))
    X, Y = np.meshgrid(x_m, y_m)
    ideal = sample.height_at(X, Y)
    ok = structured_axes(ideal, mask)
    search, centre = [], []
    for k, n in enumerate((x_m.size, y_m.size)):
        lim = min(search_m[k], n * pix[k] / 4)
        if sample.period_m[k]:
            lim = min(lim, sample.period_m[k] / 2 - pix[k])
        search.append(int(max(lim, 0) // pix[k]) if ok[k] else 0)
        centre.append(int(round(centre_m[k] / pix[k])) if ok[k] else 0)
    img = gaussian_filter(img, SMOOTH_PX, mode="nearest")
    a, b = _coarse(img, mask, x_m, y_m, sample, tuple(search), tuple(centre))
    free = [k for k in range(2) if ok[k]]
    p0 = np.array([a, b], dtype=float)

    scale = max(float(np.std(img[mask])), 1e-300)   # residuals in units of the image's spread

    def resid(q):
        p = p0.copy()
        p[free] = q
        model = gaussian_filter(sample.height_at(X + p[0] * pix[0], Y + p[1] * pix[1]), SMOOTH_PX, mode="nearest")
        return (img - model)[mask] / scale

    p = p0.copy()
    if free:
        sol = least_squares(resid, p0[free], bounds=(p0[free] - 1.5, p0[free] + 1.5), diff_step=1e-3, x_scale=1.0)
        p[free] = sol.x
    res = resid(p[free]) if free else resid(np.zeros(0))
    return Registration((p[0] * pix[0], p[1] * pix[1]), tuple(bool(v) for v in ok),
                        float(scale * np.sqrt(np.mean(res ** 2))))
