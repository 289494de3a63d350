import numpy as np
import pytest

from mscv_viz.metrics.middlebury import middlebury_metrics


def test_hand_worked_row():
    gt = np.array([[1, 2, 3, 4, np.nan]], np.float32)
    pred = np.array([[1.4, 2.6, 4.5, 8, 0]], np.float32)  # errors 0.4, 0.6, 1.5, 4
    nocc = np.array([[1, 2, np.nan, np.nan, np.nan]], np.float32)
    out = middlebury_metrics(pred, gt, nocc)
    assert [out[k] for k in ("bad_0_5", "bad_1", "bad_2", "bad_4")] == pytest.approx([75, 50, 25, 0])
    assert out["avgerr"] == pytest.approx(6.5 / 4)
    assert out["rms"] == pytest.approx(np.sqrt((0.16 + 0.36 + 2.25 + 16) / 4), rel=1e-6)
    assert out["bad_0_5_nocc"] == pytest.approx(50) and out["avgerr_nocc"] == pytest.approx(0.5)
    assert out["bad_2_nocc"] == 0 and out["density"] == 1.0


def test_without_nocc():
    out = middlebury_metrics(np.ones((2, 2), np.float32), np.ones((2, 2), np.float32))
    assert out["bad_1"] == 0 and out["rms"] == 0 and out["bad_1_nocc"] is None
