import numpy as np
import pytest

from mscv_viz.datasets.kitti import KittiDataset
from mscv_viz.errors import DatasetLayoutError, InputError
from tests.datasets.conftest import write_gray, write_rgb


def test_kitti2015_sample(sample_data, assert_gt_aligns):
    ds = KittiDataset(sample_data / "kitti2015")
    assert ds.name == "kitti2015" and len(ds) == 2 and ds.names == ["000000_10", "000001_10"]
    first = ds[0]
    assert first.name == "kitti2015/training/000000_10" and first.left.shape == (375, 1242, 3)
    assert 0.12 <= np.isfinite(first.disparity).mean() <= 0.23
    assert first.disparity_noc is not None and first.obj_map is None
    assert first.calib.focal_px == pytest.approx(721.5377)
    assert first.calib.baseline_m == pytest.approx(0.5327, abs=5e-5)
    # median ground-truth depth about 10.8 m
    depth = first.calib.focal_px * first.calib.baseline_m / first.disparity
    assert 9.5 < np.nanmedian(depth) < 12
    assert_gt_aligns(first)
    second = ds["000001_10"]  # another size, occ only, no calibration
    assert second.left.shape == (370, 1224, 3) and second.disparity_noc is None and second.calib is None
    assert_gt_aligns(second)


def test_split_folder_as_root(sample_data):
    assert KittiDataset(sample_data / "kitti2015" / "training").names == ["000000_10", "000001_10"]


def test_kitti2012_sample(sample_data, assert_gt_aligns):
    ds = KittiDataset(sample_data / "kitti2012", version=2012)
    assert ds.name == "kitti2012" and len(ds) == 2
    sample = ds[1]
    assert sample.left.shape == (370, 1226, 3) and sample.calib is None and sample.disparity_noc is None
    assert_gt_aligns(sample)


def test_wrong_layout_says_what_was_expected_and_found(kitti_sample, tmp_path):
    with pytest.raises(DatasetLayoutError) as info:
        KittiDataset(kitti_sample, version=2012)
    message = str(info.value)
    assert "training/colored_0/" in message and "found LICENSE-KITTI.txt, README.md, training/" in message
    with pytest.raises(DatasetLayoutError, match="does not exist"):
        KittiDataset(tmp_path / "missing")
    (tmp_path / "training" / "image_2").mkdir(parents=True)
    with pytest.raises(DatasetLayoutError, match="needs image_2/ and image_3/; found image_2/"):
        KittiDataset(tmp_path)


def test_synthetic_layout_with_obj_map_and_other_frames(tmp_path):
    root = tmp_path / "training"
    for name in ("000000_10", "000000_11", "000003_10"):
        write_rgb(root / "image_2" / f"{name}.png")
        write_rgb(root / "image_3" / f"{name}.png", seed=1)
    disp = np.zeros((6, 8), np.uint16)
    disp[2, 3] = 256 * 5
    write_gray(root / "disp_occ_0" / "000003_10.png", disp)
    write_gray(root / "obj_map" / "000003_10.png", np.eye(6, 8, dtype=np.uint8))
    ds = KittiDataset(tmp_path)
    assert ds.names == ["000000_10", "000003_10"]  # _11 frames are not pairs
    sample = ds[1]
    assert sample.disparity[2, 3] == 5 and np.isnan(sample.disparity).sum() == 47
    assert sample.obj_map.dtype == np.uint8 and sample.obj_map[1, 1] == 1
    assert ds[0].disparity is None and ds[0].obj_map is None
    write_gray(root / "disp_occ_0" / "000000_10.png", np.ones((5, 8), np.uint16))
    with pytest.raises(InputError, match="size 8x5 differs from the image's 8x6"):
        ds[0]
    (root / "image_3" / "000003_10.png").unlink()
    with pytest.raises(DatasetLayoutError, match="missing right images for 1 pairs, e.g. 000003_10.png"):
        KittiDataset(tmp_path)
