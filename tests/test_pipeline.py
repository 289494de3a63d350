"""The viewer's pipeline: a pair whose disparity range passes the method's reach is shown at the
scale where it fits, its ground truth and camera scaled with it."""

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mscv_viz.datasets.rescale import scale_disparity
from mscv_viz.datasets.sample import Calibration, StereoSample
from mscv_viz.io.images import read_image
from mscv_viz.io.kitti_png import read_kitti_disparity
from mscv_viz.pipeline import Pipeline, ViewerOptions

SAMPLE = Path(__file__).resolve().parents[1] / "mscv_viz" / "samples" / "kitti2015" / "training"


@pytest.fixture(scope="module")
def pair() -> StereoSample:
    box = (slice(200, 328), slice(500, 820))
    left, right = (read_image(SAMPLE / sub / "000000_10.png")[box] for sub in ("image_2", "image_3"))
    gt = read_kitti_disparity(SAMPLE / "disp_occ_0" / "000000_10.png")[box]
    calib = Calibration(721.5, 160.0, 64.0, 0.54, source="test", ndisp_px=304.0)
    return StereoSample("kitti2015/crop", left, right, disparity=gt, calib=calib)


@pytest.mark.filterwarnings("ignore:UNTRAINED")
def test_a_range_past_the_reach_is_shown_at_the_scale_where_it_fits(pair, caplog):
    pipeline = Pipeline(ViewerOptions(weights="untrained", log_volumes=False, num_pixels=1))
    with caplog.at_level(logging.INFO, logger="mscv_viz.pipeline"):
        frame = pipeline.run(pair, "kitti2015")
    assert "kitti2015/crop: its disparities reach 304 px, past mscvnet's 190 px: shown at 0.625 scale (200x80)" in (
        caplog.text
    )
    assert f"kitti2015/crop (mscvnet): d1_all {frame.metrics['d1_all']:.2f} %, " in caplog.text  # the console's word
    assert frame.name == pair.name and frame.left.shape == (80, 200, 3) and frame.prediction.shape == (80, 200)
    np.testing.assert_array_equal(frame.ground_truth, scale_disparity(pair.disparity, (80, 200)))
    assert frame.calib.focal_px == pytest.approx(0.625 * 721.5) and frame.calib.baseline_m == 0.54
    caplog.clear()
    wide = Pipeline(ViewerOptions(method="sgbm", log_volumes=False, num_pixels=1, max_disparity=150.0))
    with caplog.at_level(logging.INFO, logger="mscv_viz.pipeline"):
        assert wide.run(pair, "kitti2015").left.shape == pair.left.shape  # the option over ndisp: it fits
    assert "shown at" not in caplog.text
    uncalibrated = replace(pair, calib=None)
    assert wide.reach == 190.0 and wide.fit_range(uncalibrated) == (uncalibrated, None)


@pytest.mark.filterwarnings("ignore:UNTRAINED")
def test_the_record_says_the_scale_a_pair_is_shown_at_and_why(pair):
    from mscv_viz.datasets.rescale import scale_sample

    frame = Pipeline(ViewerOptions(weights="untrained", log_volumes=False, num_pixels=1)).run(pair, "kitti2015")
    said = "shown and scored at 0.625 scale (200 x 80 of 320 x 128): its range (304 px) passes the network's 190 px"
    assert frame.shown_scale.sentence() == f"{said} (docs/range.md)"
    # enlarged 4x with a range that fits at 0.633: the picture's enlargement sets the scale
    big = scale_sample(pair, 4.0)
    big = replace(big, calib=replace(big.calib, ndisp_px=300.0))
    frame = Pipeline(ViewerOptions(weights="untrained", log_volumes=False, num_pixels=1)).run(big, "kitti2015")
    said = (
        "shown and scored at 0.25 scale (320 x 128 of 1280 x 512): its range (300 px) passes the network's 190 px "
        "and the picture looks enlarged about 4x (docs/range.md)"
    )
    assert frame.shown_scale.sentence() == said
    assert said in frame.description_markdown() and f"| scale | {said} |" in frame.metrics_markdown()
    sgbm = Pipeline(ViewerOptions(method="sgbm", log_volumes=False, num_pixels=1)).run(pair, "kitti2015")
    assert "passes sgbm's 190 px (docs/range.md)" in sgbm.shown_scale.sentence()
    inside = Pipeline(ViewerOptions(method="sgbm", log_volumes=False, num_pixels=1, max_disparity=150.0))
    frame = inside.run(pair, "kitti2015")
    assert frame.shown_scale is None and "scale" not in frame.metrics_markdown() + frame.description_markdown()


@pytest.mark.filterwarnings("ignore:UNTRAINED")
def test_a_grey_pairs_colour_volumes_are_labelled_flat(pair):
    from mscv_viz.diagnostics.volumes import NO_COLOUR

    grey = replace(pair, left=np.repeat(pair.left[..., 1:2], 3, 2), right=np.repeat(pair.right[..., 1:2], 3, 2))
    pipeline = Pipeline(ViewerOptions(weights="untrained", num_pixels=1, max_disparity=150.0))
    frame = pipeline.run(grey, "kitti2015")
    flat = {v.name for v in frame.volumes if v.label.endswith(NO_COLOUR)}
    assert flat == {"ad_u", "ad_v"} and {c.title for c in frame.curves[0].curves} >= {f"ad_u ({NO_COLOUR})"}
    assert not any(v.label.endswith(NO_COLOUR) for v in pipeline.run(pair, "kitti2015").volumes)
