"""ops.detail: an enlarged picture is told from one with detail of its own."""

import cv2
import numpy as np
import pytest

from mscv_viz.ops.detail import enlargement, kept_share


def _sharp(shape=(240, 320), seed=0):
    """Texture with detail at every scale (1/f noise) through a camera's blur, as RGB uint8."""
    rng = np.random.default_rng(seed)
    spectrum = np.fft.fft2(rng.standard_normal(shape))
    fy, fx = np.meshgrid(np.fft.fftfreq(shape[0]), np.fft.fftfreq(shape[1]), indexing="ij")
    f = np.hypot(fx, fy)
    f[0, 0] = 1
    image = cv2.GaussianBlur(np.real(np.fft.ifft2(spectrum / f)), (0, 0), 0.8)
    image = (image - image.min()) / (image.max() - image.min())
    return np.repeat((image * 255).astype(np.uint8)[..., None], 3, axis=2)


def test_a_sharp_picture_is_not_enlarged():
    assert enlargement(_sharp()) == 1.0


@pytest.mark.parametrize(("enlarged", "expected"), [(2, (1.5, 2.5)), (4, (3.0, 4.0))])
def test_an_enlarged_picture_shows_about_its_enlargement(enlarged, expected):
    small = _sharp((160, 200), seed=1)
    big = cv2.resize(small, None, fx=enlarged, fy=enlarged, interpolation=cv2.INTER_CUBIC)
    assert expected[0] <= enlargement(big) <= expected[1]


def test_kept_share_of_a_flat_picture_is_all_of_it():
    assert kept_share(np.full((64, 64), 0.5, np.float32), 2.0) == 1.0
    assert enlargement(np.zeros((4, 4, 3), np.uint8)) == 1.0  # too small to tell: as sharp


def test_a_range_that_must_shrink_runs_an_enlarged_picture_at_its_own_size():
    from mscv_viz.inference import detail_note, range_scale

    sharp = _sharp((240, 320), seed=2)
    big = cv2.resize(_sharp((120, 160), seed=2), None, fx=4, fy=4, interpolation=cv2.INTER_CUBIC)
    assert range_scale(380, 190, sharp) == 0.5  # a picture as taken: the range alone decides
    assert range_scale(380, 190, big) == 0.25 and range_scale(150, 190, big) == 1.0  # a range that fits: as before
    assert detail_note(0.5, 380, 190) == ""
    assert "range fits at 0.5, but the picture looks enlarged about 4x" in detail_note(0.25, 380, 190)
