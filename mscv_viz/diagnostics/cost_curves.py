"""Per-pixel matching curves: each volume's value over disparity at one full-resolution pixel.

Full pixel (x, y) reads volume pixel (x // s, y // s) of a stride-s volume, whose index k is the
full-resolution disparity k * s (census and AD at 1/2: d_full / 2; corr_s4: d_full / 4).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mscv_viz.diagnostics.volumes import Volume, best_index, volumes_from_stages
from mscv_viz.model.stages import Stages


@dataclass(frozen=True)
class CostCurve:
    """One volume's values at one pixel."""

    name: str
    label: str
    polarity: str  # "cost" (lower is better) or "similarity" (higher is better)
    disparity_px: np.ndarray  # (D,) full-resolution disparities
    values: np.ndarray  # (D,) float32

    @property
    def best_disparity_px(self) -> float:
        """The curve's winner-take-all disparity (full-resolution pixels)."""
        return float(self.disparity_px[best_index(self.values, self.polarity)])


@dataclass(frozen=True)
class PixelCurves:
    """All curves of one pixel with its true and predicted disparity (NaN where unknown)."""

    x: int
    y: int
    curves: tuple[CostCurve, ...]
    true_disparity: float = math.nan
    predicted_disparity: float = math.nan

    @property
    def label(self) -> str:
        return f"({self.x}, {self.y})"


def pixel_cost_curves(
    source: Stages | Sequence[Volume],
    x: int,
    y: int,
    prediction: np.ndarray | None = None,
    ground_truth: np.ndarray | None = None,
) -> PixelCurves:
    """Curves of every volume in `source` (a Stages record or Volumes) at full-res pixel (x, y).

    prediction / ground_truth: optional (H, W) full-resolution disparities to mark.
    """
    volumes = volumes_from_stages(source) if isinstance(source, Stages) else list(source)
    curves = []
    for v in volumes:
        vy, vx = y // v.stride, x // v.stride
        if not (0 <= vy < v.data.shape[1] and 0 <= vx < v.data.shape[2]):
            raise ValueError(
                f"pixel ({x}, {y}) is outside volume {v.name} ({v.data.shape[2]}x{v.data.shape[1]} "
                f"at stride {v.stride})"
            )
        curves.append(
            CostCurve(v.name, v.label, v.polarity, v.disparities_px, v.data[:, vy, vx].astype(np.float32))
        )

    def at(d: np.ndarray | None) -> float:
        return float(d[y, x]) if d is not None and np.isfinite(d[y, x]) else math.nan

    return PixelCurves(int(x), int(y), tuple(curves), at(ground_truth), at(prediction))


def worst_pixels(
    prediction: np.ndarray, ground_truth: np.ndarray, count: int = 3, min_distance: int = 24
) -> list[tuple[int, int]]:
    """Up to `count` pixels (x, y) with the largest |prediction - ground truth|, greedily at least
    `min_distance` pixels apart so they do not all land on one object. Only pixels with finite
    ground truth > 0 and a finite prediction are candidates; largest error first."""
    err = np.abs(np.asarray(prediction, np.float32) - np.asarray(ground_truth, np.float32))
    valid = np.isfinite(err) & np.isfinite(ground_truth) & (ground_truth > 0)
    flat = np.flatnonzero(valid)
    if flat.size == 0 or count <= 0:
        return []
    candidates = flat[np.argsort(-err.reshape(-1)[flat], kind="stable")[: max(2000, 200 * count)]]
    W = err.shape[1]
    chosen: list[tuple[int, int]] = []
    for index in candidates:
        y, x = divmod(int(index), W)
        if all((x - cx) ** 2 + (y - cy) ** 2 >= min_distance**2 for cx, cy in chosen):
            chosen.append((x, y))
            if len(chosen) == count:
                break
    return chosen


def default_pixels(shape: tuple[int, int], count: int = 3) -> list[tuple[int, int]]:
    """Pixels to show where there is no ground truth: evenly spaced across the row at 2/3 height
    (on road scenes, the ground in front of the car), away from the borders."""
    H, W = shape
    y = min(H - 1, (2 * H) // 3)
    return [(int(W * (i + 1) / (count + 1)), y) for i in range(count)]
