import numpy as np
import pytest

from mscv_viz.datasets.sceneflow import SceneFlowDataset
from mscv_viz.errors import DatasetLayoutError, InputError
from mscv_viz.io.pfm import write_pfm
from tests.datasets.conftest import write_rgb


def test_flyingthings_sample(sample_data, assert_gt_aligns):
    ds = SceneFlowDataset(sample_data / "sceneflow" / "FlyingThings3D")
    assert ds.name == "sceneflow" and len(ds) == 4
    assert ds.names[2] == "FlyingThings3D/clean/TRAIN/A/0000/0006"
    sample = ds["FlyingThings3D/clean/TRAIN/A/0000/0006"]
    assert sample.disparity.shape == (192, 480) and (sample.disparity > 0).all()
    assert sample.disparity_right is None
    calib = sample.calib
    assert (calib.focal_px, calib.cx_px, calib.cy_px, calib.baseline_m) == (1050, 240, 96, 1.0)
    assert not calib.is_metric and "arbitrary" in calib.source
    assert_gt_aligns(sample)


def test_splits_and_parent_root(sample_data):
    root = sample_data / "sceneflow"
    assert len(SceneFlowDataset(root, split="TRAIN")) == 2
    assert all("/TEST/" in n for n in SceneFlowDataset(root, split="TEST").names)
    with pytest.raises(DatasetLayoutError, match="no Scene Flow pairs"):
        SceneFlowDataset(root, passes=("final",))
    with pytest.raises(InputError, match="split"):
        SceneFlowDataset(root, split="VAL")


def test_driving_and_monkaa_layouts(tmp_path):
    driving = tmp_path / "Driving"
    rel = "15mm_focallength/scene_forwards/fast"
    for view, seed in (("left", 0), ("right", 1)):
        write_rgb(driving / "frames_finalpass" / rel / view / "0001.png", seed=seed)
        (driving / "disparity" / rel / view).mkdir(parents=True)
        write_pfm(driving / "disparity" / rel / view / "0001.pfm", np.full((6, 8), 2.0 + seed, np.float32))
    monkaa = tmp_path / "Monkaa"
    for view in ("left", "right"):
        write_rgb(monkaa / "frames_cleanpass" / "eating_x2" / view / "0000.png")
    ds = SceneFlowDataset(tmp_path, passes=("clean", "final"))
    assert ds.names == [
        "Driving/final/15mm_focallength/scene_forwards/fast/0001",
        "Monkaa/clean/eating_x2/0000",
    ]
    drive = ds[0]
    assert drive.calib.focal_px == 450 and drive.calib.cx_px == 4.0
    assert drive.disparity[0, 0] == 2.0 and drive.disparity_right[0, 0] == 3.0
    assert ds[1].calib.focal_px == 1050 and ds[1].disparity is None
    assert len(SceneFlowDataset(tmp_path, split="TRAIN", passes=("clean", "final"))) == 2
    with pytest.raises(DatasetLayoutError):
        SceneFlowDataset(tmp_path, split="TEST", passes=("clean", "final"))


def test_not_a_sceneflow_root(tmp_path):
    (tmp_path / "images").mkdir()
    with pytest.raises(DatasetLayoutError, match="expected frames_cleanpass/ or frames_finalpass/.*found images/"):
        SceneFlowDataset(tmp_path)
