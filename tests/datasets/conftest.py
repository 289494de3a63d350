"""Helpers for dataset tests: tiny files in the datasets' formats and a photometric check."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mscv_viz.datasets.sample import StereoSample


def write_rgb(path: Path, height: int = 6, width: int = 8, seed: int = 0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    cv2.imwrite(str(path), image)
    return path


def write_gray(path: Path, array: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), array)
    return path


def warp_errors(sample: StereoSample) -> tuple[float, float]:
    """Mean |left(x) - right(x - d)| with the ground truth and with d = 0, over pixels with ground truth."""
    left, right = sample.left.astype(np.float32), sample.right.astype(np.float32)
    disp = sample.disparity
    ys, xs = np.nonzero(np.isfinite(disp))
    xr = np.round(xs - disp[ys, xs]).astype(int)
    keep = (xr >= 0) & (xr < left.shape[1])
    ys, xs, xr = ys[keep], xs[keep], xr[keep]
    with_gt = np.abs(left[ys, xs] - right[ys, xr]).mean()
    without = np.abs(left[ys, xs] - right[ys, xs]).mean()
    return float(with_gt), float(without)


@pytest.fixture
def assert_gt_aligns():
    """Asserts that the right image warped by the ground truth matches the left far better than d = 0."""

    def check(sample: StereoSample, factor: float = 1.5) -> None:
        with_gt, without = warp_errors(sample)
        assert with_gt * factor < without, (with_gt, without)

    return check
