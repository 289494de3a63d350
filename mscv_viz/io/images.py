"""Reading and writing stereo images as (H, W, 3) uint8 RGB, whatever the file holds.

Grayscale is replicated, alpha dropped, 16-bit scaled to 8-bit (each conversion logged at INFO).
Missing, empty, truncated and non-image files raise InputError naming the file.
"""

from __future__ import annotations

import logging
import os
import struct
from pathlib import Path

import cv2
import numpy as np

from mscv_viz.errors import InputError
from mscv_viz.io.atomic import atomic_write

logger = logging.getLogger(__name__)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_COLOUR_TYPES = {0: "grayscale", 2: "RGB", 3: "palette", 4: "grayscale+alpha", 6: "RGBA"}
MAX_PIXELS = 1 << 28  # refuse absurd header sizes before allocating


def read_bytes(path: str | os.PathLike) -> bytes:
    """The whole file; InputError when it is missing, unreadable or empty."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    if not data:
        raise InputError(f"{path}: empty file")
    return data


def png_header(data: bytes, path: str | os.PathLike) -> tuple[int, int, int, str]:
    """(width, height, bit depth, colour type name) from a PNG's IHDR chunk; InputError if not a
    PNG, if the header is corrupt or if the file has no IEND chunk (truncated)."""
    if data[:8] != PNG_SIGNATURE:
        raise InputError(f"{path}: not a PNG file (bad signature)")
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise InputError(f"{path}: truncated PNG (no IHDR chunk)")
    width, height, depth, colour = struct.unpack(">IIBB", data[16:26])
    if colour not in PNG_COLOUR_TYPES or depth not in (1, 2, 4, 8, 16):
        raise InputError(f"{path}: bad PNG header (colour type {colour}, bit depth {depth})")
    if width == 0 or height == 0 or width * height > MAX_PIXELS:
        raise InputError(f"{path}: bad PNG size {width}x{height}")
    if data.rfind(b"IEND", -1024) < 0:
        raise InputError(f"{path}: truncated PNG (no IEND chunk)")
    return width, height, depth, PNG_COLOUR_TYPES[colour]


def decode_image(data: bytes, path: str | os.PathLike) -> np.ndarray:
    """cv2.imdecode(IMREAD_UNCHANGED) after format checks; InputError instead of None or cv2.error.

    PNGs get their header checked, JPEGs must end with the end-of-image marker (libjpeg would
    otherwise return a silently grey-filled truncated image).
    """
    if data[:8] == PNG_SIGNATURE:
        png_header(data, path)
    elif data[:3] == b"\xff\xd8\xff" and not data.rstrip(b"\x00\r\n ").endswith(b"\xff\xd9"):
        raise InputError(f"{path}: truncated JPEG (no end-of-image marker)")
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as e:
        raise InputError(f"{path}: cannot decode image ({str(e).strip().splitlines()[-1]})") from None
    if image is None or image.size == 0:
        raise InputError(f"{path}: not an image OpenCV can decode (corrupt, truncated or another format)")
    return image


def to_rgb8(image: np.ndarray, path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a decoded OpenCV image (gray, BGR or BGRA; uint8 or uint16)."""
    done = []
    if image.dtype == np.uint16:
        image = ((image.astype(np.uint32) + 128) // 257).astype(np.uint8)
        done.append("16-bit scaled to 8-bit")
    elif image.dtype != np.uint8:
        raise InputError(f"{path}: unsupported pixel type {image.dtype} (expected 8- or 16-bit)")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
        done.append("grayscale replicated to RGB")
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
        done.append("alpha channel dropped")
    elif image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    else:
        raise InputError(f"{path}: unsupported number of channels {image.shape[2]}")
    if done:
        _say_once(path, ", ".join(done))
    return image


_SAID: set[tuple[str, str]] = set()


def _say_once(path: str | os.PathLike, what: str) -> None:
    """Log a conversion once for the images under one folder two levels up (a dataset's pairs sit
    one folder each under it): a training run reads thousands of them."""
    where = str(Path(path).resolve().parent.parent)
    if (where, what) in _SAID:
        return
    _SAID.add((where, what))
    logger.info("%s: %s (further images under %s alike: not repeated)", path, what, where)


def read_image(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8 RGB image from PNG, JPEG or any format OpenCV reads."""
    return to_rgb8(decode_image(read_bytes(path), path), path)


def read_pair(left: str | os.PathLike, right: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Both views as (H, W, 3) uint8 RGB; InputError if their sizes differ."""
    left_image, right_image = read_image(left), read_image(right)
    if left_image.shape != right_image.shape:
        (hl, wl), (hr, wr) = left_image.shape[:2], right_image.shape[:2]
        raise InputError(f"left and right images differ in size: {left} is {wl}x{hl}, {right} is {wr}x{hr}")
    return left_image, right_image


def write_encoded_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """PNG-encode an array in OpenCV's channel order (gray, BGR) and write it atomically."""
    try:
        ok, buf = cv2.imencode(".png", image)
    except cv2.error as e:
        raise InputError(f"{path}: cannot encode PNG ({str(e).strip().splitlines()[-1]})") from None
    if not ok:
        raise InputError(f"{path}: cannot encode PNG from {image.dtype} array of shape {image.shape}")
    with atomic_write(path) as f:
        f.write(buf.tobytes())


def write_png(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB (or (H, W) uint8 gray) image as PNG, atomically."""
    array = np.asarray(array)
    if array.dtype != np.uint8 or not (array.ndim == 2 or (array.ndim == 3 and array.shape[2] == 3)):
        raise InputError(f"{path}: write_png needs (H, W, 3) or (H, W) uint8, got {array.dtype} {array.shape}")
    write_encoded_png(path, cv2.cvtColor(array, cv2.COLOR_RGB2BGR) if array.ndim == 3 else array)
