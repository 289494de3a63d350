"""Classical baseline: OpenCV semi-global block matching with the project's fixed settings."""

from __future__ import annotations

import cv2
import numpy as np

from mscv_viz.errors import InputError

SGBM_NUM_DISP = 192
SGBM_BLOCK = 5
SGBM_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "sgbm3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "sgbm-filtered": cv2.STEREO_SGBM_MODE_SGBM,
}
# "sgbm-filtered": MODE_SGBM with the post-filters of OpenCV's own stereo_match sample: a
# uniqueness test (the best cost 10 % below the second best) and speckle removal (blobs under
# 100 px whose disparity varies by <= 2 px are dropped). On the validation pairs (docs/weights.md)
# (scripts/compare_methods.py --methods sgbm sgbm-filtered) KITTI 2015 D1-all 17.26 vs 20.67 %,
# KITTI 2012 Out-All-3 12.03 vs 13.66 %; both are offered as baselines.
SGBM_FILTERS = {"sgbm-filtered": {"uniquenessRatio": 10, "speckleWindowSize": 100, "speckleRange": 2}}


def make_sgbm(mode: str = "sgbm", num_disp: int = SGBM_NUM_DISP) -> cv2.StereoSGBM:
    """StereoSGBM: 192 disparities, block 5, P1 = 8*3*25, P2 = 32*3*25 (3 channels, 5x5 block);
    "sgbm-filtered" adds the uniqueness and speckle filters (SGBM_FILTERS)."""
    if mode not in SGBM_MODES:
        raise ValueError(f"unknown SGBM mode {mode!r}; choose {', '.join(SGBM_MODES)}")
    return cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=num_disp,
        blockSize=SGBM_BLOCK,
        P1=8 * 3 * SGBM_BLOCK**2,
        P2=32 * 3 * SGBM_BLOCK**2,
        mode=SGBM_MODES[mode],
        **SGBM_FILTERS.get(mode, {}),
    )


def sgbm_disparity(
    left: np.ndarray, right: np.ndarray, mode: str = "sgbm", num_disp: int = SGBM_NUM_DISP
) -> np.ndarray:
    """Disparity of a rectified pair with OpenCV SGBM.

    left, right: (H, W, 3) uint8 RGB. Returns (H, W) float32 pixels; NaN where SGBM gives no
    match (OpenCV's invalid value, and the leftmost num_disp columns it cannot search).
    """
    if left.shape[1] <= num_disp + SGBM_BLOCK // 2:
        raise InputError(
            f"image is {left.shape[1]} px wide: SGBM with {num_disp} disparities needs more than "
            f"{num_disp + SGBM_BLOCK // 2} px"
        )
    raw = make_sgbm(mode, num_disp).compute(
        cv2.cvtColor(left, cv2.COLOR_RGB2BGR), cv2.cvtColor(right, cv2.COLOR_RGB2BGR)
    )
    disparity = raw.astype(np.float32) / 16.0  # OpenCV returns fixed point with 4 fractional bits
    disparity[raw < 0] = np.nan
    return disparity


def sgbm_padded(left: np.ndarray, right: np.ndarray, mode: str, num_disp: int = SGBM_NUM_DISP) -> np.ndarray:
    """`sgbm_disparity` with both views padded on the left by `num_disp` replicated columns
    first, so the leftmost columns are searched too (their out-of-view guesses are kept)."""
    pad = num_disp + SGBM_BLOCK
    grow = lambda image: cv2.copyMakeBorder(image, 0, 0, pad, 0, cv2.BORDER_REPLICATE)  # noqa: E731
    return sgbm_disparity(grow(left), grow(right), mode, num_disp)[:, pad:]


def sgbm_confident_disparity(
    left: np.ndarray, right: np.ndarray, num_disp: int = SGBM_NUM_DISP, max_diff: float = 1.0
) -> np.ndarray:
    """SGBM disparity kept only where it is left-right consistent: proxy labels for real pairs.

    left, right: (H, W, 3) uint8 RGB. Returns (H, W) float32 pixels, NaN where SGBM found no
    match, where the right view's own SGBM disparity at x - d disagrees by more than `max_diff`
    px, or where x - d falls off the right image. Both views are padded (`sgbm_padded`), so the
    leftmost columns are searched too (their out-of-view guesses then fail the check). Uses
    "sgbm-filtered" (uniqueness and speckle filters): fewer, surer labels.
    """
    from mscv_viz.baselines.census_sgm import left_right_consistent

    d_left = sgbm_padded(left, right, "sgbm-filtered", num_disp)
    # The right view's disparity: SGBM on the mirrored pair, mirrored back.
    d_right = sgbm_padded(right[:, ::-1].copy(), left[:, ::-1].copy(), "sgbm-filtered", num_disp)[:, ::-1]
    keep = left_right_consistent(d_left, d_right, max_diff)
    return np.where(keep, d_left, np.nan).astype(np.float32)
