import numpy as np
import pytest

from mscv_viz.datasets.calibration import middlebury_calib_fields
from mscv_viz.datasets.middlebury import MiddleburyDataset
from mscv_viz.datasets.rescale import scale_disparity, scale_sample, write_scaled_scene
from mscv_viz.io.pfm import read_pfm, write_pfm
from tests.datasets.conftest import write_gray, write_rgb

CALIB = "cam0=[100 0 4; 0 100 3; 0 0 1]\ncam1=[100 0 5; 0 100 3; 0 0 1]\ndoffs=1\nbaseline=150\nndisp=16\nvmin=2\n"


def test_scale_disparity_multiplies_by_the_width_ratio_and_keeps_unknown():
    d = np.array([[1.0, np.nan], [3.0, 4.0]], np.float32)
    up = scale_disparity(d, (4, 4))
    assert up.shape == (4, 4) and np.isnan(up[:2, 2:]).all()
    np.testing.assert_array_equal(up[2:, :2], 6.0)


def test_a_scene_written_at_twice_its_size(tmp_path):
    scene = tmp_path / "Piano"
    write_rgb(scene / "im0.png")
    write_rgb(scene / "im1.png", seed=1)
    truth = np.full((6, 8), 3.5, np.float32)
    truth[0, 0] = np.inf
    write_pfm(scene / "disp0GT.pfm", truth)
    write_gray(scene / "mask0nocc.png", np.full((6, 8), 255, np.uint8))
    (scene / "calib.txt").write_text(CALIB)
    out = write_scaled_scene(scene, tmp_path / "big" / "Piano", 2)
    big = MiddleburyDataset(out)[0]
    assert big.shape == (12, 16) and big.disparity_noc is not None
    np.testing.assert_array_equal(read_pfm(out / "disp0GT.pfm", allow_nonfinite=True)[:2, :2], np.inf)
    assert np.nanmax(big.disparity) == 7.0 and np.isnan(big.disparity).sum() == 4
    fields = middlebury_calib_fields(out / "calib.txt")
    assert fields["ndisp"] == 32 and fields["vmin"] == 4 and fields["baseline"] == 150
    assert fields["cam0"][0, 0] == 200 and fields["cam0"][0, 2] == 8 and fields["doffs"] == 2

    half = scale_sample(big, 0.5)
    small = MiddleburyDataset(scene)[0]
    assert half.shape == small.shape and half.meta["scale"] == 0.5 and half.meta["full_size"] == (12, 16)
    np.testing.assert_array_equal(half.disparity, small.disparity)
    assert half.calib.ndisp_px == 16 and half.calib.focal_px == 100 and half.calib.baseline_m == big.calib.baseline_m
    with pytest.raises(Exception, match="positive"):
        scale_sample(big, 0)
