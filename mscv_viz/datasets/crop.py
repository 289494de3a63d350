"""A window of a stereo sample, for fast previews (`app.py --crop`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mscv_viz.datasets.sample import StereoSample
from mscv_viz.errors import InputError


def crop_sample(sample: StereoSample, height: int, width: int) -> StereoSample:
    """The bottom-centre height x width window of a sample (calibration's principal point moved
    with it), for fast previews: KITTI's ground truth lies in the lower part of the image."""
    H, W = sample.shape
    if not (16 <= height <= H and 16 <= width <= W):
        raise InputError(f"--crop {height}x{width}: must lie within the {H}x{W} image (and be at least 16x16)")
    y0, x0 = H - height, (W - width) // 2

    def cut(a):
        return None if a is None else np.ascontiguousarray(a[y0 : y0 + height, x0 : x0 + width])

    calib = sample.calib
    if calib is not None:
        calib = replace(calib, cx_px=calib.cx_px - x0, cy_px=calib.cy_px - y0)
    return replace(
        sample,
        left=cut(sample.left),
        right=cut(sample.right),
        disparity=cut(sample.disparity),
        disparity_noc=cut(sample.disparity_noc),
        disparity_right=cut(sample.disparity_right),
        obj_map=cut(sample.obj_map),
        calib=calib,
        meta={**sample.meta, "crop": (y0, x0, height, width)},
    )
