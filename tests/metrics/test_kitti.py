import numpy as np
import pytest

from mscv_viz.metrics import summarize
from mscv_viz.metrics.kitti import (
    KittiD1,
    average_per_image,
    d1_counts,
    kitti2012_outliers,
    kitti2015_metrics,
)

N = np.nan
# errors 0, 3.5 (outlier), 4 (not: 4 < 5 % of 100), 6 (outlier), no ground truth
GT = np.array([[10, 10, 100, 100, N]], np.float32)
PRED = np.array([[10, 13.5, 104, 106, 1]], np.float32)


def test_d1_counts_hand_worked_row():
    counts = d1_counts(PRED, GT)
    assert counts["all_outliers"] == 2 and counts["all_valid"] == 4
    assert counts["bg_outliers"] is None and counts["fg_valid"] is None
    split = d1_counts(PRED, GT, obj_map=np.array([[0, 1, 0, 1, 0]], np.uint8))
    assert (split["bg_outliers"], split["bg_valid"], split["fg_outliers"], split["fg_valid"]) == (0, 2, 2, 2)


def test_kitti2015_pair_with_holes_and_missing_noc():
    pred = PRED.copy()
    pred[0, 1] = N  # filled with min(10, 104) = 10: no longer an outlier
    out = kitti2015_metrics(pred, GT)
    assert out["d1_all"] == pytest.approx(25.0) and out["d1_all_outliers"] == 1
    assert out["d1_bg"] is None and out["d1_fg"] is None and out["d1_all_noc"] is None
    assert out["density"] == pytest.approx(3 / 4) and out["density_valid"] == 3
    noc = np.array([[10, N, 100, 100, N]], np.float32)
    assert kitti2015_metrics(PRED, GT, noc)["d1_all_noc"] == pytest.approx(100 / 3)


def test_pooling_differs_from_averaging():
    a_gt, a_pred = np.array([[10, 10]], np.float32), np.array([[10, 20]], np.float32)  # 1 of 2
    b_gt = np.full((1, 8), 10, np.float32)  # 0 of 8
    acc = KittiD1()
    per_pair = [acc.add(a_pred, a_gt), acc.add(b_gt.copy(), b_gt)]
    assert [p["d1_all"] for p in per_pair] == [50.0, 0.0]
    assert acc.result()["d1_all"] == pytest.approx(10.0)  # (1 + 0) / (2 + 8)
    assert summarize("kitti2015", per_pair)["d1_all"] == pytest.approx(10.0)
    assert summarize("kitti2015", acc)["pairs"] == 2
    assert average_per_image(per_pair)["d1_all"] == pytest.approx(25.0)


def test_kitti2012_hand_worked_row():
    gt = np.full((1, 5), 10, np.float32)
    pred = np.array([[10, 12.5, 13.5, 14.5, 15.5]], np.float32)  # errors 0, 2.5, 3.5, 4.5, 5.5
    out = kitti2012_outliers(pred, gt_noc=None, gt_all=gt)
    assert [out[f"out_all_{t}"] for t in (2, 3, 4, 5)] == pytest.approx([80, 60, 40, 20])
    assert out["avg_all"] == pytest.approx(3.2)
    assert out["out_noc_3"] is None and out["avg_noc"] is None and out["density"] == 1.0


def test_kitti2012_set_is_averaged_per_image():
    gt_a, gt_b = np.full((1, 2), 10, np.float32), np.full((1, 8), 10, np.float32)
    per_image = [kitti2012_outliers(gt_a + [[0, 5]], gt_a, gt_a), kitti2012_outliers(gt_b, gt_b, gt_b)]
    summary = summarize("kitti2012", per_image)
    assert summary["out_noc_3"] == pytest.approx(25.0) and summary["avg_all"] == pytest.approx(1.25)
    assert summary["pairs"] == 2


def test_real_ground_truth_against_itself(kitti_sample):
    from mscv_viz.io.kitti_png import read_kitti_disparity

    gt = read_kitti_disparity(kitti_sample / "training/disp_occ_0/000000_10.png")
    out = kitti2015_metrics(gt, gt)  # sparse prediction: interpolated, exact where GT exists
    assert out["d1_all"] == 0 and out["density"] == 1.0
    shifted = kitti2015_metrics(gt + 4, gt)  # 4 px > 3 px and > 5 % of every d < 80
    assert out["d1_all_valid"] == shifted["d1_all_outliers"] and shifted["d1_all"] == 100
