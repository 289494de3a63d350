"""Two methods' records of one pair side by side: what `app.py --compare A,B` shows.

`compare_frames` turns two FrameDiagnostics of the same pair (A's and B's, the cost curves at the
same pixels) into one `FrameComparison`: the signed disparity difference B - A, the signed
error difference |e_B| - |e_A| where there is ground truth (holes filled by the devkit's
interpolation first, as they are scored), the who-is-right map by the
dataset's error rule (`mscv_viz.comparison`), and the tables of both methods' metrics and
per-volume winner-take-all scores with their differences. The images are uint8 RGB with a key
below them, so every sink shows the same colours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mscv_viz.comparison import (
    BOTH_RIGHT,
    ERROR_RULES,
    NEITHER_RIGHT,
    NO_GROUND_TRUTH,
    ONLY_A_RIGHT,
    ONLY_B_RIGHT,
    class_shares,
    pixel_errors,
    who_is_right,
)
from mscv_viz.diagnostics.colors import KEY_WIDTH_PX, diverging_key, diverging_rgb, swatch_key, with_color_bar
from mscv_viz.diagnostics.frame import FrameDiagnostics
from mscv_viz.diagnostics.why_wrong import CAUSE_COLORS, CAUSES, NOT_WRONG
from mscv_viz.metrics import fill_prediction, metric_family

WHO_COLORS = {
    NO_GROUND_TRUTH: (0, 0, 0),
    BOTH_RIGHT: (150, 150, 150),
    ONLY_A_RIGHT: (40, 120, 255),
    ONLY_B_RIGHT: (255, 150, 20),
    NEITHER_RIGHT: (220, 30, 30),
}


@dataclass
class FrameComparison:
    """A's and B's records of one pair and what differs between them."""

    label_a: str
    label_b: str
    a: FrameDiagnostics
    b: FrameDiagnostics
    difference: np.ndarray  # (H, W) float32 B - A disparity, px (NaN where either has none)
    error_difference: np.ndarray | None  # (H, W) float32 |e_B| - |e_A|, px, NaN without ground truth
    who: np.ndarray | None  # (H, W) uint8 of comparison.WHO_CLASSES; None without ground truth
    shares: dict[str, float]  # WHO_CLASSES label -> percent of ground-truth pixels
    rule: str  # the per-pixel error rule of the who-is-right map
    # Why-wrong causes B removed (A wrong there, B right: A's cause) and added (B wrong, A right:
    # B's cause); UNKNOWN_CAUSE where that method has no causes (SGBM): (H, W) int8 of CAUSES,
    # NOT_WRONG elsewhere.
    # None without ground truth or when neither has causes.
    removed: np.ndarray | None = None
    added: np.ndarray | None = None

    def difference_key(self) -> np.ndarray:
        """The key of `difference_rgb` (colors.KEY_WIDTH_PX wide)."""
        return diverging_key(_symmetric_limit(self.difference), "B - A disparity (px)")

    def difference_rgb(self) -> np.ndarray:
        """The disparity difference B - A in blue (B lower) - white - red (B higher), with its key."""
        limit = _symmetric_limit(self.difference)
        return with_key(diverging_rgb(self.difference, limit), self.difference_key())

    def error_difference_key(self) -> np.ndarray | None:
        """The key of `error_difference_rgb` (colors.KEY_WIDTH_PX wide)."""
        if self.error_difference is None:
            return None
        return diverging_key(_symmetric_limit(self.error_difference), "|e_B| - |e_A| (px): blue B better, red A")

    def error_difference_rgb(self) -> np.ndarray | None:
        """|e_B| - |e_A|: blue where B is closer to the truth, red where A is; with its key."""
        if self.error_difference is None:
            return None
        limit = _symmetric_limit(self.error_difference)
        return with_key(diverging_rgb(self.error_difference, limit), self.error_difference_key())

    def who_rgb(self) -> np.ndarray | None:
        """The who-is-right map in WHO_COLORS with a key naming A and B."""
        if self.who is None:
            return None
        return with_key(who_colours(self.who), who_key(self.who.shape[1], self.label_a, self.label_b))

    def cause_changes(self) -> list[tuple[str, int, int]]:
        """(cause, pixels B removed, pixels B added) per cause with any, in CAUSES order; an
        "unknown" row counts B's new errors where B has no causes."""
        if self.removed is None or self.added is None:
            return []
        rows = []
        for i, cause in [*enumerate(CAUSES), (UNKNOWN_CAUSE, "unknown (no stages)")]:
            removed, added = int((self.removed == i).sum()), int((self.added == i).sum())
            if removed or added:
                rows.append((cause, removed, added))
        return rows

    def cause_changes_markdown(self) -> str | None:
        if self.removed is None:
            return None
        rows = self.cause_changes()
        lines = [
            "Why-wrong causes (docs/why.md) B removed (A wrong, B right: A's cause) and added "
            "(B wrong, A right: B's cause), pixels:",
            "",
            "| cause | removed by B | added by B | net |",
            "|---|---|---|---|",
        ]
        lines += [f"| {c} | {r} | {a} | {a - r:+d} |" for c, r, a in rows] or ["| (no change) | 0 | 0 | 0 |"]
        return "\n".join(lines)

    def cause_changes_rgb(self, which: str) -> np.ndarray | None:
        """(H, W, 3) uint8 of the `which` ("removed" or "added") pixels in their cause's colour
        over the dimmed left image (unknown causes white), with nothing else coloured."""
        causes = self.removed if which == "removed" else self.added
        if causes is None:
            return None
        out = self.a.left // 3
        for i, colour in [*enumerate(CAUSE_COLORS), (UNKNOWN_CAUSE, (255, 255, 255))]:
            out[causes == i] = colour
        return out

    def metrics_markdown(self, causes: bool = True) -> str:
        """Both methods' metrics and B - A, one row per metric either has; then the who-is-right
        shares and (`causes`) the causes B removed and added."""
        a, b = self.a.metrics, self.b.metrics
        lines = [f"| metric | A: {self.label_a} | B: {self.label_b} | B - A |", "|---|---|---|---|"]
        for key in [k for k in a if k in b] + [k for k in b if k not in a]:
            va, vb = a.get(key), b.get(key)
            diff = "-" if va is None or vb is None else f"{vb - va:+.3f}"
            lines.append(f"| {key} | {_fmt(va)} | {_fmt(vb)} | {diff} |")
        if not a and not b:
            lines.append("| (no ground truth: no metrics) | | | |")
        if self.shares:
            lines += ["", f"Who is right ({self.rule}), % of ground-truth pixels:", ""]
            lines += ["| class | % |", "|---|---|"] + [f"| {k} | {v:.2f} |" for k, v in self.shares.items()]
        changes = self.cause_changes_markdown() if causes else None
        if changes:
            lines += ["", changes]
        return "\n".join(lines)

    def wta_markdown(self) -> str | None:
        """Each volume's winner-take-all EPE and > 3 px rate for both, where both have that volume."""
        names = [n for n in self.a.wta_metrics if n in self.b.wta_metrics]
        if not names:
            return None
        lines = ["| volume | EPE A | EPE B | > 3 px % A | > 3 px % B |", "|---|---|---|---|---|"]
        for n in names:
            ma, mb = self.a.wta_metrics[n], self.b.wta_metrics[n]
            lines.append(f"| {n} | {_fmt(ma['epe'])} | {_fmt(mb['epe'])} | {_fmt(ma['bad_3'])} | {_fmt(mb['bad_3'])} |")
        return "\n".join(lines)


def compare_frames(
    a: FrameDiagnostics, b: FrameDiagnostics, sample, label_a: str = "A", label_b: str = "B"
) -> FrameComparison:
    """The comparison of two records of `sample` (the StereoSample both were computed from)."""
    if a.prediction.shape != b.prediction.shape:
        raise ValueError(f"compare_frames: predictions of shapes {a.prediction.shape} and {b.prediction.shape}")
    difference = (b.prediction - a.prediction).astype(np.float32)
    error_difference = who = None
    shares: dict[str, float] = {}
    dataset = a.dataset
    if sample.disparity is not None and a.ground_truth is not None:
        has_gt, wrong_a = pixel_errors(dataset, a.prediction, sample)
        _, wrong_b = pixel_errors(dataset, b.prediction, sample)
        who = who_is_right(has_gt, wrong_a, wrong_b)
        shares = class_shares(who)
        gt = np.where(has_gt, a.ground_truth, 0.0)
        filled_a, filled_b = fill_prediction(a.prediction), fill_prediction(b.prediction)  # holes as scored
        error = np.abs(filled_b - gt) - np.abs(filled_a - gt)
        error_difference = np.where(has_gt, error, np.nan).astype(np.float32)
        removed, added = cause_changes(a, b, wrong_a, wrong_b)
    else:
        removed = added = None
    rule = ERROR_RULES[metric_family(dataset)]
    return FrameComparison(label_a, label_b, a, b, difference, error_difference, who, shares, rule, removed, added)


UNKNOWN_CAUSE = -2  # in FrameComparison.added: B is wrong there but has no causes (no stages)


def cause_changes(
    a: FrameDiagnostics, b: FrameDiagnostics, wrong_a: np.ndarray, wrong_b: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(removed, added) cause maps of a comparison (FrameComparison.removed / .added): where B
    fixed A's errors, A's cause; where B broke A's right pixels, B's cause (UNKNOWN_CAUSE where
    the method has none). Wrong is the dataset's error rule, as in the who-is-right map. (None, None) when
    neither method has causes."""
    if a.why is None and b.why is None:
        return None, None
    shape = wrong_a.shape
    removed = np.full(shape, NOT_WRONG, np.int8)
    fixed = wrong_a & ~wrong_b
    removed[fixed] = a.why.causes[fixed] if a.why is not None else UNKNOWN_CAUSE
    added = np.full(shape, NOT_WRONG, np.int8)
    broke = wrong_b & ~wrong_a
    added[broke] = b.why.causes[broke] if b.why is not None else UNKNOWN_CAUSE
    return removed, added


def who_colours(who: np.ndarray) -> np.ndarray:
    """(H, W) uint8 classes -> (H, W, 3) uint8 in WHO_COLORS."""
    palette = np.zeros((256, 3), np.uint8)
    for c, colour in WHO_COLORS.items():
        palette[c] = colour
    return palette[who]


def who_key(width: int, label_a: str, label_b: str) -> np.ndarray:
    """The key of `who_colours`: a swatch and a name per class, in two columns (`swatch_key`),
    drawn KEY_WIDTH_PX wide whatever `width`: scaled with the map under which it sits, its text
    grows with it (at the map's own width it was 4 px text in a grid of views)."""
    names = {
        BOTH_RIGHT: "both right",
        ONLY_A_RIGHT: f"only A right: {_short(label_a)}",
        ONLY_B_RIGHT: f"only B right: {_short(label_b)}",
        NEITHER_RIGHT: "neither",
        NO_GROUND_TRUTH: "no ground truth",
    }
    colours = {c: WHO_COLORS[c] if c != NO_GROUND_TRUTH else (60, 60, 60) for c in names}
    return swatch_key([(n, colours[c]) for c, n in names.items()], KEY_WIDTH_PX)


DIFFERENCE_LIMIT_PX = (1.0, 16.0)  # the colour range of the difference maps, clipped beyond


def _short(label: str, length: int = 14) -> str:
    """A method label for a key: a checkpoint path by its file name, cut to `length` characters."""
    name = label.replace("\\", "/").rsplit("/", 1)[-1]
    return name if len(name) <= length else name[: length - 3] + "..."


def _symmetric_limit(x: np.ndarray) -> float:
    """The 95th percentile of |x| over its nonzero finite values, rounded up to a nice step and
    kept within DIFFERENCE_LIMIT_PX: a few gross outliers (SGBM's) saturate instead of washing
    the rest out to white."""
    finite = np.abs(x[np.isfinite(x)])
    finite = finite[finite > 0]
    raw = float(np.percentile(finite, 95)) if finite.size else 1.0
    low, high = DIFFERENCE_LIMIT_PX
    return float(min(high, max(low, _nice_step(max(raw, 1e-6)))))


def _nice_step(raw: float) -> float:
    """1, 2 or 5 times a power of ten, at least `raw`."""
    power = 10 ** np.floor(np.log10(raw))
    return float(next(m * power for m in (1, 2, 5, 10) if m * power >= raw))


def with_key(image: np.ndarray, key: np.ndarray) -> np.ndarray:
    """`image` with `key` stacked below, scaled to the image's width with its aspect kept (its
    text grows with the image: legible wherever the image is)."""
    return with_color_bar(image, key)


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.3f}"
