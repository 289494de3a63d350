import cv2
import numpy as np
import pytest

from mscv_viz.datasets.middlebury import MiddleburyDataset
from mscv_viz.errors import DatasetLayoutError
from mscv_viz.io.pfm import write_pfm
from tests.datasets.conftest import write_gray, write_rgb

CALIB = "cam0=[100 0 4; 0 100 3; 0 0 1]\ncam1=[100 0 5; 0 100 3; 0 0 1]\ndoffs=1\nbaseline=150\nndisp=16\n"


def _scene_2014(folder, inf_at=(0, 0)):
    write_rgb(folder / "im0.png")
    write_rgb(folder / "im1.png", seed=1)
    disp = np.full((6, 8), 3.5, np.float32)
    disp[inf_at] = np.inf
    write_pfm(folder / "disp0GT.pfm", disp)
    mask = np.full((6, 8), 255, np.uint8)
    mask[:, :2] = 128
    write_gray(folder / "mask0nocc.png", mask)
    (folder / "calib.txt").write_text(CALIB)


def test_2003_layout(sample_data, assert_gt_aligns):
    ds = MiddleburyDataset(sample_data / "middlebury2003")
    assert ds.name == "middlebury2003" and ds.names == ["kitti"]
    sample = ds[0]
    raw = cv2.imread(str(sample_data / "middlebury2003" / "kitti" / "disp2.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(sample.disparity, np.where(raw == 0, np.nan, raw / 4).astype(np.float32))
    assert sample.calib is None
    assert_gt_aligns(sample)


def test_2006_layout_as_opencv_ships_aloe(sample_data, assert_gt_aligns):
    ds = MiddleburyDataset(sample_data / "middlebury2006-opencv" / "kitti")
    assert ds.name == "middlebury2006" and ds.names == ["kitti"]
    sample = ds["kitti"]
    assert sample.disparity.shape == sample.left.shape[:2] == (320, 600)
    assert np.nanmax(sample.disparity) == 64  # scale 1: values are pixels (the crop's largest is 64.09 px)
    assert_gt_aligns(sample)


def test_2014_scene_and_folder_of_scenes(tmp_path):
    _scene_2014(tmp_path / "Piano-perfect")
    _scene_2014(tmp_path / "Adirondack-perfect", inf_at=(1, 3))
    ds = MiddleburyDataset(tmp_path)
    assert ds.name == "middlebury2014" and ds.names == ["Adirondack-perfect", "Piano-perfect"]
    sample = ds[0]
    assert np.isnan(sample.disparity[1, 3]) and np.isfinite(sample.disparity).sum() == 47
    assert np.isnan(sample.disparity_noc[:, :2]).all() and np.isfinite(sample.disparity_noc).sum() == 35
    assert sample.calib.baseline_m == pytest.approx(0.15) and sample.calib.doffs_px == 1
    assert sample.meta["ndisp"] == 16
    single = MiddleburyDataset(tmp_path / "Piano-perfect")
    assert single.names == ["Piano-perfect"]


def test_mixed_layouts_and_bad_root(sample_data, tmp_path):
    _scene_2014(tmp_path / "Piano")
    (tmp_path / "kitti").symlink_to(sample_data / "middlebury2003" / "kitti")
    assert MiddleburyDataset(tmp_path).name == "middlebury"
    with pytest.raises(DatasetLayoutError, match=r"expected im0\.png \+ im1\.png \(2014\)"):
        MiddleburyDataset(sample_data / "kitti2015")
