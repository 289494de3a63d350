"""The discontinuity-mask debugger: why each pixel was marked (the paper's figure 3 for one row),
what the mask does to the loss of the current prediction, and statistics per class.

The mask is `ops.discontinuity.discontinuity_mask` (text of paper III, "Training Loss"); the loss
is the paper's per-pixel term, L = max(tau, |d_gt - d| (1 - lambda M))^(1/8), over pixels with
0 < d_gt < 192 (NaN elsewhere), whose mean is `ops.loss.mscv_loss`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
import torch

from mscv_viz.diagnostics.colors import scalar_to_rgb
from mscv_viz.ops.discontinuity import discontinuity_mask

LOSS_MAX_DISP = 192.0  # the paper's loss uses pixels with 0 < d_gt < 192
ERROR_PX = 3.0  # without a dataset, a pixel is an error when |d_gt - d| > 3 px (the bad-3 criterion)


@dataclass(frozen=True)
class ErrorRule:
    """When a pixel with ground truth counts as wrong: |e| > px, and > relative * d_gt where
    relative > 0 (KITTI 2015's D1). The rule of each dataset's primary metric, as Why wrong's."""

    px: float
    relative: float = 0.0
    name: str = "> 3 px"

    def wrong(self, prediction: np.ndarray, ground_truth: np.ndarray) -> np.ndarray:
        """(H, W) bool: finite truth and the prediction off by more than the rule allows."""
        with np.errstate(invalid="ignore"):
            err = np.abs(prediction - ground_truth)
            out = np.isfinite(ground_truth) & ~(err <= self.px)  # a missing prediction is wrong
            if self.relative > 0:
                out &= ~(err <= self.relative * np.abs(ground_truth))
        return out


BAD_3 = ErrorRule(ERROR_PX, 0.0, f"> {ERROR_PX:g} px")
D1 = ErrorRule(3.0, 0.05, "D1: > 3 px and > 5 %")
ERROR_RULES = {  # metric family -> its primary metric's rule (comparison.ERROR_RULES in words)
    "kitti2015": D1,
    "pairs": D1,
    "kitti2012": ErrorRule(3.0, 0.0, "Out-3: > 3 px"),
    "middlebury": ErrorRule(2.0, 0.0, "bad-2: > 2 px"),
    "eth3d": ErrorRule(1.0, 0.0, "bad-1: > 1 px"),
    "sceneflow": ErrorRule(3.0, 0.0, "> 3 px"),
}


def error_rule(dataset: str) -> ErrorRule:
    """The rule of `dataset`'s metric family (any 'middlebury*' name: bad-2); BAD_3 for a name
    without one."""
    return ERROR_RULES.get("middlebury" if dataset.startswith("middlebury") else dataset, BAD_3)


def compute_mask(ground_truth: np.ndarray, eps: float) -> np.ndarray:
    """(H, W) bool discontinuity mask of a ground truth (NaN = invalid) at threshold `eps` px."""
    return discontinuity_mask(torch.from_numpy(np.ascontiguousarray(ground_truth, np.float32)), eps).numpy()


def pixel_loss(
    prediction: np.ndarray,
    ground_truth: np.ndarray,
    mask: np.ndarray,
    loss_lambda: float,
    tau: float = 1.0,
    max_disp: float = LOSS_MAX_DISP,
) -> np.ndarray:
    """(H, W) float32 per-pixel loss max(tau, |d_gt - d| (1 - lambda mask))^(1/8); NaN where the
    loss skips the pixel (no ground truth, or d_gt outside (0, max_disp)). Range [tau^(1/8), 1.93]."""
    gt = np.asarray(ground_truth, np.float32)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(gt) & (gt > 0) & (gt < max_disp)
        err = np.abs(np.where(valid, gt, 0) - np.nan_to_num(prediction)) * (1.0 - loss_lambda * mask)
        loss = np.maximum(tau, err) ** 0.125
    return np.where(valid, loss, np.nan).astype(np.float32)


@dataclass(frozen=True)
class ClassStatistics:
    """One class of pixels: how many, their share of the image, and how the prediction does there."""

    name: str
    pixels: int
    share: float  # of all pixels of the image, 0..1
    errors: int  # wrong by the ErrorRule (0 for the class without ground truth)
    mean_error_px: float  # NaN without ground truth
    mean_loss: float  # NaN where the loss skips the class

    @property
    def error_rate(self) -> float:
        return self.errors / self.pixels if self.pixels and math.isfinite(self.mean_error_px) else math.nan


def class_statistics(
    prediction: np.ndarray, ground_truth: np.ndarray, mask: np.ndarray, loss: np.ndarray, rule: ErrorRule = BAD_3
) -> list[ClassStatistics]:
    """Statistics of the classes 'discontinuity' (the mask), 'continuous' (the other pixels with
    ground truth) and 'no ground truth'; errors by `rule`."""
    valid = np.isfinite(ground_truth)
    err = np.abs(prediction - ground_truth)
    wrong = rule.wrong(prediction, ground_truth)
    total = mask.size
    out = []
    for name, sel in (
        ("discontinuity", valid & mask),
        ("continuous", valid & ~mask),
        ("no ground truth", ~valid),
    ):
        n = int(sel.sum())
        e, lo, bad = err[sel], loss[sel], wrong[sel]
        e = e[np.isfinite(e)]
        lo = lo[np.isfinite(lo)]
        out.append(
            ClassStatistics(
                name,
                n,
                n / total if total else 0.0,
                int(bad.sum()),
                float(e.mean()) if e.size else math.nan,
                float(lo.mean()) if lo.size else math.nan,
            )
        )
    return out


EMPTY_MASK = (
    "**No discontinuity pixels on this pair**: the mask marks pixels whose truth lands behind an earlier "
    "surface (Y = x - D below its running maximum), and this pair's truth has none (truth that leaves "
    "occluded pixels without a value, as ETH3D's does, never has). The mask's class and Why wrong's "
    '"on the mask" are not testable here.'
)


def statistics_markdown(stats: list[ClassStatistics], eps: float, loss_lambda: float, rule: ErrorRule = BAD_3) -> str:
    """The statistics table, opened by EMPTY_MASK where the mask has no pixel."""
    empty = any(s.name == "discontinuity" and s.pixels == 0 for s in stats)
    rows = [
        f"#### Discontinuity mask (eps = {eps:g} px, lambda = {loss_lambda:g})",
        "",
        *([EMPTY_MASK, ""] if empty else []),
        f"| class | pixels | share | errors ({rule.name}) | mean error | mean loss |",
        "|---|---|---|---|---|---|",
    ]
    for s in stats:
        if math.isfinite(s.mean_error_px):
            errors = f"{s.errors} ({100 * s.error_rate:.1f} %)"
            mean_error = f"{s.mean_error_px:.2f} px"
        else:
            errors = mean_error = "-"
        mean_loss = f"{s.mean_loss:.4f}" if math.isfinite(s.mean_loss) else "-"
        rows.append(f"| {s.name} | {s.pixels} | {100 * s.share:.2f} % | {errors} | {mean_error} | {mean_loss} |")
    return "\n".join(rows)


@dataclass(frozen=True)
class RowProfile:
    """The paper's figure 3 for one image row: for each column x with ground truth, Y = x - D
    (where the pixel lands in the right image), its running maximum Ymax from the left, the
    difference M = Ymax - Y (hidden behind an earlier surface where M > eps) and the output mask.
    Columns without ground truth are NaN (and never hidden or marked)."""

    row: int
    eps: float
    x: np.ndarray  # (W,) float32 column
    y: np.ndarray  # (W,) float32 x - D
    y_max: np.ndarray  # (W,) float32 running maximum of y over valid columns
    difference: np.ndarray  # (W,) float32 y_max - y
    hidden: np.ndarray  # (W,) bool difference > eps
    marked: np.ndarray  # (W,) bool the output mask of this row


def row_profile(ground_truth: np.ndarray, row: int, eps: float, mask: np.ndarray | None = None) -> RowProfile:
    """The profile of `row` of a ground truth; `mask` (H, W) if already computed at this eps."""
    H, W = ground_truth.shape
    if not 0 <= row < H:
        raise ValueError(f"row {row} outside the image's 0..{H - 1}")
    d = ground_truth[row].astype(np.float64)
    valid = np.isfinite(d)
    x = np.arange(W, dtype=np.float64)
    y = np.where(valid, x - d, -np.inf)
    y_max = np.maximum.accumulate(y)
    with np.errstate(invalid="ignore"):
        diff = np.where(valid, y_max - y, np.nan)
    marked = mask[row] if mask is not None else compute_mask(ground_truth[row : row + 1], eps)[0]
    nan = np.float32(np.nan)
    return RowProfile(
        row=row,
        eps=eps,
        x=x.astype(np.float32),
        y=np.where(valid, y, nan).astype(np.float32),
        y_max=np.where(valid, y_max, nan).astype(np.float32),
        difference=diff.astype(np.float32),
        hidden=valid & (np.nan_to_num(diff) > eps),
        marked=np.asarray(marked, bool),
    )


def densest_row(mask: np.ndarray) -> int:
    """The row with the most mask pixels (the middle row of an empty mask)."""
    counts = mask.sum(axis=1)
    return int(np.argmax(counts)) if counts.any() else mask.shape[0] // 2


def marker_radius(width: int, shown_px: int = 640) -> int:
    """Dilation that keeps one marked pixel at least ~2 screen pixels wide when an image `width`
    pixels wide is shown `shown_px` wide (the Viser panel; a Rerun view at its usual size)."""
    return max(1, math.ceil(width / shown_px))


def dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) bool mask grown by `radius` pixels (a square), so one pixel survives down-scaling."""
    if radius <= 0:
        return mask
    k = 2 * radius + 1
    return cv2.dilate(mask.astype(np.uint8), np.ones((k, k), np.uint8)) > 0


NO_LOSS_RGB = (48, 48, 64)  # pixels the loss skips (no ground truth): slate, not inferno's black


def loss_range(loss: np.ndarray) -> tuple[float, float]:
    """Colour range of a per-pixel loss: tau^(1/8) = 1 up to the 99th percentile of the labelled
    pixels (a fixed 1..1.93 leaves a good prediction nearly black)."""
    finite = loss[np.isfinite(loss)]
    lo = float(finite.min()) if finite.size else 1.0
    hi = float(np.percentile(finite, 99)) if finite.size else lo + 1.0
    return min(lo, 1.0), max(hi, min(lo, 1.0) + 0.05)


def loss_image(loss: np.ndarray, radius: int = 0) -> tuple[np.ndarray, tuple[float, float]]:
    """(H, W, 3) uint8 inferno image of a per-pixel loss over `loss_range`, and that range.
    Sparse ground truth (KITTI) stays readable: each labelled pixel's value is spread over its
    unlabelled neighbours up to `radius` pixels away (largest value wins, as the mask is dilated);
    the rest, where the loss skips the pixel, is NO_LOSS_RGB."""
    lo, hi = loss_range(loss)
    finite = np.isfinite(loss)
    shown = np.where(finite, loss, -1.0).astype(np.float32)
    if radius > 0:
        k = 2 * radius + 1
        spread = cv2.dilate(shown, np.ones((k, k), np.uint8))
        shown = np.where(finite, shown, spread)
    rgb = scalar_to_rgb(np.where(shown >= 0, shown, np.nan), lo, hi, "inferno")
    rgb[shown < 0] = NO_LOSS_RGB
    return rgb, (lo, hi)


def mask_classes(
    prediction: np.ndarray, ground_truth: np.ndarray, mask: np.ndarray, rule: ErrorRule = BAD_3
) -> np.ndarray:
    """(H, W) uint8 for the mask-over-error view: 0 not marked, 1 marked and correct, 2 marked and
    an error (wrong by `rule`)."""
    error = rule.wrong(prediction, ground_truth)
    return np.where(mask, np.where(error, 2, 1), 0).astype(np.uint8)


@dataclass(frozen=True)
class MaskDebug:
    """Everything the mask debugger shows for one (eps, lambda)."""

    eps: float
    loss_lambda: float
    mask: np.ndarray  # (H, W) bool
    loss: np.ndarray  # (H, W) float32, NaN where the loss skips the pixel
    classes: np.ndarray  # (H, W) uint8, `mask_classes`
    statistics: list[ClassStatistics]
    profile: RowProfile
    rule: ErrorRule = BAD_3  # what counts as an error in `classes` and `statistics`

    def markdown(self) -> str:
        return statistics_markdown(self.statistics, self.eps, self.loss_lambda, self.rule)

    def with_rule(self, rule: ErrorRule, prediction: np.ndarray, ground_truth: np.ndarray) -> MaskDebug:
        """The same mask and loss with errors counted by `rule` (a dataset's, as Why wrong counts them)."""
        if rule == self.rule:
            return self
        return replace(
            self,
            rule=rule,
            classes=mask_classes(prediction, ground_truth, self.mask, rule),
            statistics=class_statistics(prediction, ground_truth, self.mask, self.loss, rule),
        )


def mask_debug(
    prediction: np.ndarray,
    ground_truth: np.ndarray,
    eps: float = 1.0,
    loss_lambda: float = 0.5,
    row: int | None = None,
    tau: float = 1.0,
    rule: ErrorRule = BAD_3,
) -> MaskDebug:
    """Mask, per-pixel loss, classes, statistics (errors by `rule`, a dataset's `error_rule`) and
    the row profile (`row` None: the densest row)."""
    mask = compute_mask(ground_truth, eps)
    loss = pixel_loss(prediction, ground_truth, mask, loss_lambda, tau)
    row = densest_row(mask) if row is None else row
    return MaskDebug(
        eps=eps,
        loss_lambda=loss_lambda,
        mask=mask,
        loss=loss,
        classes=mask_classes(prediction, ground_truth, mask, rule),
        statistics=class_statistics(prediction, ground_truth, mask, loss, rule),
        profile=row_profile(ground_truth, row, eps, mask),
        rule=rule,
    )
