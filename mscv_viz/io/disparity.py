"""Disparity files by suffix: .pfm (float), .npy (float), .png (KITTI uint16 or scaled uint8).

Everything comes back as (H, W) float32 pixels with NaN where there is no disparity.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mscv_viz.errors import InputError
from mscv_viz.io.atomic import atomic_write, check_writable
from mscv_viz.io.images import decode_image, png_header, read_bytes
from mscv_viz.io.kitti_png import KITTI_DISPARITY_SCALE, read_gray_png, write_kitti_disparity
from mscv_viz.io.pfm import read_pfm, write_pfm

DISPARITY_SUFFIXES = (".pfm", ".npy", ".png")


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in DISPARITY_SUFFIXES:
        raise InputError(f"{path}: unknown disparity suffix {suffix!r} (expected .pfm, .npy or .png)")
    return suffix


def _read_npy(path: Path) -> np.ndarray:
    try:
        array = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (OSError, ValueError, EOFError, MemoryError) as e:
        raise InputError(f"{path}: not a readable .npy array ({str(e).splitlines()[0][:80]})") from None
    if not isinstance(array, np.ndarray) or array.dtype.kind not in "fiu":
        raise InputError(f"{path}: .npy disparity must hold numbers, found {getattr(array, 'dtype', type(array))}")
    squeezed = array.squeeze()
    if squeezed.ndim != 2 or array.ndim > 3:
        raise InputError(f"{path}: .npy disparity must be (H, W), found shape {array.shape}")
    return squeezed.astype(np.float32)


def _png_values(path: Path) -> np.ndarray:
    """A disparity PNG's raw values, (H, W) uint8 or uint16: grayscale, or 8-bit RGB with three
    equal channels (some Middlebury 2006 downloads store their truth so); refused otherwise."""
    data = read_bytes(path)
    _, _, depth, colour = png_header(data, path)
    if colour != "RGB" or depth != 8:
        return read_gray_png(path, depths=(8, 16))
    bgr = decode_image(data, path)
    differ = int(np.count_nonzero((bgr[..., 0] != bgr[..., 1]) | (bgr[..., 0] != bgr[..., 2])))
    if differ:
        raise InputError(
            f"{path}: an 8-bit RGB disparity PNG must have three equal channels (grey stored as RGB); "
            f"they differ on {differ} of {bgr.shape[0] * bgr.shape[1]} pixels: a colour-mapped image, not disparity"
        )
    return np.ascontiguousarray(bgr[..., 0])


def read_disparity(path: str | os.PathLike, scale: float | None = None) -> np.ndarray:
    """(H, W) float32 disparity in pixels; NaN where there is none.

    - .pfm, .npy: float values (divided by `scale` if given); NaN / inf -> NaN
      (Middlebury 2014 writes inf for unknown).
    - .png: 16-bit = stored value / (`scale` or 256, KITTI); 8-bit only with `scale`
      (Middlebury 2003: 4, OpenCV Aloe: 1), grey or RGB with three equal channels. 0 -> NaN.
    """
    path = Path(path)
    suffix = _suffix(path)
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise InputError(f"{path}: disparity scale must be a positive number, got {scale!r}")
    if suffix == ".png":
        raw = _png_values(path)
        if raw.dtype == np.uint8 and scale is None:
            raise InputError(f"{path}: 8-bit disparity PNG needs a scale (Middlebury 2003: 4, OpenCV Aloe: 1)")
        disp = raw.astype(np.float32) / np.float32(scale or KITTI_DISPARITY_SCALE)
        disp[raw == 0] = np.nan
        return disp
    if suffix == ".pfm":
        disp = read_pfm(path, allow_nonfinite=True)
        if disp.ndim != 2:
            raise InputError(f"{path}: a 3-channel PFM is not a disparity map")
    else:
        disp = _read_npy(path)
    disp = disp / np.float32(scale) if scale is not None else disp
    disp[~np.isfinite(disp)] = np.nan
    return disp


def check_disparity_output(path: str | os.PathLike) -> None:
    """InputError where `write_disparity` would refuse `path` (its suffix, its folder), checked
    before the disparity is computed."""
    path = Path(path)
    _suffix(path)
    check_writable(path)


def write_disparity(path: str | os.PathLike, disp: np.ndarray) -> None:
    """Write (H, W) disparity in pixels, atomically, in the format its suffix names.

    .pfm: float32 with NaN written as inf (Middlebury's unknown); .npy: float32 as is;
    .png: KITTI uint16 (round(d * 256), a true 0 as 1, NaN / negative as 0 = invalid).
    """
    path = Path(path)
    suffix = _suffix(path)
    disp = np.asarray(disp)
    if disp.ndim != 2 or disp.size == 0 or disp.dtype.kind not in "fiu":
        raise InputError(f"{path}: disparity must be a non-empty numeric (H, W) array, got {disp.dtype} {disp.shape}")
    if suffix == ".png":
        write_kitti_disparity(path, disp)
    elif suffix == ".pfm":
        write_pfm(path, np.where(np.isnan(disp), np.inf, disp).astype(np.float32))
    else:
        with atomic_write(path) as f:
            np.save(f, disp.astype(np.float32), allow_pickle=False)
