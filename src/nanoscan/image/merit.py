"""Figures of merit of an image against the ideal one, and the grating pitch by FFT.

All over the centred square ``window_m`` (the raster's central 90 %, the square inscribed in
a spiral's disc) and the valid pixels only:

- ``rms_height_error``: RMS of image - ideal (the sample at the pixel centres);
- ``shift``: the displacement of the whole window registered on the sample averaged over
  one pixel (:func:`nanoscan.image.register.register_on_sample`);
- ``distortion``: RMS length of the displacements of ``blocks`` x ``blocks`` tiles, each
  registered on the sample on its own (the global shift included: it is lateral error too);
- ``ncc``: the normalized cross-correlation of the registered image with the sample (the
  pixel-averaged sample at the pixel centres moved by the global shift): 1 for a perfect image
  wherever it sits, lower for an image whose heights are wrong (a Lissajous checkerboard). It
  scores the picture a microscopist sees, with the lateral error left to ``shift`` and
  ``distortion``; :func:`rank` orders images by it.
- trace-retrace shift: the difference of the trace's and the retrace's global shifts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from nanoscan.image.form import Image
from nanoscan.image.register import register_on_sample
from nanoscan.image.samples import Sample

#: Tiles per side for the distortion (our choice: 4 x 4 tiles of 29 x 29 pixels in the window of a
#: 128-pixel image, each wider than a 2 um grating period on a 10 um scan).
DISTORTION_BLOCKS = 4
#: Tiles are registered within this many pixels of the global shift (our choice: 312 nm on a
#: 10 um, 128-pixel image, well above the tile-to-tile differences seen on yong2009).
BLOCK_SEARCH_PX = 4


@dataclass(frozen=True)
class FiguresOfMerit:
    """Figures of merit of one image (metres).

    Attributes
    ----------
    rms_height_error_m : float
    shift_m : (2,) tuple
        Global displacement (dx, dy) of the window.
    distortion_m : float
        RMS length of the tiles' displacements.
    block_shift_m : (B, B, 2) array
        Displacement of each tile (row = Y tile, column = X tile).
    identified : (2,) tuple of bool
        Whether the sample determines dx, dy.
    window_m : float
        Side of the window used.
    ncc : float
        Normalized cross-correlation of the registered image with the sample, in [-1, 1].
    valid_fraction : float
        Fraction of the image's pixels that are valid.
    """

    rms_height_error_m: float
    shift_m: tuple
    distortion_m: float
    block_shift_m: np.ndarray
    identified: tuple
    window_m: float
    ncc: float = math.nan
    valid_fraction: float = 1.0

    def to_dict_nm(self) -> dict:
        """Return the figures in nm (JSON-ready; an unidentified component is null)."""
        def nm(v, ok=True):
            return float(v) * 1e9 if ok and math.isfinite(v) else None
        return {"rms_height_error_nm": nm(self.rms_height_error_m), "distortion_nm": nm(self.distortion_m),
                "shift_x_nm": nm(self.shift_m[0], self.identified[0]),
                "shift_y_nm": nm(self.shift_m[1], self.identified[1]), "window_nm": nm(self.window_m),
                "ncc_registered": float(self.ncc) if math.isfinite(self.ncc) else None,
                "valid_fraction": float(self.valid_fraction)}


def window_mask(image: Image, window_m: float) -> np.ndarray:
    """Return the (ny, nx) mask of valid pixels whose centres lie in the centred square ``window_m``.

    Parameters
    ----------
    image : Image
    window_m : float
        Side of the square [m].

    Returns
    -------
    (ny, nx) bool array
    """
    half = window_m / 2 * (1 + 1e-12)
    inside = (np.abs(image.y_m)[:, None] <= half) & (np.abs(image.x_m)[None, :] <= half)
    return inside & image.valid


def _blocks(mask: np.ndarray, blocks: int):
    """Yield (row slice, column slice) of ``blocks`` x ``blocks`` tiles of the mask's bounding box."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    re = np.linspace(rows[0], rows[-1] + 1, blocks + 1).astype(int)
    ce = np.linspace(cols[0], cols[-1] + 1, blocks + 1).astype(int)
    for j in range(blocks):
        for i in range(blocks):
            yield j, i, slice(re[j], re[j + 1]), slice(ce[i], ce[i + 1])


def filled(image: Image) -> np.ndarray:
    """Return the image's heights with each invalid (NaN) pixel given its nearest valid pixel's height.

    For the registration's low-pass only: the figures of merit themselves skip invalid pixels.
    """
    h = np.asarray(image.height_m, dtype=float)
    bad = ~image.valid | ~np.isfinite(h)
    if not bad.any() or bad.all():
        return np.where(bad, 0.0, h)
    idx = distance_transform_edt(bad, return_distances=False, return_indices=True)
    return h[tuple(idx)]


def ncc(a: np.ndarray, b: np.ndarray) -> float:
    """Return the normalized cross-correlation sum((a - mean a)(b - mean b)) / sqrt(sum (a - mean a)^2 sum (b - mean b)^2).

    NaN when either has no spread.
    """
    a = np.asarray(a, float) - np.mean(a)
    b = np.asarray(b, float) - np.mean(b)
    den = math.sqrt(float(np.sum(a * a)) * float(np.sum(b * b)))
    return float(np.sum(a * b)) / den if den > 0 else math.nan


def rank(merits: dict) -> list:
    """Return the names of ``merits`` (name -> FiguresOfMerit) best first: by ``ncc``, then the height error."""
    def key(name):
        f = merits[name]
        return (-(f.ncc if math.isfinite(f.ncc) else -2.0), f.rms_height_error_m)
    return sorted(merits, key=key)


def figures_of_merit(image: Image, sample: Sample, window_m: float, *, blocks: int = DISTORTION_BLOCKS) -> FiguresOfMerit:
    """Return the :class:`FiguresOfMerit` of ``image`` against ``sample`` over the window.

    Parameters
    ----------
    image : Image
    sample : Sample
        The sample that was scanned (its values at the pixel centres are the ideal image).
    window_m : float
        Side of the centred square used [m].
    blocks : int
        Tiles per side for the distortion.

    Returns
    -------
    FiguresOfMerit
    """
    mask = window_mask(image, window_m)
    X, Y = np.meshgrid(image.x_m, image.y_m)
    err = (image.height_m - sample.height_at(X, Y))[mask]
    rms = float(np.sqrt(np.mean(err ** 2)))
    pix = image.pixel_m
    # Registered on the sample averaged over a pixel: the cost is then smooth in the shift.
    smooth = sample.blurred(*pix)
    img = filled(image)
    glob = register_on_sample(img, image.x_m, image.y_m, smooth, mask=mask)
    moved = sample.height_at(X + glob.shift_m[0], Y + glob.shift_m[1])      # as the ideal image samples it
    score = ncc(image.height_m[mask], moved[mask])
    local = np.zeros((blocks, blocks, 2))
    for j, i, rs, cs in _blocks(mask, blocks):
        reg = register_on_sample(img[rs, cs], image.x_m[cs], image.y_m[rs], smooth, mask=mask[rs, cs],
                                 search_m=(BLOCK_SEARCH_PX * pix[0], BLOCK_SEARCH_PX * pix[1]), centre_m=glob.shift_m)
        local[j, i] = reg.shift_m
    dist = float(np.sqrt(np.mean(np.sum(local ** 2, axis=2)))) if any(glob.identified) else math.nan
    return FiguresOfMerit(rms, glob.shift_m, dist, local, glob.identified, float(window_m), score,
                          image.valid_fraction)


def trace_retrace_shift_m(trace: FiguresOfMerit, retrace: FiguresOfMerit) -> float:
    """Return |shift(trace) - shift(retrace)| [m] over the identified axes (NaN if none).

    Parameters
    ----------
    trace, retrace : FiguresOfMerit

    Returns
    -------
    float
    """
    ok = [k for k in range(2) if trace.identified[k] and retrace.identified[k]]
    if not ok:
        return math.nan
    return float(math.hypot(*[trace.shift_m[k] - retrace.shift_m[k] for k in ok]))


def grating_pitch_fft(image: Image, window_m: float, axis: str = "x", *, zero_pad: int = 64) -> float:
    """Return the period [m] of the strongest spatial frequency along ``axis`` (FFT of the window).

    Each row (axis "x") or column ("y") of the window, mean removed, Hann-windowed and
    zero-padded ``zero_pad`` times, gives a power spectrum; their mean has its peak
    (above the lowest 1.5 cycles per window) refined by a parabola through the log power of
    the three bins around it.

    Parameters
    ----------
    image : Image
    window_m : float
        Side of the centred square used [m].
    axis : {"x", "y"}
    zero_pad : int

    Returns
    -------
    float
        Period [m].
    """
    mask = window_mask(image, window_m)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    sub = image.height_m[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
    d = image.pixel_m[0]
    if axis == "y":
        sub, d = sub.T, image.pixel_m[1]
    n = sub.shape[1]
    z = (sub - sub.mean(axis=1, keepdims=True)) * np.hanning(n)[None, :]
    nfft = int(2 ** math.ceil(math.log2(n * zero_pad)))
    p = np.mean(np.abs(np.fft.rfft(z, nfft, axis=1)) ** 2, axis=0)
    f = np.fft.rfftfreq(nfft, d)
    lo = int(np.searchsorted(f, 1.5 / (n * d)))
    k = lo + int(np.argmax(p[lo:-1]))
    la, lb, lc = np.log(p[k - 1:k + 2] + 1e-300)
    frac = 0.5 * (la - lc) / (la - 2 * lb + lc) if (la - 2 * lb + lc) != 0 else 0.0
    return 1.0 / ((k + frac) * (f[1] - f[0]))
