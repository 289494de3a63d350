import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mscv_viz.errors import InputError, MscvError
from mscv_viz.io.kitti_png import (
    encode_kitti_disparity,
    read_kitti_disparity,
    read_obj_map,
    write_kitti_disparity,
)


def test_encoding_rules():
    disp = np.array([[0.0, 1.0, 2.3, np.nan, -1.0, 300.0, np.inf]])
    np.testing.assert_array_equal(encode_kitti_disparity(disp), [[1, 256, 589, 0, 0, 65535, 0]])


def test_round_trip_keeps_true_zero_valid(tmp_path):
    disp = np.array([[0.0, 12.34, np.nan], [-3.0, 100.0, 0.5]], dtype=np.float32)
    write_kitti_disparity(tmp_path / "d.png", disp)
    raw = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw[0, 0] == 1
    back = read_kitti_disparity(tmp_path / "d.png")
    assert back.dtype == np.float32
    np.testing.assert_array_equal(np.isnan(back), [[False, False, True], [True, False, False]])
    assert back[0, 0] == pytest.approx(1 / 256)
    np.testing.assert_allclose(back[[0, 1, 1], [1, 1, 2]], [12.34, 100.0, 0.5], atol=1 / 512)


def test_kitti2015_ground_truth(kitti_sample):
    root = kitti_sample / "training"
    occ = read_kitti_disparity(root / "disp_occ_0" / "000000_10.png")
    noc = read_kitti_disparity(root / "disp_noc_0" / "000000_10.png")
    assert occ.shape == (375, 1242) and occ.dtype == np.float32
    assert 0.12 <= np.isfinite(occ).mean() <= 0.23
    assert np.nanmin(occ) > 0
    assert not (np.isfinite(noc) & ~np.isfinite(occ)).any()  # noc is a subset of occ


def test_refuses_8_bit_and_colour(tmp_path):
    cv2.imwrite(str(tmp_path / "u8.png"), np.full((3, 4), 7, np.uint8))
    cv2.imwrite(str(tmp_path / "rgb16.png"), np.full((3, 4, 3), 7, np.uint16))
    with pytest.raises(InputError, match="found 8-bit grayscale"):
        read_kitti_disparity(tmp_path / "u8.png")
    with pytest.raises(InputError, match="found 16-bit RGB"):
        read_kitti_disparity(tmp_path / "rgb16.png")


def test_missing_and_not_png(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_kitti_disparity(tmp_path / "none.png")
    (tmp_path / "t.png").write_text("hello")
    with pytest.raises(InputError, match="not a PNG"):
        read_kitti_disparity(tmp_path / "t.png")


def test_obj_map(tmp_path):
    ids = np.array([[0, 1, 2], [0, 0, 3]], np.uint8)
    cv2.imwrite(str(tmp_path / "o.png"), ids)
    out = read_obj_map(tmp_path / "o.png")
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out, ids)


def _valid_png() -> bytes:
    return cv2.imencode(".png", np.arange(12, dtype=np.uint16).reshape(3, 4) * 300)[1].tobytes()


VALID = _valid_png()


def _check(content: bytes) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "d.png"
        path.write_bytes(content)
        try:
            out = read_kitti_disparity(path)
        except MscvError:
            return
        assert out.dtype == np.float32 and out.ndim == 2


@settings(max_examples=50, deadline=None, database=None)
@given(st.binary(max_size=80))
def test_fuzz_random_bytes(content):
    _check(content)


@settings(max_examples=80, deadline=None, database=None)
@given(st.integers(0, len(VALID) - 1), st.binary(min_size=1, max_size=4), st.integers(0, 40))
def test_fuzz_mutated_valid_png(position, patch, cut):
    _check((VALID[:position] + patch + VALID[position + len(patch) :])[: len(VALID) - cut])
