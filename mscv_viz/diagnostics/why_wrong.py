"""Why is this pixel wrong: each wrong pixel's cause, found by walking the stages in order.

A pixel is *wrong* where it has ground truth and its final disparity fails the dataset's error
rule (`comparison.ERROR_RULES`: D1 on KITTI 2015, 3 px on KITTI 2012, bad-2 on Middlebury,
bad-1 on ETH3D, 3 px on Scene Flow). Its cause is the first rule that holds, in this order:

1. `beyond range`: the true disparity is at or past the volumes' range (no volume can hold it);
2. `out of view`: x - d < 0, the match lies left of the right image;
3. `occluded`: the dataset's non-occluded mask leaves the pixel out, or (without one, where the
   right view's truth exists) the truth fails its own left-right test by more than 1 px. With
   neither (KITTI's `disp_occ_0` alone, an ETH3D scene without `mask0nocc.png`) occlusion cannot
   be tested: `occlusion_tested` is False, the summaries say "not testable", and the occluded
   pixels fall to the later rules;
4. `post-processing`: the network's own disparity (before the left-right check and fill) passes
   the error rule; the check or the fill broke it;
5. `refinement` (a network with `config.refinement`): the disparity before its sub-pixel
   refinement passes the rule; the refinement made it wrong;
6. `no volume had it`: no matching volume (census, corr_s2, corr_s4) has a local best within one
   step of its stride of the truth among its CANDIDATES best local optima: ambiguous or
   textureless matching;
7. `the cascade lost it`: some volume had it (among its best candidates; `volume_best` says
   where it was a volume's very best), the head's matching logits do not have their best there:
   aggregation and the hourglasses moved it away;
8. `regression`: the logits' best bin is the truth's, the head's sub-pixel read-out or the
   up-sampling is not (also every wrong pixel of a head without logits that rules 1-7 leave).

`at discontinuity` is a flag beside the class: the pixel lies on the discontinuity mask.
Every rule reads the stages the viewer already has; "within one step" is |k s - d| <= s for
index k of a volume at stride s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mscv_viz.diagnostics.cost_curves import PixelCurves
from mscv_viz.diagnostics.volumes import Volume

CANDIDATES = 3  # a volume "has" the truth when it is among this many of its best local optima
OCCLUSION_LR_PX = 1.0  # the truth's own left-right test
NOT_WRONG = -1
CAUSES = (
    "beyond range",
    "out of view",
    "occluded",
    "post-processing",
    "refinement",
    "no volume had it",
    "the cascade lost it",
    "regression",
)
BEYOND_RANGE, OUT_OF_VIEW, OCCLUDED, POST_PROCESSING, REFINEMENT, NO_VOLUME, CASCADE, REGRESSION = range(len(CAUSES))
CAUSE_COLORS = (  # one colour per cause, for the class map and the Viser cloud
    (120, 120, 120),
    (170, 110, 60),
    (70, 70, 200),
    (0, 210, 210),
    (255, 140, 170),
    (240, 200, 0),
    (230, 40, 40),
    (200, 60, 220),
)
NOT_TESTABLE = "not testable"  # how the summaries show a cause the pair's data cannot tell
VOLUME_NAMES = ("census", "corr_s2", "corr_s4")  # the volumes rule 5 reads (the ones a net has)


@dataclass(frozen=True)
class WhyWrong:
    """Causes of one pair's wrong pixels."""

    causes: np.ndarray  # (H, W) int8: an index of CAUSES, NOT_WRONG where right or without truth
    at_discontinuity: np.ndarray  # (H, W) bool: wrong and on the discontinuity mask
    volume_best: np.ndarray  # (H, W) bool: some volume's very best was the truth (rule 7's strong case)
    occlusion_tested: bool = True  # False: no non-occluded mask nor right-view truth (rule 3 skipped)
    refinement_tested: bool = False  # True: the network refines, rule 5 read its unrefined disparity
    mask_tested: bool = True  # False: the discontinuity mask has no pixel ("on the mask" not testable)

    def untested(self) -> tuple[str, ...]:
        """The causes this pair's data or network cannot tell (the summaries say "not testable";
        a network without refinement has no refinement cause at all: `shown_causes`)."""
        return () if self.occlusion_tested else ("occluded",)

    def shown_causes(self) -> tuple[str, ...]:
        """The causes a summary lists: every one, less `refinement` for a network without it."""
        return tuple(c for c in CAUSES if c != "refinement" or self.refinement_tested)

    def counts(self) -> dict[str, int]:
        """Wrong pixels per cause (every cause, zeros included)."""
        found = np.bincount(self.causes[self.causes >= 0].astype(np.int64), minlength=len(CAUSES))
        return {c: int(n) for c, n in zip(CAUSES, found, strict=True)}

    def shares(self) -> dict[str, float]:
        """Share (0..1) of the wrong pixels per cause."""
        counts = self.counts()
        total = sum(counts.values())
        return {c: (n / total if total else 0.0) for c, n in counts.items()}

    def discontinuity_shares(self) -> dict[str, float]:
        """Per cause, the share of its pixels that lie on the discontinuity mask."""
        out = {}
        for i, c in enumerate(CAUSES):
            mine = self.causes == i
            out[c] = float(self.at_discontinuity[mine].mean()) if mine.any() else 0.0
        return out

    def class_rgb(self, background: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 3) uint8: each wrong pixel in its cause's colour over a dimmed `background`."""
        H, W = self.causes.shape
        out = (background // 3 if background is not None else np.zeros((H, W, 3), np.uint8)).copy()
        for i, colour in enumerate(CAUSE_COLORS):
            out[self.causes == i] = colour
        return out


def _column(volume: Volume, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n, D) values of `volume` at full-resolution pixels (x, y), turned so that higher is better."""
    D, h, w = volume.data.shape
    cols = volume.data[:, np.minimum(y // volume.stride, h - 1), np.minimum(x // volume.stride, w - 1)].T
    return -cols if volume.polarity == "cost" else cols


def candidates(volume: Volume, x: np.ndarray, y: np.ndarray, count: int = CANDIDATES) -> np.ndarray:
    """(n, count) full-resolution disparities (px) of the `count` best local optima of `volume`
    along disparity at pixels (x, y), best first; NaN where a pixel has fewer optima."""
    v = _column(volume, x, y).astype(np.float32)
    n, D = v.shape
    left = np.concatenate([np.full((n, 1), -np.inf, np.float32), v[:, :-1]], axis=1)
    right = np.concatenate([v[:, 1:], np.full((n, 1), -np.inf, np.float32)], axis=1)
    score = np.where((v >= left) & (v >= right) & np.isfinite(v), v, -np.inf)
    order = np.argsort(-score, axis=1, kind="stable")[:, :count]
    best = np.take_along_axis(score, order, axis=1)
    return np.where(np.isfinite(best), order * float(volume.stride), np.nan).astype(np.float32)


def best_disparity(volume: Volume, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n,) full-resolution disparity (px) of `volume`'s best index at pixels (x, y)."""
    return (np.argmax(_column(volume, x, y), axis=1) * float(volume.stride)).astype(np.float32)


def why_wrong(
    wrong: np.ndarray,
    ground_truth: np.ndarray,
    volumes: Sequence[Volume],
    network_wrong: np.ndarray | None = None,
    logits: Volume | None = None,
    max_disp: float = 192.0,
    ground_truth_noc: np.ndarray | None = None,
    ground_truth_right: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    volume_names: Sequence[str] = VOLUME_NAMES,
    unrefined_wrong: np.ndarray | None = None,
) -> WhyWrong:
    """The cause of every wrong pixel (see the module docstring for the rules, in order).

    wrong: (H, W) bool, the final disparity fails the dataset's rule (and the pixel has truth);
    ground_truth: (H, W) float32 px, NaN unknown; volumes: the matching volumes (those named in
    VOLUME_NAMES are read); network_wrong: (H, W) bool, the same rule on the network's own
    disparity before its left-right check and fill (None: rule 4 is skipped); logits: the head's
    matching logits as a similarity Volume (None: rule 6 has nothing to compare, rule 7 takes the
    rest); ground_truth_noc / ground_truth_right: the non-occluded truth and the right view's
    truth, where the dataset has them; mask: (H, W) bool discontinuity mask; volume_names: the
    volumes rule 6 reads (SGBM: its SAD, with its SGM aggregation as `logits`); unrefined_wrong:
    (H, W) bool, the rule on the network's disparity before its sub-pixel refinement (None: the
    network has none, rule 5 is skipped).
    """
    H, W = wrong.shape
    causes = np.full((H, W), NOT_WRONG, np.int8)
    volume_best = np.zeros((H, W), bool)
    y, x = np.nonzero(wrong)
    d = ground_truth[y, x].astype(np.float32)
    todo = np.ones(len(x), bool)

    def assign(cause: int, where: np.ndarray) -> None:
        hit = todo & where
        causes[y[hit], x[hit]] = cause
        todo[hit] = False

    assign(BEYOND_RANGE, d >= max_disp)
    assign(OUT_OF_VIEW, x - d < 0)
    if ground_truth_noc is not None:
        assign(OCCLUDED, ~np.isfinite(ground_truth_noc[y, x]))
    elif ground_truth_right is not None:
        partner = np.clip(np.round(x - d).astype(np.int64), 0, W - 1)
        back = ground_truth_right[y, partner]
        with np.errstate(invalid="ignore"):
            assign(OCCLUDED, np.isfinite(back) & (np.abs(back - d) > OCCLUSION_LR_PX))
    if network_wrong is not None:
        assign(POST_PROCESSING, ~network_wrong[y, x])
    if unrefined_wrong is not None:
        assign(REFINEMENT, ~unrefined_wrong[y, x])
    matching = [v for v in volumes if v.name in volume_names]
    had_it = np.zeros(len(x), bool)
    for v in matching:
        near = np.abs(candidates(v, x, y) - d[:, None]) <= v.stride
        had_it |= near.any(axis=1)
        best = np.abs(best_disparity(v, x, y) - d) <= v.stride
        volume_best[y[best & todo], x[best & todo]] = True
    if matching:
        assign(NO_VOLUME, ~had_it)
    if logits is not None:
        assign(CASCADE, np.abs(best_disparity(logits, x, y) - d) > logits.stride)
    assign(REGRESSION, np.ones(len(x), bool))
    at_mask = (causes >= 0) & (mask if mask is not None else np.zeros((H, W), bool))
    tested = ground_truth_noc is not None or ground_truth_right is not None
    return WhyWrong(
        causes,
        at_mask,
        volume_best & (causes >= 0),
        tested,
        unrefined_wrong is not None,
        mask_tested=mask is not None and bool(mask.any()),
    )


def pixel_story(why: WhyWrong, curves: PixelCurves, logits_best_px: float = math.nan, network_px: float = math.nan,
                volume_names: Sequence[str] = VOLUME_NAMES, unrefined_px: float = math.nan) -> str:  # fmt: skip
    """One short text for a pixel from its cost curves (`FrameDiagnostics.curves_at`): its truth
    and prediction and, stage by stage, what each preferred and how far that was from the truth
    (with its runner-up optima), then the cause."""
    x, y, true, pred = curves.x, curves.y, curves.true_disparity, curves.predicted_disparity
    if not math.isfinite(true):
        return f"({x}, {y}): predicted {pred:.1f} px; no ground truth here"
    lines = [f"({x}, {y}): true {true:.1f} px, predicted {pred:.1f} px (error {abs(pred - true):.1f} px)"]
    for c in curves.curves:
        if c.name not in volume_names or len(c.disparity_px) < 2:
            continue
        stride = int(round(float(c.disparity_px[1] - c.disparity_px[0])))
        volume = Volume(c.name, c.values.astype(np.float32)[:, None, None], stride, c.polarity, c.label)
        found = [float(v) for v in candidates(volume, np.zeros(1, int), np.zeros(1, int))[0] if np.isfinite(v)]
        others = f" (then {', '.join(f'{v:g}' for v in found[1:])})" if len(found) > 1 else ""
        best = c.best_disparity_px
        lines.append(f"- {c.name}: best {best:g} px, {best - true:+.1f} from the truth{others}")
    if math.isfinite(logits_best_px):
        lines.append(f"- head's logits: best {logits_best_px:g} px, {logits_best_px - true:+.1f} from the truth")
    if math.isfinite(unrefined_px):
        lines.append(
            f"- before the sub-pixel refinement: {unrefined_px:.1f} px ({unrefined_px - true:+.1f} from the truth)"
        )
    if math.isfinite(network_px):
        lines.append(f"- network before its left-right check: {network_px:.1f} px")
    cause = int(why.causes[y, x])
    if cause == NOT_WRONG:
        lines.append("right by the dataset's rule")
    else:
        flag = ", on the discontinuity mask" if why.at_discontinuity[y, x] else ""
        untested = "; occlusion not testable on this pair" if not why.occlusion_tested else ""
        lines.append(f"wrong: **{CAUSES[cause]}**{flag}{untested}")
    return "\n".join(lines)


REFINEMENT_RULE = "refinement (its disparity before the sub-pixel refinement was right); "
RULE_SUMMARY = (
    "Each wrong pixel takes the first cause that holds, in this order: beyond the volumes' range; "
    "out of view (x - d < 0); occluded (the noc mask, or the truth's own left-right test); "
    f"post-processing (the network's own disparity was right); {REFINEMENT_RULE}no volume had it (not among the "
    f"{CANDIDATES} best local optima of census, corr_s2, corr_s4 within one stride step); the cascade "
    "lost it (a volume had it, the head's logits did not); regression (the logits' best bin was right)."
)
OCCLUSION_UNTESTED = (
    "**Occlusion is not testable on this pair**: it has neither a non-occluded mask nor the right "
    "view's truth, so its occluded wrong pixels are counted under the later causes (mostly no "
    "volume had it, the cascade lost it)."
)


MASK_UNTESTED = (
    '**"On the mask" is not testable on this pair**: its truth gives no discontinuity pixels (truth '
    "without values at occluded pixels, as ETH3D's, never fires the mask rule; the Mask tab says why)."
)


def why_markdown(why: WhyWrong, dataset: str) -> str:
    """The causes of one pair as markdown: shares of the wrong pixels, shares on the mask, the rules."""
    counts, shares, on_mask = why.counts(), why.shares(), why.discontinuity_shares()
    total = sum(counts.values())
    lines = [
        f"**{total} wrong pixels** (by {dataset}'s rule)",
        "",
        "| cause | pixels | share | on the mask |",
        "|---|---|---|---|",
    ]
    for c in why.shown_causes():
        mask = f"{100 * on_mask[c]:.0f} %" if why.mask_tested else NOT_TESTABLE
        if c in why.untested():
            lines.append(f"| {c} | {NOT_TESTABLE} | {NOT_TESTABLE} | - |")
        else:
            lines.append(f"| {c} | {counts[c]} | {100 * shares[c]:.1f} % | {mask} |")
    if why.untested():
        lines += ["", OCCLUSION_UNTESTED]
    if not why.mask_tested:
        lines += ["", MASK_UNTESTED]
    rules = RULE_SUMMARY if why.refinement_tested else RULE_SUMMARY.replace(REFINEMENT_RULE, "")
    lines += ["", rules, "", "Click a pixel in Viser (or type x,y) for its story: each stage's choice."]
    return "\n".join(lines)


def why_key(width: int, causes: Sequence[str] = CAUSES, columns: int = 2) -> np.ndarray:
    """(h, width, 3) uint8 key of the cause colours: one swatch and name per cause (of `causes`,
    a pair's `WhyWrong.shown_causes()`), in `columns` columns."""
    from mscv_viz.diagnostics.colors import swatch_key

    return swatch_key([(c, CAUSE_COLORS[CAUSES.index(c)]) for c in causes], width, columns)
