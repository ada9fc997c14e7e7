"""The sample SPEC of ``nanoscan image --sample``: ``KIND:key=value,...`` or a height-map file.

``parse_sample(spec, extent_m, pixel_m)`` returns the :class:`~nanoscan.image.samples.Sample`;
every bad input is one :class:`~nanoscan.errors.ConfigError` line naming ``--sample``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image as PILImage

from nanoscan.errors import ConfigError, InputNotFoundError
from nanoscan.image import samples as S
from nanoscan.image.gsf import read_gsf

_RANGES = {  # name: (low, high, low open?) in SI units
    "pitch": (0.0, math.inf), "duty": (0.0, 1.0), "height": (-math.inf, math.inf), "width": (0.0, math.inf),
    "rms": (0.0, math.inf), "corr": (0.0, math.inf), "pixel": (0.0, math.inf), "zscale": (0.0, math.inf),
}


def _value(kind: str, key: str, text: str):
    where = f"--sample {kind}: {key}"
    if key == "axis":
        if text not in S.AXIS_CHOICES:
            raise ConfigError(f"{where} must be one of {', '.join(S.AXIS_CHOICES)}; got {text!r}")
        return text
    if key == "seed":
        if not text.isdigit():
            raise ConfigError(f"{where} must be an integer >= 0; got {text!r}")
        return int(text)
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"{where} must be a number in SI units (e.g. 2e-6); got {text!r}") from None
    lo, hi = _RANGES[key]
    if not (math.isfinite(v) and lo < v < hi) or (key == "height" and v == 0):
        rng = "a finite non-zero number" if key == "height" else f"in ({lo:g}, {hi:g})"
        raise ConfigError(f"{where} must be {rng}; got {text}")
    return v


def _params(kind: str, text: str) -> dict:
    out = dict(S._DEFAULTS[kind])
    given = set()
    for item in filter(None, (t.strip() for t in text.split(","))):
        if "=" not in item:
            raise ConfigError(f"--sample {kind}: parameters are key=value; got {item!r}")
        key, val = (s.strip() for s in item.split("=", 1))
        if key not in out:
            raise ConfigError(f"--sample {kind}: unknown parameter {key!r}; allowed: {', '.join(out)}")
        if key in given:
            raise ConfigError(f"--sample {kind}: {key} is given twice; give each parameter once")
        given.add(key)
        out[key] = _value(kind, key, val)
    return out


#: Lengths of a synthetic sample, in pixels of its map, below which it cannot be imaged:
#: a grating needs two pixels a period (Nyquist), a step one pixel of width.
_MIN_PIXELS = {"pitch": 2.0, "width": 1.0}


def _check_resolvable(kind: str, p: dict, pixel_m: float) -> None:
    for key, n in _MIN_PIXELS.items():
        if key in p and kind != "file" and p[key] < n * pixel_m:
            raise ConfigError(f"--sample {kind}: {key} must be at least {n:g} pixels of the sample map "
                              f"({n * pixel_m:g} m at pixel {pixel_m:g} m); got {p[key]:g}")


def split_spec(spec: str) -> tuple[str, str, dict]:
    """Return (kind, path or "", parameters) of a SPEC.

    Parameters
    ----------
    spec : str
        ``KIND:key=value,...`` or ``PATH[:key=value,...]``.

    Returns
    -------
    (str, str, dict)
        Kind ("grating", "steps", "rough" or "file"), the file path ("" for a synthetic
        kind) and the parameters with their defaults filled in.

    Raises
    ------
    ConfigError
        Unknown kind or parameter, or a bad value.
    """
    spec = str(spec).strip()
    head, _, tail = spec.partition(":")
    if head in S.KINDS:
        return head, "", _params(head, tail)
    path, params = spec, ""
    if ":" in spec and "=" in spec.rsplit(":", 1)[1]:
        path, params = spec.rsplit(":", 1)
    if Path(path).suffix.lower() not in S.FILE_SUFFIXES:
        raise ConfigError(f"--sample: unknown kind {head!r}; allowed: {', '.join(S.KINDS)}, or a "
                          f"{'/'.join(S.FILE_SUFFIXES)} height-map file")
    return "file", path, _params("file", params)


def parse_sample(spec: str, extent_m: float, pixel_m: float, *, map_min_extent_m: float | None = None) -> S.Sample:
    """Return the sample a SPEC describes, on a map at least ``extent_m`` wide.

    Parameters
    ----------
    spec : str
        ``grating:pitch=2e-6,height=20e-9``, ``steps:...``, ``rough:...`` or a file path
        (with ``:pixel=..,zscale=..`` where the file does not carry them).
    extent_m : float
        Side of the square area the sample must cover [m] (the scan plus its overshoot).
    pixel_m : float
        Node spacing of synthetic maps [m].
    map_min_extent_m : float, optional
        Side a height-map file must cover at least [m] (default ``extent_m``); outside
        it the edge heights hold.

    Returns
    -------
    Sample

    Raises
    ------
    ConfigError
        Unknown kind or parameter, a parameter given twice, a value out of range (a pitch
        under two pixels of the map, a step under one), a map with NaNs or too small.
    FileNotFoundError
        A height-map file that does not exist.
    """
    kind, path, p = split_spec(spec)
    _check_resolvable(kind, p, pixel_m)
    if kind == "grating":
        return S.grating(p["pitch"], p["duty"], p["height"], p["axis"], extent_m, pixel_m)
    if kind == "steps":
        return S.steps(p["height"], p["width"], p["axis"], extent_m, pixel_m)
    if kind == "rough":
        return S.rough(p["rms"], p["corr"], p["seed"], extent_m, pixel_m)
    return load_map(path, pixel_m=p["pixel"], zscale=p["zscale"], min_extent_m=extent_m if map_min_extent_m is None else map_min_extent_m)


def _read_png16(path: Path) -> np.ndarray:
    with PILImage.open(path) as im:
        if im.mode not in ("I;16", "I;16B", "I;16L", "I"):
            raise ConfigError(f"--sample {path}: must be a 16-bit greyscale PNG; got PNG mode {im.mode!r}")
        return np.asarray(im, dtype=float)


def _map_array(path: Path, pixel_m, zscale) -> tuple[np.ndarray, float, float]:
    """Return (heights [m], dx, dy) of a map file; rows as stored (row 0 = lowest y)."""
    suffix = path.suffix.lower()
    if suffix == ".gsf":
        f = read_gsf(path)
        ny, nx = f.data.shape
        if not math.isfinite(f.z_scale_m):
            raise ConfigError(f"--sample {path}: ZUnits must be a length unit for a height map")
        return f.data.astype(float) * f.z_scale_m * (zscale or 1.0), f.x_real_m / nx, f.y_real_m / ny
    if pixel_m is None:
        raise ConfigError(f"--sample {path}: a {suffix} map needs its pixel size: {path}:pixel=10e-9")
    if suffix == ".npy":
        try:
            a = np.load(path, allow_pickle=False)
        except ValueError as exc:
            raise ConfigError(f"--sample {path}: not a numeric .npy array ({exc})") from None
        return np.asarray(a, dtype=float) * (zscale or 1.0), pixel_m, pixel_m
    if zscale is None:
        raise ConfigError(f"--sample {path}: a 16-bit PNG needs its height scale in m per count: zscale=1e-12")
    return _read_png16(path) * zscale, pixel_m, pixel_m


def load_map(path, *, pixel_m=None, zscale=None, min_extent_m: float = 0.0) -> S.Sample:
    """Return the height map in the file ``path`` as a :class:`Sample` centred on (0, 0).

    Parameters
    ----------
    path : str or Path
        ``.gsf`` (pixel size from XReal/XRes), ``.npy`` (heights in m) or 16-bit ``.png``.
    pixel_m : float, optional
        Pixel size [m] of .npy and .png maps (required for them).
    zscale : float, optional
        Metres per count of a .png (required) or a factor on .npy/.gsf heights.
    min_extent_m : float
        The map must be at least this wide and high [m].

    Returns
    -------
    Sample

    Raises
    ------
    ConfigError
        NaN or infinite heights, a map smaller than 2 x 2 or than ``min_extent_m``, a
        missing pixel size or scale, a PNG that is not 16-bit greyscale.
    """
    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError(f"--sample: height-map file not found: {path}")
    h, dx, dy = _map_array(path, pixel_m, zscale)
    if h.ndim != 2 or min(h.shape) < 2:
        raise ConfigError(f"--sample {path}: a height map must be 2-D and at least 2 x 2; got shape {h.shape}")
    bad = ~np.isfinite(h)
    if bad.any():
        j, i = np.argwhere(bad)[0]
        raise ConfigError(f"--sample {path}: heights must be finite; got {float(h[j, i])!r} at row {j}, column {i} "
                          f"({int(bad.sum())} such pixels)")
    ny, nx = h.shape
    # a pixel's value at its centre: nodes span (n - 1) spacings
    wx, wy = (nx - 1) * dx, (ny - 1) * dy
    if min(wx, wy) < min_extent_m * (1 - 1e-9):
        raise ConfigError(f"--sample {path}: the map covers {wx * 1e6:.3g} x {wy * 1e6:.3g} um; the scan needs "
                          f"at least {min_extent_m * 1e6:.3g} um on each side")
    return S.Sample(h, dx, dy, -wx / 2, -wy / 2, "file", {"path": str(path), "pixel": dx})
