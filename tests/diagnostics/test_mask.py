"""The mask debugger on hand-worked rows: figure 3's profile, the per-pixel loss, the statistics."""

import math

import numpy as np
import pytest
import torch

from mscv_viz.diagnostics.mask import (
    NO_LOSS_RGB,
    class_statistics,
    compute_mask,
    densest_row,
    dilate,
    loss_image,
    loss_range,
    mask_classes,
    mask_debug,
    pixel_loss,
    row_profile,
)
from mscv_viz.ops.loss import mscv_loss

N = np.nan


def test_profile_of_a_large_object_row():
    # x:  0  1  2  3  4  5   D = 0 0 3 3 0 0 -> Y = 0 1 -1 0 4 5: an object (x 2..3) nearer than
    # the background hides x 2..3 behind x 1 (Ymax 1): Ym = x 1 and y1 = x 2 are marked; Yk - yn =
    # 4 - 0 > eps, so (yn, Yk) = (3, 4) are marked too (the row jumps up again).
    gt = np.array([[0.0, 0.0, 3.0, 3.0, 0.0, 0.0]], np.float32)
    p = row_profile(gt, 0, eps=1.0)
    np.testing.assert_array_equal(p.y, [0, 1, -1, 0, 4, 5])
    np.testing.assert_array_equal(p.y_max, [0, 1, 1, 1, 4, 5])
    np.testing.assert_array_equal(p.difference, [0, 0, 2, 1, 0, 0])
    np.testing.assert_array_equal(p.hidden, [0, 0, 1, 0, 0, 0])  # M = 1 is not > eps
    np.testing.assert_array_equal(p.marked, compute_mask(gt, 1.0)[0])
    assert p.marked[1] and p.marked[2]


def test_profile_skips_columns_without_truth():
    gt = np.array([[0.0, N, 4.0, 0.0]], np.float32)
    p = row_profile(gt, 0, eps=1.0)
    assert math.isnan(p.y[1]) and math.isnan(p.difference[1]) and not p.hidden[1] and not p.marked[1]
    np.testing.assert_array_equal(p.y_max[[0, 2, 3]], [0, 0, 3])
    with pytest.raises(ValueError, match="row 5 outside"):
        row_profile(gt, 5, 1.0)


def test_pixel_loss_is_the_papers_term_and_its_mean_is_the_training_loss():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1, 100, (6, 9)).astype(np.float32)
    gt[0, :3] = N
    gt[1, 0] = 250.0  # outside the loss's 0 < d < 192
    pred = gt + rng.normal(0, 4, gt.shape).astype(np.float32)
    pred[0, :3] = 5.0
    mask = compute_mask(gt, 1.0)
    loss = pixel_loss(pred, gt, mask, 0.5)
    assert np.isnan(loss[0, :3]).all() and np.isnan(loss[1, 0])
    e = np.abs(gt[2, 4] - pred[2, 4]) * (1 - 0.5 * mask[2, 4])
    assert loss[2, 4] == pytest.approx(max(1.0, e) ** 0.125)
    t = lambda a: torch.from_numpy(a)[None, None]  # noqa: E731
    expected = mscv_loss(t(pred), t(gt), t(mask), tau=1.0, lam=0.5)
    assert np.nanmean(loss) == pytest.approx(float(expected), rel=1e-5)
    assert np.nanmin(loss) >= 1.0 and np.nanmax(loss) <= 192**0.125


def test_class_statistics_count_pixels_errors_and_share():
    gt = np.array([[10.0, 10.0, N, 10.0]], np.float32)
    pred = np.array([[10.0, 20.0, 3.0, 11.0]], np.float32)
    mask = np.array([[False, True, False, False]])
    stats = {s.name: s for s in class_statistics(pred, gt, mask, pixel_loss(pred, gt, mask, 0.5))}
    d, c, none = stats["discontinuity"], stats["continuous"], stats["no ground truth"]
    assert (d.pixels, d.errors, d.share, d.mean_error_px) == (1, 1, 0.25, 10.0)
    assert (c.pixels, c.errors, c.mean_error_px) == (2, 0, 0.5)
    assert c.mean_loss == pytest.approx(1.0)  # errors below tau = 1 px
    assert d.mean_loss == pytest.approx(5.0**0.125)  # 10 px halved by lambda = 0.5
    assert none.pixels == 1 and math.isnan(none.mean_error_px) and math.isnan(none.error_rate)
    np.testing.assert_array_equal(mask_classes(pred, gt, mask), [[0, 2, 0, 0]])


def test_densest_row_dilation_and_the_whole_debugger():
    mask = np.zeros((5, 8), bool)
    mask[3, 2:5] = True
    mask[1, 1] = True
    assert densest_row(mask) == 3 and densest_row(np.zeros((4, 2), bool)) == 2
    grown = dilate(np.eye(5, dtype=bool) & (np.arange(5) == 2), 1)
    assert grown.sum() == 9 and grown[1:4, 1:4].all()
    gt = np.tile(np.array([0, 0, 3, 3, 0, 0, 0, 0], np.float32), (4, 1))
    gt[2] = 0.0
    debug = mask_debug(gt + 0.5, gt, eps=1.0, loss_lambda=0.5)
    assert debug.profile.row == 0 and debug.mask[0].any() and not debug.mask[2].any()
    assert "| discontinuity |" in debug.markdown() and "eps = 1 px" in debug.markdown()
    assert mask_debug(gt, gt, eps=5.0).mask.sum() < debug.mask.sum()  # a larger eps marks less


def test_loss_image_ranges_on_the_labelled_pixels_and_spreads_sparse_truth():
    loss = np.full((9, 9), np.nan, np.float32)
    loss[4, 4] = 1.2  # one labelled pixel, as on KITTI's sparse ground truth
    loss[0, 0] = 1.0
    lo, hi = loss_range(loss)
    assert lo == 1.0 and 1.19 < hi <= 1.2  # not the fixed 1 .. 1.93: the largest value is bright
    rgb, span = loss_image(loss, radius=1)
    assert span == (lo, hi)
    assert (rgb[3:6, 3:6] == rgb[4, 4]).all() and tuple(rgb[4, 4]) != NO_LOSS_RGB  # spread to its neighbours
    assert tuple(rgb[8, 8]) == NO_LOSS_RGB and tuple(rgb[2, 6]) == NO_LOSS_RGB  # no truth near
    assert tuple(loss_image(loss)[0][3, 3]) == NO_LOSS_RGB  # radius 0: only the labelled pixels
    assert loss_range(np.full((2, 2), np.nan)) == (1.0, 2.0)  # no labelled pixel at all


def test_errors_are_counted_by_the_datasets_rule():
    """The statistics used "> 3 px" on every dataset where Why wrong uses the dataset's rule: a
    1.5 px error is wrong on ETH3D (bad-1), right on Middlebury (bad-2) and KITTI; a 4 px error
    at 100 px is right by KITTI 2015's D1 (under 5 %), wrong by KITTI 2012's Out-3."""
    from mscv_viz.diagnostics.mask import error_rule, mask_debug

    gt = np.full((8, 16), 100.0, np.float32)
    pred = gt.copy()
    pred[:, :4] += 1.5
    pred[:, 4:8] += 4.0
    wrong = {d: int(error_rule(d).wrong(pred, gt).sum()) for d in ("eth3d", "middlebury2014", "kitti2015", "kitti2012")}
    assert wrong == {"eth3d": 64, "middlebury2014": 32, "kitti2015": 0, "kitti2012": 32}
    debug = mask_debug(pred, gt, rule=error_rule("eth3d"))
    continuous = next(s for s in debug.statistics if s.name == "continuous")
    assert continuous.errors == 64 and "errors (bad-1: > 1 px)" in debug.markdown()
    assert mask_debug(pred, gt).with_rule(error_rule("eth3d"), pred, gt).statistics == debug.statistics


def test_truth_without_values_at_occlusions_gives_an_empty_mask_and_says_so():
    # An object (d 3, x 4..5) before a background (d 0) hides background x 1..3 in the right view.
    with_occlusions = np.array([[0, 0, 0, 0, 3, 3, 0, 0]], np.float32)
    without = np.array([[0, N, N, N, 3, 3, 0, 0]], np.float32)  # ETH3D's truth: no value there
    prediction = np.zeros_like(with_occlusions)
    assert compute_mask(with_occlusions, 1.0).any() and not compute_mask(without, 1.0).any()
    assert "No discontinuity pixels" not in mask_debug(prediction, with_occlusions).markdown()
    md = mask_debug(prediction, without).markdown()
    assert "**No discontinuity pixels on this pair**" in md and "ETH3D" in md
    assert md.index("No discontinuity") < md.index("| class |")  # said before the table
