from dataclasses import replace
from pathlib import Path

import numpy as np

from mscv_viz.datasets.sample import Calibration, StereoSample, pair_name, sample_range, stated_range


def test_a_pair_is_named_after_its_folder_where_the_file_only_names_the_view(tmp_path):
    assert pair_name(Path("middlebury2003/teddy/im2.png")) == "teddy"
    assert pair_name(Path("MiddEval3/trainingQ/Adirondack/im0.png")) == "Adirondack"
    assert pair_name(Path("scans/porch/left.png")) == "porch"
    assert pair_name(Path("aloe/view1.png")) == "aloe"
    assert pair_name(Path("kitti/image_2/000000_10.png")) == "000000_10"  # a name of its own
    assert pair_name(Path("TRAIN/A/0000/left/0006.png")) == "0006"
    assert pair_name(Path("left/im0.png")) == "im0"  # the folder says no more
    (tmp_path / "cones").mkdir()
    assert pair_name(Path(tmp_path / "cones" / "." / "im2.png")) == "cones"


def test_the_range_a_pair_states():
    image = np.zeros((4, 100, 3), np.uint8)
    sample = StereoSample("s", image, image)
    assert sample_range(sample) is None
    assert sample_range(replace(sample, meta={"ndisp": 64})) == 64.0
    calib = Calibration(100.0, 50.0, 2.0, 0.2, ndisp_px=70.0)
    assert sample_range(replace(sample, calib=calib, meta={"ndisp": 64})) == 70.0
    # ETH3D's calib.txt gives the image's width as ndisp: no bound on the disparities
    assert sample_range(replace(sample, meta={"ndisp": 100})) is None
    assert stated_range(None, 100) is None and stated_range(0, 100) is None and stated_range(99, 100) == 99.0
