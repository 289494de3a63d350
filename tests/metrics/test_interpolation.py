import numpy as np
import pytest

from mscv_viz.metrics.interpolation import density, fill_prediction

N = np.nan


def test_density():
    disp = np.array([[1, N, 0, -2], [np.inf, 3, 4, 5]], np.float32)
    assert density(disp) == pytest.approx(5 / 8)
    assert density(disp, where=np.array([[1, 1, 0, 0], [0, 0, 0, 0]], bool)) == pytest.approx(0.5)


def test_fill_prediction_scores_what_the_devkit_leaves_empty_as_zero():
    disp = np.array([[N, N, N], [1, N, 3], [N, N, N], [4, 5, 6], [N, N, N]], np.float32)
    expected = [[1, 1, 3], [1, 1, 3], [0, 0, 0], [4, 5, 6], [4, 5, 6]]
    np.testing.assert_array_equal(fill_prediction(disp), expected)  # the interior empty row: 0
    assert (fill_prediction(np.full((2, 3), N, np.float32)) == 0).all()
