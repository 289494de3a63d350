"""KITTI's PNG formats: uint16 disparity (value / 256, 0 = no data) and the uint8 object map.

The PNG header is checked before decoding, so an 8-bit or colour file is refused with a message
saying what was found.
"""

from __future__ import annotations

import os

import numpy as np

from mscv_viz.errors import InputError
from mscv_viz.io.images import decode_image, png_header, read_bytes, write_encoded_png

KITTI_DISPARITY_SCALE = 256.0


def read_gray_png(path: str | os.PathLike, depths: tuple[int, ...] = (8, 16)) -> np.ndarray:
    """The raw values of a single-channel PNG as (H, W) uint8 or uint16, refusing other kinds."""
    data = read_bytes(path)
    width, height, depth, colour = png_header(data, path)
    if colour != "grayscale" or depth not in depths:
        wanted = " or ".join(f"{d}-bit" for d in depths)
        raise InputError(f"{path}: expected a {wanted} grayscale PNG, found {depth}-bit {colour}")
    image = decode_image(data, path)
    if image.shape != (height, width):
        raise InputError(f"{path}: decoded shape {image.shape} does not match the header's {width}x{height}")
    return image


def read_kitti_disparity(path: str | os.PathLike) -> np.ndarray:
    """(H, W) float32 disparity in pixels from a KITTI uint16 PNG (value / 256); 0 -> NaN."""
    raw = read_gray_png(path, depths=(16,))
    disp = raw.astype(np.float32) / np.float32(KITTI_DISPARITY_SCALE)
    disp[raw == 0] = np.nan
    return disp


def encode_kitti_disparity(disp: np.ndarray) -> np.ndarray:
    """(H, W) uint16 of round(d * 256) clipped to 1..65535; NaN, inf and negative -> 0 (invalid).

    A true 0 is written as 1 (1/256 px) so that it stays a valid pixel, as in the KITTI devkit.
    """
    disp = np.asarray(disp, dtype=np.float64)
    valid = np.isfinite(disp) & (disp >= 0)
    scaled = np.round(np.where(valid, disp, 0.0) * KITTI_DISPARITY_SCALE)
    return np.where(valid, np.clip(scaled, 1, 65535), 0).astype(np.uint16)


def write_kitti_disparity(path: str | os.PathLike, disp: np.ndarray) -> None:
    """Write (H, W) disparity in pixels as a KITTI uint16 PNG (see `encode_kitti_disparity`), atomically."""
    disp = np.asarray(disp)
    if disp.ndim != 2 or disp.size == 0:
        raise InputError(f"{path}: disparity must be a non-empty (H, W) array, got shape {disp.shape}")
    write_encoded_png(path, encode_kitti_disparity(disp))


def read_obj_map(path: str | os.PathLike) -> np.ndarray:
    """KITTI 2015 object map: (H, W) uint8, 0 = background, > 0 = foreground object id."""
    raw = read_gray_png(path, depths=(8, 16))
    if raw.dtype != np.uint8:
        if raw.max() > 255:
            raise InputError(f"{path}: object map ids above 255 (found {int(raw.max())})")
        raw = raw.astype(np.uint8)
    return raw
