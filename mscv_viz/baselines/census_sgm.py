"""Classical baseline and teacher: census cost, 8-path semi-global matching, left-right check.

Hirschmüller's SGM (PAMI 2008) on a census 9 x 7 Hamming cost, the pairing that the
Hirschmüller-Scharstein evaluation of matching costs (PAMI 2009) found the most robust:

1. census 9 x 7 on the grey image (62 bits; bit = centre > neighbour), cost = Hamming distance
   (0..62, lower is better); matches that fall left of the right image get a neutral cost, so
   the paths carry their neighbours' disparities into the leftmost columns;
2. 8-path aggregation by CNES libSGM (`libsgm` on PyPI) with P1 = 10 and an adaptive P2 on the
   image gradient along each path, P2 = max(P1, P2_FLAT / (1 + |I(p) - I(p - r)| / P2_GRADIENT)):
   large jumps are cheap across intensity edges (Hirschmüller's P2' / |I_p - I_q|, softened so a
   one-level step does not halve it);
3. winner-take-all with parabolic sub-pixel refinement, a 3 x 3 median;
4. left-right check: the right view's disparity is read off the same aggregated volume along its
   diagonals (S_R(x, d) = S(x + d, d)), and a pixel is kept where the two agree within 1 px.

Failures are NaN, as OpenCV SGBM's are; the evaluation fills them by the devkit's
interpolation. P1 / P2 are those of Fixstars' libSGM for census 9 x 7 (P1 = 10, P2 = 120).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mscv_viz.errors import InputError

NUM_DISP = 192
CENSUS_ROWS, CENSUS_COLS = 7, 9
CENSUS_BITS = CENSUS_ROWS * CENSUS_COLS - 1  # 62: Hamming costs lie in 0..62
OUT_OF_VIEW_COST = CENSUS_BITS // 2  # x - d < 0: no information, half the worst cost
P1 = 10.0
P2_FLAT = 120.0  # P2 where the image is flat along the path
P2_GRADIENT = 8.0  # grey levels of |I(p) - I(p - r)| that halve P2
LR_MAX_DIFF = 1.0
# libSGM's (row, column) steps of the 8 paths: left-right, top-bottom and the diagonals, both ways.
DIRECTIONS = np.array([[0, 1], [1, 0], [1, 1], [1, -1], [0, -1], [-1, 0], [-1, -1], [-1, 1]], dtype=np.int32)


@dataclass(frozen=True)
class CensusSGMResult:
    """One pair's census-SGM run at full resolution."""

    disparity: np.ndarray  # (H, W) float32 px, NaN where the left-right check failed or x - d < 0
    raw: np.ndarray  # (H, W) float32 px, the sub-pixel winner-take-all before the check
    disparity_right: np.ndarray  # (H, W) float32 px, the right view's winner from the same volume
    census_cost: np.ndarray  # (H, W, D) uint8 Hamming cost (lower is better)
    aggregated: np.ndarray  # (H, W, D) float32 8-path SGM cost (lower is better)


def grey(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB or (H, W) grey -> (H, W) uint8 grey."""
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image


def census_codes(image: np.ndarray) -> np.ndarray:
    """Census 9 x 7 codes of an (H, W) grey image: (H, W) uint64, bit i = centre > neighbour i
    (neighbours in raster order, centre skipped). Replicate border."""
    H, W = image.shape
    ry, rx = CENSUS_ROWS // 2, CENSUS_COLS // 2
    padded = cv2.copyMakeBorder(image, ry, ry, rx, rx, cv2.BORDER_REPLICATE)
    codes = np.zeros((H, W), np.uint64)
    bit = 0
    for dy in range(-ry, ry + 1):
        for dx in range(-rx, rx + 1):
            if dy == dx == 0:
                continue
            neighbour = padded[ry + dy : ry + dy + H, rx + dx : rx + dx + W]
            codes |= (image > neighbour).astype(np.uint64) << np.uint64(bit)
            bit += 1
    return codes


def census_cost_volume(left: np.ndarray, right: np.ndarray, num_disp: int = NUM_DISP) -> np.ndarray:
    """(H, W, D) uint8 Hamming cost of the two grey images' census codes: cost[y, x, d] compares
    left (x, y) with right (x - d, y); OUT_OF_VIEW_COST where x - d < 0."""
    code_l, code_r = census_codes(grey(left)), census_codes(grey(right))
    H, W = code_l.shape
    cost = np.full((H, W, num_disp), OUT_OF_VIEW_COST, np.uint8)
    for d in range(min(num_disp, W)):
        cost[:, d:, d] = np.bitwise_count(code_l[:, d:] ^ code_r[:, : W - d])
    return cost


def penalties(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P1, P2 per pixel and path: two (H, W, 8) float32 arrays, P2 adaptive on the grey gradient
    between each pixel and its predecessor on the path (the pixel itself at the border)."""
    g = grey(image).astype(np.float32)
    H, W = g.shape
    padded = np.pad(g, 1, mode="edge")
    p2 = np.empty((H, W, len(DIRECTIONS)), np.float32)
    for k, (di, dj) in enumerate(DIRECTIONS):
        previous = padded[1 - di : 1 - di + H, 1 - dj : 1 - dj + W]
        p2[..., k] = np.maximum(P1, P2_FLAT / (1.0 + np.abs(g - previous) / P2_GRADIENT))
    return np.full_like(p2, P1), p2


def aggregate(cost: np.ndarray, image: np.ndarray) -> np.ndarray:
    """8-path SGM of an (H, W, D) cost with the adaptive penalties of `image`: (H, W, D) float32."""
    try:
        from c_libsgm import sgm_api  # libsgm's C++ core
    except ImportError as e:  # pragma: no cover - a dependency of the package
        raise ImportError("libsgm is needed for --method census-sgm: pip install libsgm") from e
    p1, p2 = penalties(image)
    segmentation = np.ones(cost.shape[:2], np.float32)
    out = sgm_api(cost.astype(np.float32), p1, p2, DIRECTIONS, np.float32(np.inf), segmentation)
    return np.asarray(out["cv"], np.float32)


def subpixel_argmin(volume: np.ndarray) -> np.ndarray:
    """(H, W, D) cost -> (H, W) float32 winner with a parabola through it and its neighbours."""
    D = volume.shape[-1]
    d = np.argmin(volume, axis=-1)
    inner = np.clip(d, 1, D - 2)
    take = lambda k: np.take_along_axis(volume, k[..., None], axis=-1)[..., 0]  # noqa: E731
    c0, cm, cp = take(inner), take(inner - 1), take(inner + 1)
    curvature = cm - 2.0 * c0 + cp
    offset = np.where(curvature > 0, (cm - cp) / (2.0 * np.maximum(curvature, 1e-6)), 0.0)
    refined = np.where((d == inner), d + np.clip(offset, -0.5, 0.5), d)
    return refined.astype(np.float32)


def right_view_disparity(aggregated: np.ndarray) -> np.ndarray:
    """The right view's integer winner from the left view's volume: argmin over d of S(x + d, d)."""
    H, W, D = aggregated.shape
    best = np.full((H, W), np.inf, np.float32)
    best_d = np.zeros((H, W), np.float32)
    for d in range(min(D, W)):
        column = aggregated[:, d:, d]
        better = column < best[:, : W - d]
        best[:, : W - d] = np.where(better, column, best[:, : W - d])
        best_d[:, : W - d] = np.where(better, d, best_d[:, : W - d])
    return best_d


def left_right_consistent(disparity: np.ndarray, disparity_right: np.ndarray, max_diff: float) -> np.ndarray:
    """(H, W) bool: the right view's disparity at x - d agrees with d within max_diff px (and x - d >= 0)."""
    W = disparity.shape[1]
    x = np.arange(W, dtype=np.float32)[None]
    partner = np.round(x - disparity)
    inside = np.isfinite(disparity) & (partner >= 0)
    cols = np.clip(np.nan_to_num(partner, nan=0.0), 0, W - 1).astype(np.int64)
    back = np.take_along_axis(disparity_right, cols, axis=1)
    return inside & (np.abs(disparity - back) <= max_diff)


def census_sgm(
    left: np.ndarray, right: np.ndarray, num_disp: int = NUM_DISP, max_diff: float = LR_MAX_DIFF
) -> CensusSGMResult:
    """Census 9 x 7 + 8-path SGM + left-right check of a rectified pair.

    left, right: (H, W, 3) uint8 RGB (or (H, W) grey) of one size. Returns the full run
    (`CensusSGMResult`); its `disparity` is (H, W) float32 px with NaN where the check failed.
    """
    if left.shape != right.shape:
        raise InputError(f"left {left.shape} and right {right.shape} differ in size")
    if left.shape[1] <= num_disp:
        raise InputError(f"image is {left.shape[1]} px wide: census-SGM with {num_disp} disparities needs more")
    cost = census_cost_volume(left, right, num_disp)
    aggregated = aggregate(cost, left)
    raw = cv2.medianBlur(subpixel_argmin(aggregated), 3)
    disparity_right = cv2.medianBlur(right_view_disparity(aggregated), 3)
    keep = left_right_consistent(raw, disparity_right, max_diff)
    disparity = np.where(keep, raw, np.nan).astype(np.float32)
    return CensusSGMResult(disparity, raw, disparity_right, cost, aggregated)


def census_sgm_disparity(left: np.ndarray, right: np.ndarray, num_disp: int = NUM_DISP) -> np.ndarray:
    """(H, W) float32 px of `census_sgm`, NaN where its left-right check failed."""
    return census_sgm(left, right, num_disp).disparity
