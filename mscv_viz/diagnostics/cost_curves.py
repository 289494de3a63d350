"""Per-pixel matching curves: each volume's value over disparity at one full-resolution pixel.

Full pixel (x, y) reads volume pixel (x // s, y // s) of a stride-s volume, whose index k is the
full-resolution disparity k * s (census and AD at 1/2: d_full / 2; corr_s4: d_full / 4).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mscv_viz.diagnostics.volumes import NO_COLOUR, Volume, best_index, volumes_from_stages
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
    def title(self) -> str:
        """The curve's name, with NO_COLOUR where its volume is a grey pair's flat AD-U or AD-V."""
        return f"{self.name} ({NO_COLOUR})" if self.label.endswith(NO_COLOUR) else self.name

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
    kind: str = "chosen"  # why: one of PIXEL_KINDS, NEXT_LARGEST (#n), "chosen" (--pixel) or "clicked"

    @property
    def label(self) -> str:
        return f"({self.x}, {self.y})"

    def out_of_view(self, curve: CostCurve) -> np.ndarray:
        """(D,) bool: the disparities of `curve` whose match x - d lies left of the right image
        (the volume's padding there, not a match)."""
        return curve.disparity_px > self.x

    @property
    def reaches_out_of_view(self) -> bool:
        """Whether any curve of this pixel runs into the padding (d > x)."""
        return any(self.out_of_view(c).any() for c in self.curves)

    def summary(self) -> str:
        """One line: where, why, true and predicted disparity (or that there is no ground truth)."""
        pred = (
            f"predicted {self.predicted_disparity:.1f} px"
            if math.isfinite(self.predicted_disparity)
            else "no prediction"
        )
        if not math.isfinite(self.true_disparity):
            return f"{self.label} {self.kind}: {pred}; no ground truth here"
        err = abs(self.predicted_disparity - self.true_disparity)
        return f"{self.label} {self.kind}: true {self.true_disparity:.1f} px, {pred}, error {err:.1f} px"


def pixel_cost_curves(
    source: Stages | Sequence[Volume],
    x: int,
    y: int,
    prediction: np.ndarray | None = None,
    ground_truth: np.ndarray | None = None,
    kind: str = "chosen",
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
        curves.append(CostCurve(v.name, v.label, v.polarity, v.disparities_px, v.data[:, vy, vx].astype(np.float32)))

    def at(d: np.ndarray | None) -> float:
        return float(d[y, x]) if d is not None and np.isfinite(d[y, x]) else math.nan

    return PixelCurves(int(x), int(y), tuple(curves), at(ground_truth), at(prediction), kind)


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
    (on road scenes, the ground in front of the car), inside the border margin."""
    H, W = shape
    (x0, x1), (y0, y1) = interior(shape)
    y = min(max((2 * H) // 3, y0), y1 - 1)
    return [(int(x0 + (x1 - x0) * (i + 1) / (count + 1)), y) for i in range(count)]


PIXEL_KINDS = ("largest error", "on the discontinuity mask", "correct (< 1 px)", "no ground truth here")
NEXT_LARGEST = "next largest error"  # the further picks, ranked: "next largest error (#2)"


def interior(shape: tuple[int, int], max_disp: int = 192) -> tuple[tuple[int, int], tuple[int, int]]:
    """((x0, x1), (y0, y1)): the columns and rows a default curve pixel is taken from. Borders
    hold the filled and out-of-view pixels whose curves say little: 8 % of the height off the top
    and bottom, 4 % of the width off the right, and off the left the smaller of 10 % of the width
    and the disparity range (there the partner pixel lies outside the right image)."""
    H, W = shape
    my, mx = max(1, round(0.08 * H)), max(1, round(0.04 * W))
    left = max(mx, min(round(0.10 * W), max_disp))
    if left + mx >= W:
        left, mx = 0, 0
    if 2 * my >= H:
        my = 0
    return (left, W - mx), (my, H - my)


def pick_pixels(
    prediction: np.ndarray,
    ground_truth: np.ndarray | None,
    mask: np.ndarray | None = None,
    count: int = 3,
    min_distance: int = 24,
) -> list[tuple[int, int, str]]:
    """Default cost-curve pixels (x, y, kind), inside `interior` and spread over error types: the
    largest error, the largest error on the discontinuity mask, a correct pixel (error < 1 px,
    the one nearest the image centre), then further large errors at least `min_distance` apart
    ("next largest error (#2)", ...: each kind names one pixel).
    Without ground truth: `default_pixels`, each of kind "no ground truth here"."""
    shape = prediction.shape
    if ground_truth is None or not np.isfinite(ground_truth).any():
        return [(x, y, PIXEL_KINDS[3]) for x, y in default_pixels(shape, count)]
    (x0, x1), (y0, y1) = interior(shape)
    inside = np.zeros(shape, bool)
    inside[y0:y1, x0:x1] = True
    with np.errstate(invalid="ignore"):
        err = np.abs(prediction - ground_truth)
    usable = inside & np.isfinite(err) & (ground_truth > 0)
    if not usable.any():
        usable = np.isfinite(err) & (ground_truth > 0)
    chosen: list[tuple[int, int, str]] = []

    def far(x: int, y: int) -> bool:
        return all((x - cx) ** 2 + (y - cy) ** 2 >= min_distance**2 for cx, cy, _ in chosen)

    def take(candidates: np.ndarray, kind: str) -> None:
        W = shape[1]
        for index in candidates:
            y, x = divmod(int(index), W)
            if far(x, y):
                chosen.append((x, y, kind))
                return

    def largest(sel: np.ndarray) -> np.ndarray:
        flat = np.flatnonzero(sel)
        return flat[np.argsort(-err.reshape(-1)[flat], kind="stable")[:2000]]

    take(largest(usable), PIXEL_KINDS[0])
    if mask is not None and len(chosen) < count:
        take(largest(usable & mask), PIXEL_KINDS[1])
    if len(chosen) < count:
        correct = np.flatnonzero(usable & (err < 1.0))
        ys, xs = np.divmod(correct, shape[1])
        centre = (ys - shape[0] / 2) ** 2 + (xs - shape[1] / 2) ** 2
        take(correct[np.argsort(centre, kind="stable")[:2000]], PIXEL_KINDS[2])
    rest = largest(usable)
    while len(chosen) < count:
        before = len(chosen)
        rank = 1 + sum(kind.startswith(("largest", "next largest")) for _, _, kind in chosen)
        take(rest, f"{NEXT_LARGEST} (#{rank})")
        if len(chosen) == before:
            break
    return chosen[:count]
