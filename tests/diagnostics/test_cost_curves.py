import math

import numpy as np
import pytest
import torch

from mscv_viz.diagnostics.cost_curves import (
    PIXEL_KINDS,
    default_pixels,
    interior,
    pick_pixels,
    pixel_cost_curves,
    worst_pixels,
)
from mscv_viz.diagnostics.volumes import Volume
from mscv_viz.model.stages import Stages


def coded(num_disp: int, h: int, w: int) -> np.ndarray:
    """value = 1000 y + 10 x + k: every sample says where it came from."""
    k, y, x = np.meshgrid(np.arange(num_disp), np.arange(h), np.arange(w), indexing="ij")
    return (1000 * y + 10 * x + k).astype(np.float32)


def test_full_resolution_pixel_maps_to_each_stride():
    s2 = Volume("census", coded(6, 5, 8), 2, "cost", "census")
    s4 = Volume("corr_s4", coded(3, 3, 4), 4, "similarity", "corr")
    pc = pixel_cost_curves([s2, s4], x=11, y=9)
    census, corr = pc.curves
    np.testing.assert_array_equal(census.values, 1000 * 4 + 10 * 5 + np.arange(6))  # (11 // 2, 9 // 2)
    np.testing.assert_array_equal(census.disparity_px, [0, 2, 4, 6, 8, 10])  # d_full = 2 k
    np.testing.assert_array_equal(corr.values, 1000 * 2 + 10 * 2 + np.arange(3))  # (11 // 4, 9 // 4)
    np.testing.assert_array_equal(corr.disparity_px, [0, 4, 8])
    assert census.best_disparity_px == 0.0 and corr.best_disparity_px == 8.0  # argmin / argmax
    assert math.isnan(pc.true_disparity) and math.isnan(pc.predicted_disparity)


def test_marks_true_and_predicted_disparity():
    v = Volume("census", coded(4, 2, 2), 2, "cost", "c")
    gt = np.array([[np.nan, 3.0], [1.0, 2.0]], np.float32)
    pred = np.full((2, 2), 7.5, np.float32)
    pc = pixel_cost_curves([v], 1, 0, prediction=pred, ground_truth=gt)
    assert (pc.true_disparity, pc.predicted_disparity, pc.label) == (3.0, 7.5, "(1, 0)")
    assert math.isnan(pixel_cost_curves([v], 0, 0, pred, gt).true_disparity)


def test_reads_a_stages_record():
    z = torch.zeros(1, 3, 2, 3)
    stages = Stages(left_s2=z, right_s2=z, census_cost_s2=torch.from_numpy(coded(4, 2, 3))[None])
    pc = pixel_cost_curves(stages, 5, 3)
    assert [c.name for c in pc.curves] == ["census"]
    np.testing.assert_array_equal(pc.curves[0].values, 1000 + 20 + np.arange(4))


def test_pixel_outside_a_volume_is_refused():
    with pytest.raises(ValueError, match="outside volume census"):
        pixel_cost_curves([Volume("census", coded(2, 2, 2), 2, "cost", "c")], 4, 0)


def test_worst_pixels_largest_first_and_apart():
    gt = np.full((50, 100), 10.0, np.float32)
    pred = gt.copy()
    pred[10, 10], pred[10, 12], pred[40, 80], pred[30, 50] = 60.0, 59.0, 40.0, 30.0
    gt[0, 0], pred[0, 0] = np.nan, 500.0  # no ground truth: never chosen
    assert worst_pixels(pred, gt, count=3, min_distance=24) == [(10, 10), (80, 40), (50, 30)]
    assert worst_pixels(pred, gt, count=2, min_distance=1) == [(10, 10), (12, 10)]
    assert worst_pixels(pred, np.full_like(gt, np.nan)) == []


def test_default_pixels_inside_the_image():
    pixels = default_pixels((30, 40), 3)  # interior: columns 4..38, rows 2..28
    assert pixels == [(12, 20), (21, 20), (29, 20)]


def test_default_pixels_keep_off_the_borders_and_cover_the_error_types():
    H, W = 100, 400
    gt = np.full((H, W), 20.0, np.float32)
    pred = gt.copy()
    pred[0, 0] = 90.0  # the largest error of all, on the border: never picked
    pred[50, 300] = 60.0  # the largest error inside
    mask = np.zeros((H, W), bool)
    mask[30, 200] = True
    pred[30, 200] = 25.0  # an error on the mask
    picked = pick_pixels(pred, gt, mask, count=3)
    assert [k for _, _, k in picked] == list(PIXEL_KINDS[:3])
    assert picked[0][:2] == (300, 50) and picked[1][:2] == (200, 30)
    x, y, _ = picked[2]
    assert abs(pred[y, x] - gt[y, x]) < 1.0
    (x0, x1), (y0, y1) = interior((H, W))
    assert (x0, x1, y0, y1) == (40, 384, 8, 92)
    assert all(x0 <= x < x1 and y0 <= y < y1 for x, y, _ in picked)
    more = pick_pixels(pred, gt, mask, count=5)
    assert len(more) == 5 and len({(x, y) for x, y, _ in more}) == 5
    assert [k for _, _, k in more][3:] == ["next largest error (#2)", "next largest error (#3)"]
    # An empty mask (ETH3D's truth): no mask pixel, and no two pixels share a label.
    plain = pick_pixels(pred, gt, np.zeros((H, W), bool), count=3)
    assert [k for _, _, k in plain] == ["largest error", "correct (< 1 px)", "next largest error (#2)"]


def test_without_ground_truth_the_pixels_say_so():
    picked = pick_pixels(np.zeros((60, 200), np.float32), None, None, 3)
    assert len(picked) == 3 and {k for _, _, k in picked} == {"no ground truth here"}
    curves = pixel_cost_curves([], 10, 10, None, None, kind="no ground truth here")
    assert "no ground truth here" in curves.summary()
