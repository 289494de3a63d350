"""Filling a disparity map's holes by the KITTI devkit's background interpolation, vectorised.

A disparity is valid where it is finite and >= 0 (the devkit's `isValid`; a true 0 is valid,
which is also what the KITTI PNG writer keeps by storing it as 1/256). The devkit fills the
invalid pixels of a prediction before scoring it (`metrics.interpolation.fill_prediction`);
the network's pixels that fail its left-right check (`ops.consistency`) are filled by the same
rule (`fill_inconsistent`), as SGM's holes are. Pure NumPy: inference runs the native twin of
`fill_inconsistent` (accel.operators: the same values, one pass per row in native code).
"""

from __future__ import annotations

import numpy as np


def valid_prediction(disp: np.ndarray) -> np.ndarray:
    """(H, W) bool: finite and >= 0."""
    disp = np.asarray(disp)
    return np.isfinite(disp) & (disp >= 0)


def kitti_interpolate(disp: np.ndarray) -> np.ndarray:
    """(H, W) float32 with invalid pixels filled as the devkit's `interpolateBackground` does.

    Rows: an invalid run between two valid pixels takes the smaller of the two (background)
    disparities; runs at a row's ends take the nearest valid value. Columns (then only rows with no
    valid pixel at all are left): top rows take the first valid row below, bottom rows the last
    valid row above. Rows with no valid pixel between valid rows stay NaN, as in the devkit;
    an image without any valid pixel is returned all NaN.
    """
    disp = np.asarray(disp, dtype=np.float32)
    valid = valid_prediction(disp)
    H, W = disp.shape
    cols = np.arange(W, dtype=np.int32)  # int32: the running max / min are 4x faster than on int64
    prev = np.maximum.accumulate(np.where(valid, cols, np.int32(-1)), axis=1)  # last valid column at or left of x
    reversed_next = np.where(valid[:, ::-1], cols[::-1], np.int32(W))
    nxt = np.minimum.accumulate(reversed_next, axis=1)[:, ::-1]  # first valid column at or right of x
    offsets = (np.arange(H, dtype=np.int64) * W)[:, None]
    flat = disp.ravel()
    left = flat.take(np.clip(prev, 0, W - 1) + offsets)
    right = flat.take(np.clip(nxt, 0, W - 1) + offsets)
    has_left, has_right = prev >= 0, nxt < W
    fill = np.where(has_left & has_right, np.minimum(left, right), np.where(has_left, left, right))
    out = np.where(valid, disp, np.where(has_left | has_right, fill, np.nan)).astype(np.float32)
    row_valid = valid.any(axis=1)
    if row_valid.any():
        first, last = np.argmax(row_valid), H - 1 - np.argmax(row_valid[::-1])
        out[:first] = out[first]
        out[last + 1 :] = out[last]
    return out


def fill_inconsistent(disparity: np.ndarray, consistent: np.ndarray) -> np.ndarray:
    """(H, W) float32: inconsistent pixels replaced by the devkit's background interpolation of
    the consistent ones; where a row offers nothing (no consistent pixel in the image), the
    network's own disparity stays."""
    holes = np.where(consistent, disparity, np.nan).astype(np.float32)
    filled = kitti_interpolate(holes)
    return np.where(np.isfinite(filled), filled, disparity).astype(np.float32)


def apply_consistency(disparity: np.ndarray, consistent: np.ndarray | None, fill: bool = True) -> np.ndarray:
    """(H, W) float32 prediction from a network disparity and its left-right verdicts: the
    inconsistent pixels filled (`fill_inconsistent`) or NaN (fill=False, the holes SGBM leaves);
    unchanged where there are no verdicts (None)."""
    if consistent is None:
        return disparity
    if fill:
        return fill_inconsistent(disparity, consistent)
    return np.where(consistent, disparity, np.nan).astype(np.float32)
