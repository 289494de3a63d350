import logging
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mscv_viz.errors import InputError, MscvError
from mscv_viz.io.images import read_image, read_pair, write_png

RGB = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255]]], np.uint8)  # red, green, blue


def test_png_is_returned_as_rgb(tmp_path):
    cv2.imwrite(str(tmp_path / "c.png"), RGB[:, :, ::-1])
    np.testing.assert_array_equal(read_image(tmp_path / "c.png"), RGB)


def test_grayscale_is_replicated_and_logged(tmp_path, caplog):
    cv2.imwrite(str(tmp_path / "g.png"), np.array([[0, 128, 255]], np.uint8))
    with caplog.at_level(logging.INFO, logger="mscv_viz.io.images"):
        out = read_image(tmp_path / "g.png")
    assert out.shape == (1, 3, 3)
    np.testing.assert_array_equal(out[0, :, 1], [0, 128, 255])
    assert "grayscale replicated" in caplog.text
    caplog.clear()
    (tmp_path / "h.png").write_bytes((tmp_path / "g.png").read_bytes())
    with caplog.at_level(logging.INFO, logger="mscv_viz.io.images"):
        read_image(tmp_path / "h.png")  # a second grey image of the same folder: said once
    assert "grayscale replicated" not in caplog.text


def test_rgba_drops_alpha(tmp_path, caplog):
    bgra = np.concatenate([RGB[:, :, ::-1], np.full((1, 3, 1), 10, np.uint8)], axis=2)
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    with caplog.at_level(logging.INFO):
        np.testing.assert_array_equal(read_image(tmp_path / "a.png"), RGB)
    assert "alpha channel dropped" in caplog.text


def test_16_bit_is_scaled(tmp_path, caplog):
    cv2.imwrite(str(tmp_path / "s.png"), np.array([[0, 257 * 100, 65535]], np.uint16))
    with caplog.at_level(logging.INFO):
        out = read_image(tmp_path / "s.png")
    np.testing.assert_array_equal(out[0, :, 0], [0, 100, 255])
    assert "16-bit scaled to 8-bit" in caplog.text


def test_jpeg_and_truncated_jpeg(sample_data, tmp_path):
    jpeg = sample_data / "middlebury2006-opencv" / "kitti" / "kittiL.jpg"
    image = read_image(jpeg)
    assert image.shape == (320, 600, 3) and image.dtype == np.uint8
    data = jpeg.read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated JPEG"):
        read_image(tmp_path / "cut.jpg")


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"", "empty file"), (b"just some text", "not an image"), (None, "truncated PNG")],
)
def test_bad_files(tmp_path, content, message):
    path = tmp_path / "bad.png"
    if content is None:
        content = cv2.imencode(".png", np.zeros((20, 20, 3), np.uint8))[1].tobytes()[:-20]
    path.write_bytes(content)
    with pytest.raises(InputError, match=message):
        read_image(path)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match=r"none\.png: file not found"):
        read_image(tmp_path / "none.png")


def test_read_pair_refuses_different_sizes(tmp_path):
    cv2.imwrite(str(tmp_path / "l.png"), np.zeros((4, 6, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "r.png"), np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(InputError) as info:
        read_pair(tmp_path / "l.png", tmp_path / "r.png")
    assert "l.png is 6x4" in str(info.value) and "r.png is 5x4" in str(info.value)


def test_write_png_round_trip_and_validation(tmp_path):
    write_png(tmp_path / "w.png", RGB)
    np.testing.assert_array_equal(read_image(tmp_path / "w.png"), RGB)
    with pytest.raises(InputError, match="uint8"):
        write_png(tmp_path / "f.png", RGB.astype(np.float32))


SMALL_PNG = cv2.imencode(".png", np.arange(36, dtype=np.uint8).reshape(3, 4, 3))[1].tobytes()
SMALL_JPEG = cv2.imencode(".jpg", np.arange(48, dtype=np.uint8).reshape(4, 4, 3))[1].tobytes()


@settings(max_examples=60, deadline=None, database=None)
@given(
    st.sampled_from([SMALL_PNG, SMALL_JPEG, b""]),
    st.integers(0, 400),
    st.binary(max_size=6),
    st.integers(0, 30),
)
def test_fuzz_read_image(valid, position, patch, cut):
    content = (valid[:position] + patch + valid[position + len(patch) :])[: max(len(valid) - cut, 1)]
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "f.img"
        path.write_bytes(content)
        try:
            image = read_image(path)
        except MscvError:
            return
        assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
