import cv2
import numpy as np
import pytest

from mscv_viz.diagnostics.colors import (
    ERROR_KEY_LABEL,
    KEY_BACKGROUND,
    KITTI_ERROR_BINS,
    KITTI_ERROR_COLORS,
    RAMP_ROWS,
    color_bar,
    colorize_disparity,
    diverging_key,
    error_legend,
    kitti_error_map,
    pca_rgb,
    scalar_to_rgb,
    with_color_bar,
)

N = np.nan


def turbo(level: int) -> np.ndarray:
    return cv2.applyColorMap(np.array([[level]], np.uint8), cv2.COLORMAP_TURBO)[0, 0, ::-1]


def test_colorize_disparity_range_and_nan():
    d = np.array([[0, 5, 10, N]], np.float32)
    rgb = colorize_disparity(d, vmin=0, vmax=10)
    assert rgb.dtype == np.uint8 and rgb.shape == (1, 4, 3)
    np.testing.assert_array_equal(rgb[0, 0], turbo(0))
    np.testing.assert_array_equal(rgb[0, 2], turbo(255))
    np.testing.assert_array_equal(rgb[0, 3], [0, 0, 0])
    np.testing.assert_array_equal(colorize_disparity(d), rgb)  # vmax = largest finite value
    np.testing.assert_array_equal(colorize_disparity(d * 2, vmax=20), rgb)


def test_scalar_to_rgb_gray_and_clipping():
    rgb = scalar_to_rgb(np.array([[-5, 0, 12, 24, 99, np.inf]]), 0, 24, "gray")
    np.testing.assert_array_equal(rgb[0, :, 0], [0, 0, 128, 255, 255, 0])
    with pytest.raises(ValueError, match="unknown colormap"):
        scalar_to_rgb(np.zeros((1, 1)), 0, 1, "rainbow")


def _bin_centres() -> np.ndarray:
    upper = np.append(KITTI_ERROR_BINS[1:], 32.0)
    return np.where(KITTI_ERROR_BINS > 0, np.sqrt(KITTI_ERROR_BINS * upper), 0.03)


def test_error_palette_at_bin_centres_with_3x3_squares():
    # gt = 10: n = min(|e| / 3, 2 |e|) = |e| / 3, so |e| = 3 n; pixels 4 apart so squares don't touch
    width = 4 * 10 + 3
    gt = np.full((5, width), N, np.float32)
    pred = np.zeros_like(gt)
    cols = 2 + 4 * np.arange(10)
    gt[2, cols] = 10
    pred[2, cols] = 10 + 3 * _bin_centres()
    out = kitti_error_map(pred, gt)
    for k, c in enumerate(cols):
        assert (out[1:4, c - 1 : c + 2] == KITTI_ERROR_COLORS[k]).all()
    assert (out[0] == 0).all() and (out[:, 0] == 0).all() and (out[:, 4::4] == 0).all()


def test_occluded_only_pixels_at_half_intensity_and_relative_term():
    gt = np.full((3, 3), N, np.float32)
    gt[1, 1] = 100
    pred = gt + 1.0  # n = min(1 / 3, 20 / 100) = 0.2 -> bin [0.125, 0.25)
    full = kitti_error_map(np.nan_to_num(pred), gt, gt_noc=gt)
    half = kitti_error_map(np.nan_to_num(pred), gt, gt_noc=np.full((3, 3), N))
    np.testing.assert_array_equal(full[1, 1], [116, 173, 209])
    np.testing.assert_array_equal(half[0, 0], [58, 86, 104])  # uint8 * 0.5, truncated


def test_later_pixels_overwrite_earlier_squares_and_border_is_skipped():
    gt = np.full((5, 6), N, np.float32)
    gt[2, 2] = gt[2, 3] = 10
    gt[0, 0] = 10  # border pixel: the devkit never paints from it
    pred = np.full_like(gt, 10)
    pred[2, 3] = 60  # n = 50 / 3: red
    out = kitti_error_map(pred, gt)
    np.testing.assert_array_equal(out[2, 1], KITTI_ERROR_COLORS[0])
    assert (out[1:4, 2:5] == KITTI_ERROR_COLORS[9]).all()
    np.testing.assert_array_equal(out[0, 0], [0, 0, 0])


def test_error_map_interpolates_prediction_holes():
    gt = np.full((3, 5), N, np.float32)
    gt[1, 2] = 10
    pred = np.array([[10, 10, N, 50, 50]] * 3, np.float32)  # the hole takes min(10, 50)
    assert (kitti_error_map(pred, gt)[:, 1:4] == KITTI_ERROR_COLORS[0]).all()


def test_pca_recovers_mixed_sources():
    yy, xx = np.mgrid[0:40, 0:50].astype(np.float64)
    sources = np.stack([3 * (xx / 50 - 0.5), 2 * (yy / 40 - 0.5), 0.5 * np.sign(np.sin(xx / 3) * np.sin(yy / 3))])
    sources -= sources.reshape(3, -1).mean(axis=1)[:, None, None]
    mixing = np.linalg.qr(np.random.default_rng(0).normal(size=(8, 3)))[0]  # orthonormal columns
    features = np.einsum("cs,shw->chw", mixing, sources) + 5.0
    rgb = pca_rgb(features.astype(np.float32))
    assert rgb.shape == (40, 50, 3) and rgb.dtype == np.uint8
    for i in range(3):
        r = np.corrcoef(rgb[:, :, i].ravel(), sources[i].ravel())[0, 1]
        assert abs(r) > 0.97, (i, r)
    np.testing.assert_array_equal(pca_rgb(features), rgb)


def test_pca_sign_rule_nan_and_few_channels():
    ramp = np.tile(np.linspace(0, 1, 20), (4, 1))
    features = np.stack([10 * ramp, -0.1 * ramp])  # largest loading is on channel 0, positive
    features[0, 0, 0] = np.nan
    rgb = pca_rgb(features)
    assert (rgb[0, 0] == 0).all()
    assert rgb[1, -1, 0] == 255 and rgb[1, 0, 0] == 0  # brighter where channel 0 is larger
    assert (rgb[:, :, 1:] == 0).all()  # the second component is ~0 variance, the third does not exist
    assert (pca_rgb(np.ones((3, 4, 4))) == 0).all()


def devkit_error_image(pred, gt_occ, gt_noc):
    """The devkit's errorImage loops (log colours), transcribed for comparison."""
    H, W = gt_occ.shape
    out = np.zeros((H, W, 3), np.uint8)
    for v in range(1, H - 1):
        for u in range(1, W - 1):
            if np.isfinite(gt_occ[v, u]):
                e = abs(pred[v, u] - gt_occ[v, u])
                n = min(e / 3.0, 20.0 * e / abs(gt_occ[v, u]))
                k = max(i for i in range(10) if n >= KITTI_ERROR_BINS[i])
                val = KITTI_ERROR_COLORS[k].copy()
                if not np.isfinite(gt_noc[v, u]):
                    val = (val * 0.5).astype(np.uint8)
                out[v - 1 : v + 2, u - 1 : u + 2] = val
    return out


def test_error_map_matches_devkit_loops():
    rng = np.random.default_rng(3)
    gt = rng.uniform(1, 80, (12, 17)).astype(np.float32)
    pred = np.maximum(gt + rng.normal(0, 4, gt.shape), 0).astype(np.float32)  # no holes
    gt[rng.random(gt.shape) < 0.6] = N
    noc = np.where(rng.random(gt.shape) < 0.7, gt, N).astype(np.float32)
    np.testing.assert_array_equal(kitti_error_map(pred, gt, noc), devkit_error_image(pred, gt, noc))


def test_a_key_under_an_image_keeps_its_aspect():
    image = np.zeros((375, 1242, 3), np.uint8)
    bar = color_bar(640, 0, 90)
    stacked = with_color_bar(image, bar)
    h = bar.shape[0]
    assert stacked.shape[1] == 1242 and stacked.shape[0] == 375 + round(h * 1242 / 640)  # text grows with it
    small = with_color_bar(np.zeros((100, 320, 3), np.uint8), bar)
    assert small.shape[0] == 100 + round(h / 2)


def test_color_bar_reads_a_reversed_range():
    bar = color_bar(400, 24, 0, "viridis", "cost")  # a flipped cost: dark = 24, bright = 0
    ramp = bar[(RAMP_ROWS[0] + RAMP_ROWS[1]) // 2, 10:390].astype(int).sum(axis=1)
    assert ramp[-1] > ramp[0]  # the ramp still runs dark to bright


@pytest.mark.parametrize(
    "make",
    [
        lambda w: color_bar(w, 0, 1000, "viridis", "census cost, flipped: bright = good match (a long label)"),
        lambda w: error_legend(w),
        lambda w: diverging_key(16.0, "|e_B| - |e_A| (px): blue B better, red A", w),
    ],
    ids=["color_bar", "error_legend", "diverging_key"],
)
@pytest.mark.parametrize("width", [200, 360, 440])
def test_a_keys_label_and_ticks_stay_off_its_ramp_and_inside_it(make, width):
    """The label on its own row (it overlapped the census key's gradient), the tick values inside
    the key (the last one was cut off), the ramp rows nothing but colours."""
    key = make(width)
    r0, r1 = RAMP_ROWS
    text = (key[:r0] > 200).all(axis=2)  # the label's light pixels are above the ramp
    assert text.any()
    ramp = key[r0:r1]
    assert not (ramp == KEY_BACKGROUND).all(axis=2)[:, 10 : width - 10].all(axis=0).any()  # no gap in it
    assert len({tuple(c) for c in ramp[:, 10 : width - 10].reshape(-1, 3)}) >= 8  # colours, not text
    below = (key[r1 + 4 :] > 200).all(axis=2)
    assert below.any() and not below[:, 0].any() and not below[:, -1].any()  # values inside the key


def test_the_kitti_error_key_says_what_it_measures():
    assert "min(|e| / 3 px, 20 |e| / d)" in ERROR_KEY_LABEL and "D1" in ERROR_KEY_LABEL
