import numpy as np
import pytest

from mscv_viz.metrics.sceneflow import sceneflow_metrics


def test_hand_worked_row_and_validity_range():
    gt = np.array([[0, 10, 20, 191.5, 192, np.nan]], np.float32)  # the last two are excluded
    pred = np.array([[0.5, 12, 24, 191.5, 0, 7]], np.float32)  # errors 0.5, 2, 4, 0
    out = sceneflow_metrics(pred, gt)
    assert out["epe"] == pytest.approx(6.5 / 4)
    assert out["bad_1"] == pytest.approx(50.0) and out["bad_3"] == pytest.approx(25.0)
    assert out["density"] == 1.0


def test_no_valid_pixels():
    out = sceneflow_metrics(np.zeros((1, 2), np.float32), np.full((1, 2), 500, np.float32))
    assert out["epe"] is None and out["bad_3"] is None
