"""The KITTI devkit's treatment of missing predictions before scoring: density and filling.

A prediction is valid where it is finite and >= 0 (the devkit's `isValid`); invalid pixels are
filled by its background interpolation (`ops.hole_filling.kitti_interpolate`, the pure NumPy
reference: scoring never runs the native kernels).
"""

from __future__ import annotations

import numpy as np

from mscv_viz.ops.hole_filling import kitti_interpolate, valid_prediction

__all__ = ["density", "fill_prediction", "kitti_interpolate", "valid_prediction"]


def density(disp: np.ndarray, where: np.ndarray | None = None) -> float:
    """Fraction (0..1) of valid predictions, over all pixels or over the pixels of mask `where`
    (the devkit's density is over pixels with ground truth)."""
    valid = valid_prediction(disp)
    if where is not None:
        valid = valid[where]
    return float(valid.mean()) if valid.size else 0.0


def fill_prediction(disp: np.ndarray) -> np.ndarray:
    """`kitti_interpolate`, then 0 where even the devkit's rule finds nothing (empty rows between
    valid rows, or no valid pixel at all), so every metric sees a finite prediction."""
    out = kitti_interpolate(disp)
    out[np.isnan(out)] = 0.0
    return out
