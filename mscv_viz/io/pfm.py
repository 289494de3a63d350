"""PFM (portable float map), the format of Scene Flow and Middlebury 2014 disparities.

Layout: ``PF`` (3 channels) or ``Pf`` (1 channel), a newline, ``width height``, a newline, the scale
(its sign gives the byte order: negative = little endian), a newline, then float32 rows stored
bottom-up.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mscv_viz.errors import InputError
from mscv_viz.io.atomic import atomic_write


def _line(data: bytes, start: int, path: Path, what: str) -> tuple[str, int]:
    """The text of the line starting at `start` and the offset just after its newline."""
    end = data.find(b"\n", start, start + 256)
    if end < 0:
        shown = data[start : start + 20]
        raise InputError(f"{path}: bad PFM {what} {shown!r} (no end of line)")
    try:
        return data[start:end].decode("ascii").strip(), end + 1
    except UnicodeDecodeError:
        raise InputError(f"{path}: bad PFM {what} {data[start:end][:20]!r} (not ASCII)") from None


def read_pfm(path: str | os.PathLike, allow_nonfinite: bool = False) -> np.ndarray:
    """Read a PFM file as float32, (H, W) for ``Pf`` or (H, W, 3) for ``PF``, rows top-down.

    Raises InputError for a bad header, dimensions line, scale, byte count or (unless
    `allow_nonfinite`) NaN / inf values.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    if not data:
        raise InputError(f"{path}: empty file")
    header, pos = _line(data, 0, path, "header")
    if header not in ("PF", "Pf"):
        raise InputError(f"{path}: bad PFM header {header[:20]!r} (expected 'PF' or 'Pf')")
    channels = 3 if header == "PF" else 1
    dims, pos = _line(data, pos, path, "dimensions line")
    fields = dims.split()
    if len(fields) != 2 or not all(f.isdigit() and int(f) > 0 for f in fields):
        raise InputError(f"{path}: bad PFM dimensions line {dims[:40]!r} (expected 'width height' > 0)")
    width, height = int(fields[0]), int(fields[1])
    scale_text, pos = _line(data, pos, path, "scale")
    try:
        scale = float(scale_text)
    except ValueError:
        scale = float("nan")
    if not np.isfinite(scale) or scale == 0:
        raise InputError(f"{path}: bad PFM scale {scale_text[:40]!r} (expected a non-zero number)")
    expected = width * height * channels * 4
    if len(data) - pos != expected:
        raise InputError(
            f"{path}: wrong byte count: {width}x{height}x{channels} float32 needs {expected} bytes "
            f"of data, found {len(data) - pos}"
        )
    dtype = "<f4" if scale < 0 else ">f4"
    shape = (height, width, 3) if channels == 3 else (height, width)
    array = np.frombuffer(data, dtype=dtype, offset=pos).reshape(shape)[::-1].astype(np.float32)
    if not allow_nonfinite and not np.isfinite(array).all():
        bad = int((~np.isfinite(array)).sum())
        raise InputError(f"{path}: {bad} non-finite values (NaN or inf); pass allow_nonfinite=True to keep them")
    return array


def write_pfm(path: str | os.PathLike, array: np.ndarray, scale: float = 1.0) -> None:
    """Write a (H, W) or (H, W, 3) array (also (H, W, 1)) as a little-endian PFM, atomically."""
    array = np.asarray(array)
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[:, :, 0]
    if not (array.ndim == 2 or (array.ndim == 3 and array.shape[2] == 3)) or array.size == 0:
        raise InputError(f"{path}: PFM needs a non-empty (H, W) or (H, W, 3) array, got shape {array.shape}")
    if not np.isfinite(scale) or scale == 0:
        raise InputError(f"{path}: bad PFM scale {scale!r} (expected a non-zero number)")
    header = "PF" if array.ndim == 3 else "Pf"
    height, width = array.shape[:2]
    with atomic_write(path) as f:
        f.write(f"{header}\n{width} {height}\n{-abs(scale):g}\n".encode("ascii"))
        f.write(np.ascontiguousarray(array[::-1], dtype="<f4").tobytes())
