"""A NumPy block SAD and 4-path SGM: a volume that shows what OpenCV's SGBM optimises (OpenCV
does not expose its own), for the viewer's SGBM pages (`diagnostics.volumes.sgbm_volumes`).

Plain NumPy (a KITTI pair takes seconds): a view, not a matcher; `--method
census-sgm` (`baselines.census_sgm`) is the classical matcher the project compares against.
"""

from __future__ import annotations

import cv2
import numpy as np


def gray_s2(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (ceil(H/2), ceil(W/2)) float32 grey 0..255, 2x2 mean (edge replicated)."""
    g = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    H, W = g.shape
    g = np.pad(g, ((0, H % 2), (0, W % 2)), mode="edge")
    return g.reshape(g.shape[0] // 2, 2, g.shape[1] // 2, 2).mean(axis=(1, 3))


def sad_volume(left: np.ndarray, right: np.ndarray, num_disp: int, block: int = 5) -> np.ndarray:
    """(D, h, w) block SAD of grey images: sum over a block x block window of |L(x) - R(x - d)|.
    Columns x < d take the partner clamped to column 0 (the project's rule for missing partners)."""
    h, w = left.shape
    out = np.empty((num_disp, h, w), np.float32)
    for d in range(num_disp):
        shifted = np.concatenate([np.repeat(right[:, :1], min(d, w), axis=1), right[:, : max(w - d, 0)]], axis=1)
        out[d] = cv2.boxFilter(
            np.abs(left - shifted), -1, (block, block), normalize=False, borderType=cv2.BORDER_REPLICATE
        )
    return out


def _aggregate_path(cost: np.ndarray, p1: float, p2: float, axis: int, reverse: bool) -> np.ndarray:
    """One SGM scan: L(p) = C(p) + min(L(p-r), L(p-r, d+-1) + P1, min L(p-r) + P2) - min L(p-r)."""
    c = np.moveaxis(cost, axis, 0)  # (n, D, m)
    order = range(c.shape[0] - 1, -1, -1) if reverse else range(c.shape[0])
    out = np.empty_like(c)
    prev = None
    for i in order:
        if prev is None:
            cur = c[i].copy()
        else:
            best_prev = prev.min(axis=0, keepdims=True)
            cand = np.minimum(prev, best_prev + p2)
            cand[1:] = np.minimum(cand[1:], prev[:-1] + p1)
            cand[:-1] = np.minimum(cand[:-1], prev[1:] + p1)
            cur = c[i] + cand - best_prev
        out[i] = cur
        prev = cur
    return np.moveaxis(out, 0, axis)


def sgm_volume(cost: np.ndarray, p1: float, p2: float) -> np.ndarray:
    """(D, h, w) cost aggregated along 4 paths (left, right, up, down), averaged."""
    cost = np.asarray(cost, dtype=np.float32)
    total = np.zeros_like(cost)
    for axis, reverse in ((2, False), (2, True), (1, False), (1, True)):
        total += _aggregate_path(cost, p1, p2, axis, reverse)
    return total / 4.0
