import pytest

from mscv_viz.datasets import DATASET_NAMES, open_dataset
from mscv_viz.datasets.sample import Calibration, StereoSample  # the contract stays importable
from mscv_viz.errors import InputError


@pytest.mark.parametrize(
    ("name", "folder", "count"),
    [
        ("kitti2015", "kitti2015", 2),
        ("kitti2012", "kitti2012/training", 2),
        ("sceneflow", "sceneflow/FlyingThings3D", 4),
        ("middlebury2014", "middlebury2003/kitti", 1),
        ("middlebury2014", "middlebury2006-opencv", 1),
    ],
)
def test_every_dataset_has_the_same_interface(sample_data, name, folder, count):
    ds = open_dataset(name, sample_data / folder)
    assert len(ds) == count and len(ds.names) == count and ds.name.startswith(name[:6])
    sample = ds[-1]
    assert isinstance(sample, StereoSample) and sample.left.dtype.name == "uint8"
    assert sample.calib is None or isinstance(sample.calib, Calibration)


def test_pairs_and_errors(sample_data, tmp_path):
    cones = sample_data / "middlebury2003" / "kitti"
    (tmp_path / "p.csv").write_text(f"left,right\n{cones / 'im2.png'},{cones / 'im6.png'}\n")
    assert open_dataset("pairs", tmp_path / "p.csv").names == ["im2"]
    assert DATASET_NAMES == ("kitti2015", "kitti2012", "sceneflow", "middlebury2014", "eth3d", "pairs")
    assert len(open_dataset("sceneflow", sample_data / "sceneflow", split="TEST")) == 2
    with pytest.raises(InputError, match="unknown dataset 'kitti'"):
        open_dataset("kitti", sample_data)
    with pytest.raises(InputError, match="no splits"):
        open_dataset("middlebury2014", cones, split="training")
