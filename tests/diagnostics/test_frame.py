"""The per-pair record's own derivations, on hand-worked arrays."""

import numpy as np

from mscv_viz.diagnostics.frame import disparity_range, loss_weight_map, usable_ground_truth

N = np.nan


def test_disparity_range_from_the_truth_else_the_prediction():
    prediction = np.arange(1000, dtype=np.float32).reshape(10, 100)
    assert disparity_range(prediction, np.array([[3.0, N], [40.0, 7.0]], np.float32)) == (0.0, 40.0)
    assert disparity_range(prediction, None) == (0.0, float(np.percentile(prediction, 99.5)))
    assert disparity_range(np.full((2, 2), N, np.float32), None) == (0.0, 192.0)  # nothing predicted
    assert disparity_range(np.zeros((2, 2), np.float32), None) == (0.0, 1.0)  # never an empty range


def test_ground_truth_without_a_finite_pixel_is_none():
    assert usable_ground_truth(None) is None
    assert usable_ground_truth(np.full((2, 2), N, np.float32)) is None
    gt = np.array([[N, 1.0]], np.float32)
    assert usable_ground_truth(gt) is gt


def test_loss_weight_is_one_minus_lambda_on_the_mask_and_nan_without_truth():
    gt = np.array([[5.0, N, 6.0]], np.float32)
    mask = np.array([[True, True, False]])
    np.testing.assert_array_equal(loss_weight_map(gt, mask, 0.5), [[0.5, N, 1.0]])
    assert loss_weight_map(gt, mask, 0.5).dtype == np.float32


def test_weights_are_named_without_this_machines_paths(tmp_path):
    from mscv_viz.diagnostics.frame import weights_label

    assert weights_label(str(tmp_path / "weights" / "mscvnet.pt")) == "weights/mscvnet.pt"
    assert weights_label("runs/site/last.pt") == "site/last.pt"
    assert weights_label("mscvnet-real") == "mscvnet-real" and weights_label("C:\\w\\x.pt") == "w/x.pt"
