"""Two records of one pair compared: the maps agree with the per-pixel rule, the tables with the metrics."""

import numpy as np
import pytest

from mscv_viz.comparison import NO_GROUND_TRUTH, ONLY_A_RIGHT, ONLY_B_RIGHT, pixel_errors, who_is_right
from mscv_viz.datasets import open_dataset
from mscv_viz.diagnostics.frame_comparison import WHO_COLORS, compare_frames, diverging_rgb, who_colours
from mscv_viz.pipeline import Pipeline, ViewerOptions


@pytest.fixture(scope="module")
def kitti_pair(sample_data):
    sample = open_dataset("kitti2015", sample_data / "kitti2015")[0]
    frames = [
        Pipeline(ViewerOptions(method=m, log_volumes=False)).run(sample, "kitti2015") for m in ("sgbm", "sgbm-filtered")
    ]
    return sample, frames


def test_the_comparison_of_two_records_matches_the_per_pixel_rule(kitti_pair):
    sample, (a, b) = kitti_pair
    c = compare_frames(a, b, sample, "sgbm", "sgbm-filtered")
    has_gt, wrong_a = pixel_errors("kitti2015", a.prediction, sample)
    _, wrong_b = pixel_errors("kitti2015", b.prediction, sample)
    np.testing.assert_array_equal(c.who, who_is_right(has_gt, wrong_a, wrong_b))
    assert (c.who == NO_GROUND_TRUTH).sum() == (~has_gt).sum()
    assert sum(c.shares.values()) == pytest.approx(100.0)
    # the metrics say A and B differ by as much as the classes do: D1(B) - D1(A) = only A right - only B right
    d1 = b.metrics["d1_all"] - a.metrics["d1_all"]
    assert d1 == pytest.approx(c.shares["only A right"] - c.shares["only B right"], abs=1e-6)
    np.testing.assert_allclose(c.difference, b.prediction - a.prediction, equal_nan=True)
    assert np.isnan(c.error_difference[~has_gt]).all() and np.isfinite(c.error_difference[has_gt]).all()
    H, W = sample.shape
    for image in (c.difference_rgb(), c.error_difference_rgb(), c.who_rgb()):
        assert image.dtype == np.uint8 and image.shape[1:] == (W, 3) and image.shape[0] > H  # a key below
    table = c.metrics_markdown()
    assert "| d1_all |" in table and f"{d1:+.3f}" in table and "only B right" in table
    assert c.wta_markdown() is not None  # SGBM's own volumes are scored in both records


def test_colours_of_the_maps():
    who = np.array([[ONLY_A_RIGHT, ONLY_B_RIGHT, NO_GROUND_TRUTH]], np.uint8)
    assert who_colours(who)[0].tolist() == [list(WHO_COLORS[c]) for c in who[0]]
    rgb = diverging_rgb(np.array([[-5.0, 0.0, 5.0, np.nan]], np.float32), 5.0)
    assert rgb[0, 1].tolist() == [255, 255, 255] and rgb[0, 3].tolist() == [0, 0, 0]
    assert rgb[0, 0, 2] > rgb[0, 0, 0] and rgb[0, 2, 0] > rgb[0, 2, 2]  # negative blue, positive red
