"""How much detail a picture holds: the enlargement it shows, estimated from what a shrink loses.

A picture enlarged E times from a smaller one (MiddEval3's quarter-size scene scaled 4x, a soft
frame of a 4K camera) keeps most of its gradient energy when it is shrunk by up to E and brought
back to its size; a picture as taken loses a quarter or more of it at a shrink of 1.5.
`enlargement` is the largest factor of FACTORS that keeps KEPT_SHARE of it: 1 for a picture as
taken (docs/range.md has the shares measured on real pictures, as taken and enlarged). A pair
that must shrink for its disparity range runs no larger than 1 / `enlargement`
(`inference.range_scale`): the network matches a picture best near the size of its detail.
"""

from __future__ import annotations

import cv2
import numpy as np

KEPT_SHARE = 0.8
FACTORS = (1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
CROP_PX = 768  # the measure reads a central square at most this wide: the statistic is local


def gradient_energy(luma: np.ndarray) -> float:
    """Mean squared forward difference along x plus along y."""
    return float(np.mean(np.diff(luma, axis=1) ** 2) + np.mean(np.diff(luma, axis=0) ** 2))


def kept_share(luma: np.ndarray, factor: float, energy: float | None = None) -> float:
    """Share of `luma`'s gradient energy (`energy`, computed where not given) left after shrinking
    it by `factor` (area) and enlarging it back (bicubic); 1 for a flat picture."""
    H, W = luma.shape
    small = cv2.resize(luma, (max(1, round(W / factor)), max(1, round(H / factor))), interpolation=cv2.INTER_AREA)
    back = cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC)
    energy = gradient_energy(luma) if energy is None else energy
    return gradient_energy(back) / energy if energy > 0 else 1.0


def enlargement(image: np.ndarray) -> float:
    """The largest factor of FACTORS by which `image` (H, W, 3) uint8 RGB or (H, W) shrinks
    keeping KEPT_SHARE of its gradient energy; 1.0 where none does (a picture as taken)."""
    luma = image.astype(np.float32) / 255.0
    if luma.ndim == 3:
        luma = cv2.cvtColor(luma, cv2.COLOR_RGB2GRAY)
    if min(luma.shape) < 2 * max(FACTORS):
        return 1.0
    H, W = luma.shape
    top, left = max(0, (H - CROP_PX) // 2), max(0, (W - CROP_PX) // 2)
    luma = np.ascontiguousarray(luma[top : top + CROP_PX, left : left + CROP_PX])
    energy = gradient_energy(luma)  # once, not per factor
    kept = [f for f in FACTORS if kept_share(luma, f, energy) >= KEPT_SHARE]
    return max(kept, default=1.0)
