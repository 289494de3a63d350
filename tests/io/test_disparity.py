import cv2
import numpy as np
import pytest

from mscv_viz.errors import InputError
from mscv_viz.io.disparity import read_disparity, write_disparity
from mscv_viz.io.pfm import read_pfm

DISP = np.array([[1.5, np.nan, 0.0], [64.25, 3.0, np.nan]], np.float32)


@pytest.mark.parametrize("suffix", [".pfm", ".npy", ".png"])
def test_round_trip(tmp_path, suffix):
    path = tmp_path / f"d{suffix}"
    write_disparity(path, DISP)
    back = read_disparity(path)
    assert back.dtype == np.float32 and back.shape == DISP.shape
    np.testing.assert_array_equal(np.isnan(back), np.isnan(DISP))
    expected = np.where(DISP == 0, 1 / 256, DISP) if suffix == ".png" else DISP
    np.testing.assert_allclose(back, expected, atol=1 / 512)


def test_pfm_writes_unknown_as_inf_like_middlebury(tmp_path):
    write_disparity(tmp_path / "d.pfm", DISP)
    assert np.isinf(read_pfm(tmp_path / "d.pfm", allow_nonfinite=True)[0, 1])


def test_uint8_png_needs_a_scale(tmp_path):
    cv2.imwrite(str(tmp_path / "m.png"), np.array([[0, 4, 10]], np.uint8))
    with pytest.raises(InputError, match="needs a scale"):
        read_disparity(tmp_path / "m.png")
    np.testing.assert_array_equal(read_disparity(tmp_path / "m.png", scale=4), [[np.nan, 1.0, 2.5]])


def test_middlebury2003_quarter_pixels(sample_data):
    path = sample_data / "middlebury2003" / "kitti" / "disp2.png"
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    disp = read_disparity(path, scale=4)
    np.testing.assert_array_equal(np.isnan(disp), raw == 0)
    assert np.nanmax(disp) == raw.max() / 4


def test_unknown_suffix(tmp_path):
    with pytest.raises(InputError, match=r"unknown disparity suffix '\.tif'"):
        read_disparity(tmp_path / "d.tif")
    with pytest.raises(InputError, match="unknown disparity suffix"):
        write_disparity(tmp_path / "d.exr", DISP)


def test_bad_npy(tmp_path):
    np.save(tmp_path / "three.npy", np.zeros((2, 3, 4)))
    with pytest.raises(InputError, match="must be"):
        read_disparity(tmp_path / "three.npy")
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    with pytest.raises(InputError, match="not a readable"):
        read_disparity(tmp_path / "junk.npy")


def test_three_channel_pfm_is_refused(tmp_path):
    from mscv_viz.io.pfm import write_pfm

    write_pfm(tmp_path / "c.pfm", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(InputError, match="3-channel"):
        read_disparity(tmp_path / "c.pfm")


def test_8bit_rgb_png_with_equal_channels_reads_as_grey(tmp_path):
    """Some Middlebury 2006 downloads store their uint8 truth as RGB with three equal channels."""
    grey = np.array([[0, 40, 200]], np.uint8)
    rgb = np.repeat(grey[..., None], 3, axis=2)
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    cv2.imwrite(str(tmp_path / "grey.png"), grey)
    np.testing.assert_array_equal(read_disparity(tmp_path / "rgb.png", scale=1), [[np.nan, 40.0, 200.0]])
    np.testing.assert_array_equal(
        read_disparity(tmp_path / "rgb.png", scale=4), read_disparity(tmp_path / "grey.png", scale=4)
    )
    with pytest.raises(InputError, match="needs a scale"):
        read_disparity(tmp_path / "rgb.png")
    rgb[0, 1, 2] = 41  # one channel off: a colour-mapped picture, not disparity
    cv2.imwrite(str(tmp_path / "colour.png"), rgb)
    with pytest.raises(InputError, match=r"colour\.png: .*three equal channels.*differ on 1 of 3 pixels"):
        read_disparity(tmp_path / "colour.png", scale=1)
    cv2.imwrite(str(tmp_path / "rgb16.png"), np.repeat(grey[..., None], 3, axis=2).astype(np.uint16))
    with pytest.raises(InputError, match="found 16-bit RGB"):
        read_disparity(tmp_path / "rgb16.png")
