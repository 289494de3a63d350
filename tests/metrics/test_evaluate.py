import numpy as np
import pytest

from mscv_viz.datasets.sample import StereoSample
from mscv_viz.errors import InputError
from mscv_viz.metrics import evaluate_pair, summarize


def _sample(gt, noc=None):
    image = np.zeros(gt.shape + (3,), np.uint8)
    return StereoSample("test/x", image, image, disparity=gt, disparity_noc=noc)


GT = np.array([[10, 10, 100, 100, np.nan]], np.float32)
PRED = np.array([[10, 13.5, 104, 106, 1]], np.float32)  # errors 0, 3.5, 4, 6


@pytest.mark.parametrize(
    ("name", "key", "value"),
    [
        ("kitti2015", "d1_all", 50.0),
        ("kitti2012", "out_all_3", 75.0),
        ("sceneflow", "bad_3", 75.0),
        ("middlebury2014", "bad_4", 25.0),
        ("middlebury2003", "avgerr", 13.5 / 4),
        ("pairs", "d1_all", 50.0),
    ],
)
def test_each_family(name, key, value):
    assert evaluate_pair(name, PRED, _sample(GT))[key] == pytest.approx(value)


def test_pairs_keys():
    out = evaluate_pair("pairs", PRED, _sample(GT))
    assert out == pytest.approx(
        {"epe": 13.5 / 4, "d1_all": 50.0, "bad_1": 75.0, "bad_2": 75.0, "bad_3": 75.0, "density": 1.0}
    )


def test_no_ground_truth_and_errors():
    sample = StereoSample("test/y", np.zeros((1, 4, 3), np.uint8), np.zeros((1, 4, 3), np.uint8))
    assert evaluate_pair("kitti2015", np.array([[1, np.nan, 2, 3]]), sample) == {"density": 0.75}
    with pytest.raises(InputError, match=r"prediction shape \(2, 2\) differs"):
        evaluate_pair("pairs", np.zeros((2, 2)), sample)
    with pytest.raises(InputError, match="no metrics for dataset 'tartanair'"):
        evaluate_pair("tartanair", np.zeros((1, 4)), sample)


def test_summarize_averages_other_families():
    results = [evaluate_pair("sceneflow", PRED, _sample(GT)), evaluate_pair("sceneflow", GT, _sample(GT))]
    summary = summarize("sceneflow", results)
    assert summary["bad_3"] == pytest.approx(37.5) and summary["pairs"] == 2


def test_metrics_line_shows_the_headline_first_with_units():
    from mscv_viz.metrics import metrics_line

    scores = {"avgerr": 1.2, "bad_1": 12.4, "bad_2": 6.864, "rms": None, "density": 1.0}
    assert metrics_line("middlebury2014", scores) == "bad_2 6.86 %, bad_1 12.40 %, avgerr 1.20 px"
    assert metrics_line("eth3d", scores) == "bad_1 12.40 %, bad_2 6.86 %, avgerr 1.20 px"
    assert metrics_line("kitti2015", {"d1_all": 3.0, "epe": float("nan")}) == "d1_all 3.00 %"
    assert metrics_line("pairs", {}) == ""
