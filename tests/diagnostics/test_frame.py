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
    assert weights_label("mscvnet-lite-thin") == "mscvnet-lite-thin" and weights_label("C:\\w\\x.pt") == "w/x.pt"


def test_a_frame_counts_mask_errors_by_its_datasets_rule_and_lists_its_metrics():
    """The pipeline's mask statistics (3 px) are recounted by the frame's dataset rule, and a
    Middlebury or ETH3D table does not list KITTI's D1."""
    from dataclasses import replace

    from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
    from mscv_viz.datasets.crop import crop_sample
    from mscv_viz.pipeline import Pipeline, ViewerOptions

    sample = crop_sample(open_dataset("kitti2015", SAMPLE_ROOT)[0], 64, 256)
    frame = Pipeline(ViewerOptions(method="sgbm")).run(sample, "kitti2015")
    assert frame.mask_debug.rule.name.startswith("D1") and "d1_all" in frame.metrics_markdown()
    eth3d = replace(frame, dataset="eth3d", mask_debug=frame.mask_debug)
    assert eth3d.mask_debug.rule.name.startswith("bad-1") and "errors (bad-1: > 1 px)" in eth3d.mask_debug.markdown()
    assert "| d1_all |" not in eth3d.metrics_markdown() and "| bad_1 |" in eth3d.metrics_markdown()
    assert "| d1_all |" not in replace(frame, dataset="middlebury").metrics_markdown()
