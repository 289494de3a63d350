import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mscv_viz.datasets.calibration import (
    middlebury_calib_fields,
    read_calib,
    read_kitti2012_calib,
    read_kitti_cam_to_cam,
    read_middlebury_calib,
)
from mscv_viz.datasets.sample import Calibration
from mscv_viz.errors import InputError, MscvError

KITTI2012 = """P0: 707.0493 0 604.0814 0 0 707.0493 180.5066 0 0 0 1 0
P1: 707.0493 0 604.0814 -379.7842 0 707.0493 180.5066 0 0 0 1 0
P2: 707.0493 0 604.0814 45.75831 0 707.0493 180.5066 -0.3454157 0 0 1 0.004981016
P3: 707.0493 0 604.0814 -334.1081 0 707.0493 180.5066 2.33066 0 0 1 0.00201647
"""
MIDDLEBURY = """cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]
cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]
doffs=131.111
baseline=193.001
width=2964
height=1988
ndisp=280
isint=0
vmin=31
vmax=257
"""


def _file(tmp_path: Path, text: str, name: str = "calib.txt") -> Path:
    (tmp_path / name).write_text(text)
    return tmp_path / name


def test_kitti2015_cam_to_cam(kitti_sample):
    path = kitti_sample / "training" / "calib_cam_to_cam" / "000000.txt"
    calib = read_kitti_cam_to_cam(path)
    assert calib.focal_px == pytest.approx(721.5377)
    assert (calib.cx_px, calib.cy_px) == pytest.approx((609.5593, 172.854))
    assert calib.baseline_m == pytest.approx(0.5327, abs=5e-5)
    assert calib.is_metric and calib.source == str(path) and calib.doffs_px == 0
    assert read_calib(path) == calib


def test_kitti2012(tmp_path):
    calib = read_kitti2012_calib(_file(tmp_path, KITTI2012))
    assert calib.focal_px == pytest.approx(707.0493)
    assert calib.baseline_m == pytest.approx((45.75831 + 334.1081) / 707.0493)
    assert read_calib(tmp_path / "calib.txt") == calib


def test_middlebury(tmp_path):
    path = _file(tmp_path, MIDDLEBURY)
    calib = read_middlebury_calib(path)
    assert calib == Calibration(3997.684, 1176.728, 1011.728, 0.193001, 131.111, source=str(path), ndisp_px=280)
    fields = middlebury_calib_fields(path)
    assert fields["ndisp"] == 280 and fields["cam1"].shape == (3, 3)
    assert read_calib(path) == calib
    no_doffs = read_middlebury_calib(_file(tmp_path, MIDDLEBURY.replace("doffs=131.111\n", ""), "b.txt"))
    assert no_doffs.doffs_px == pytest.approx(1307.839 - 1176.728)
    # depth of a pixel with disparity d: baseline * f / (d + doffs)
    assert calib.focal_px * calib.baseline_m / (100 + calib.doffs_px) == pytest.approx(3.3385, abs=1e-4)


@pytest.mark.parametrize(
    ("reader", "text", "message"),
    [
        (read_kitti_cam_to_cam, "P_rect_02: 1 0 0 0 0 1 0 0 0 0 1 0\n", "no 'P_rect_03' entry"),
        (
            read_kitti_cam_to_cam,
            "P_rect_02: 1 2 3\nP_rect_03: 1 2 3\n",
            "'P_rect_02' must hold 12 finite numbers",
        ),
        (read_kitti2012_calib, KITTI2012.replace("45.75831", "nan"), "'P2' must hold 12 finite numbers"),
        (read_kitti2012_calib, KITTI2012.replace("-334.1081", "400"), "baseline must be positive"),
        (read_middlebury_calib, MIDDLEBURY.replace("baseline=193.001", "baseline=x"), "'baseline' must hold"),
        (read_middlebury_calib, "cam0=[1 0 0; 0 1 0]\nbaseline=1\n", "'cam0' must hold 9"),
        (read_calib, "hello: world\n", "not a KITTI or Middlebury calibration"),
    ],
)
def test_malformed(tmp_path, reader, text, message):
    path = _file(tmp_path, text)
    with pytest.raises(InputError, match=message) as info:
        reader(path)
    assert str(info.value).startswith(str(path))


def test_binary_and_missing(tmp_path):
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(InputError, match="not a text"):
        read_kitti_cam_to_cam(tmp_path / "bin.txt")
    with pytest.raises(InputError, match="file not found"):
        read_calib(tmp_path / "none.txt")


def _check(content: bytes) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "calib.txt"
        path.write_bytes(content)
        for reader in (read_kitti_cam_to_cam, read_kitti2012_calib, read_middlebury_calib, read_calib):
            try:
                calib = reader(path)
            except MscvError:
                continue
            assert np.isfinite([calib.focal_px, calib.baseline_m]).all()


@settings(max_examples=50, deadline=None, database=None)
@given(st.binary(max_size=100))
def test_fuzz_random_bytes(content):
    _check(content)


@settings(max_examples=60, deadline=None, database=None)
@given(st.sampled_from([KITTI2012, MIDDLEBURY]), st.integers(0, 400), st.text(max_size=3))
def test_fuzz_mutated_valid_files(text, position, patch):
    position = min(position, len(text))
    _check((text[:position] + patch + text[position + len(patch) :]).encode("utf-8", "surrogatepass"))


def test_default_calibration_fits_the_dataset():
    from mscv_viz.datasets.calibration import default_calibration

    kitti = default_calibration("pairs", 1242, 375)  # a KITTI-sized pair without calib file
    assert kitti.focal_px == pytest.approx(721.5377) and kitti.is_metric and "KITTI" in kitti.source
    assert default_calibration("sceneflow", 960, 540).focal_px == pytest.approx(1050.0)
    mb = default_calibration("middlebury2014", 1400, 1000)
    assert mb.focal_px == pytest.approx(1960.0) and mb.doffs_px > 0 and "approximate" in mb.source
    other = default_calibration("pairs", 640, 480)
    assert other.focal_px == 640 and not other.is_metric and other.source.startswith("default")
