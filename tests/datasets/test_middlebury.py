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


def test_2006_truth_stored_as_rgb_with_equal_channels(sample_data, tmp_path):
    import shutil

    scene = tmp_path / "kitti"
    shutil.copytree(sample_data / "middlebury2006-opencv" / "kitti", scene)
    grey = cv2.imread(str(scene / "kittiGT.png"), cv2.IMREAD_UNCHANGED)
    assert grey.ndim == 2
    cv2.imwrite(str(scene / "kittiGT.png"), cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    sample = MiddleburyDataset(scene)[0]
    expected = MiddleburyDataset(sample_data / "middlebury2006-opencv" / "kitti")[0].disparity
    np.testing.assert_array_equal(sample.disparity, expected)


def test_2014_scene_and_folder_of_scenes(tmp_path):
    _scene_2014(tmp_path / "Piano-perfect")
    _scene_2014(tmp_path / "Adirondack-perfect", inf_at=(1, 3))
    ds = MiddleburyDataset(tmp_path)
    assert ds.name == "middlebury2014" and ds.names == ["Adirondack-perfect", "Piano-perfect"]
    sample = ds[0]
    assert np.isnan(sample.disparity[1, 3]) and np.isfinite(sample.disparity).sum() == 47
    assert np.isnan(sample.disparity_noc[:, :2]).all() and np.isfinite(sample.disparity_noc).sum() == 35
    assert sample.calib.baseline_m == pytest.approx(0.15) and sample.calib.doffs_px == 1
    assert sample.meta["ndisp"] == 16 and sample.calib.ndisp_px == 16
    single = MiddleburyDataset(tmp_path / "Piano-perfect")
    assert single.names == ["Piano-perfect"]


def test_mixed_layouts_and_bad_root(sample_data, tmp_path):
    _scene_2014(tmp_path / "Piano")
    (tmp_path / "kitti").symlink_to(sample_data / "middlebury2003" / "kitti")
    assert MiddleburyDataset(tmp_path).name == "middlebury"
    with pytest.raises(DatasetLayoutError, match=r"expected im0\.png \+ im1\.png \(2014, ETH3D"):
        MiddleburyDataset(sample_data / "kitti2015")


def test_middeval3_own_layout(tmp_path):
    """MiddEval3/trainingQ/<scene>/ and testQ/<scene>/ (no ground truth there) as `--root MiddEval3`."""
    _scene_2014(tmp_path / "MiddEval3" / "trainingQ" / "Adirondack")
    _scene_2014(tmp_path / "MiddEval3" / "trainingQ" / "Piano")
    write_rgb(tmp_path / "MiddEval3" / "testQ" / "Australia" / "im0.png")
    write_rgb(tmp_path / "MiddEval3" / "testQ" / "Australia" / "im1.png", seed=1)
    ds = MiddleburyDataset(tmp_path / "MiddEval3")
    assert ds.names == ["testQ/Australia", "trainingQ/Adirondack", "trainingQ/Piano"]
    assert ds[0].disparity is None and ds[1].disparity is not None
    assert ds[1].name == "middlebury2014/trainingQ/Adirondack"
    # The same names whichever root reached them: the resolution folder, or the scene itself
    assert MiddleburyDataset(tmp_path / "MiddEval3" / "trainingQ").names == ["trainingQ/Adirondack", "trainingQ/Piano"]
    scene = MiddleburyDataset(tmp_path / "MiddEval3" / "trainingQ" / "Adirondack")
    assert scene.names == ["trainingQ/Adirondack"] and scene[0].name == ds[1].name


def test_eth3d_two_view_is_its_own_dataset_scored_by_bad_1(tmp_path):
    from mscv_viz.comparison import PRIMARY_METRIC
    from mscv_viz.datasets import open_dataset
    from mscv_viz.metrics import evaluate_pair, metric_family

    _scene_2014(tmp_path / "ETH3D" / "two_view_training" / "delivery_area_1l")
    ds = open_dataset("eth3d", tmp_path / "ETH3D")  # the download's root, or two_view_training itself
    assert ds.name == "eth3d" and ds.names == ["delivery_area_1l"]
    assert open_dataset("eth3d", tmp_path / "ETH3D" / "two_view_training").names == ["delivery_area_1l"]
    sample = ds[0]
    assert sample.name == "eth3d/delivery_area_1l" and sample.disparity_noc is not None
    assert metric_family("eth3d") == "eth3d" and PRIMARY_METRIC["eth3d"] == "bad_1"
    pred = np.full((6, 8), 4.7, np.float32)  # 1.2 px off the 3.5 px truth: bad-1, not bad-2
    scores = evaluate_pair("eth3d", pred, sample)
    assert scores["bad_1"] == 100.0 and scores["bad_2"] == 0.0 and scores["bad_1_nocc"] == 100.0
    with pytest.raises(DatasetLayoutError, match="ETH3D two-view root does not exist"):
        open_dataset("eth3d", tmp_path / "ETH3D" / "nothing_here")
    (tmp_path / "old").mkdir()  # a Middlebury 2003 scene is not ETH3D
    write_rgb(tmp_path / "old" / "im2.png")
    write_rgb(tmp_path / "old" / "im6.png", seed=1)
    with pytest.raises(DatasetLayoutError, match="no ETH3D two-view scene"):
        open_dataset("eth3d", tmp_path / "old")
