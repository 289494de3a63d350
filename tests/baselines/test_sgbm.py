import numpy as np
import pytest

from mscv_viz.baselines.sgbm import sgbm_disparity
from mscv_viz.errors import InputError


def test_known_shift_recovered():
    rng = np.random.default_rng(0)
    left = (rng.random((64, 300, 3)) * 255).astype(np.uint8)
    right = np.roll(left, -9, axis=1)  # left(x) = right(x - 9)
    d = sgbm_disparity(left, right)
    inner = d[8:-8, 200:-16]
    assert np.nanmedian(inner) == pytest.approx(9, abs=0.1) and np.isfinite(inner).mean() > 0.9
    assert np.isnan(d[:, :150]).all()  # SGBM cannot search the leftmost 192 columns


def test_too_narrow_is_a_clear_error():
    with pytest.raises(InputError, match="needs more than 194 px"):
        sgbm_disparity(np.zeros((40, 150, 3), np.uint8), np.zeros((40, 150, 3), np.uint8))


def test_filtered_mode_sets_the_filters_and_scores_better_on_kitti():
    from mscv_viz.baselines.sgbm import make_sgbm
    from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
    from mscv_viz.metrics import evaluate_pair

    m = make_sgbm("sgbm-filtered")
    assert (m.getMode(), m.getUniquenessRatio(), m.getSpeckleWindowSize(), m.getSpeckleRange()) == (
        make_sgbm("sgbm").getMode(),
        10,
        100,
        2,
    )
    sample = open_dataset("kitti2015", SAMPLE_ROOT)[0]
    d1 = {
        mode: evaluate_pair("kitti2015", sgbm_disparity(sample.left, sample.right, mode=mode), sample)["d1_all"]
        for mode in ("sgbm", "sgbm-filtered")
    }
    assert d1["sgbm-filtered"] < d1["sgbm"] - 1.0, d1
