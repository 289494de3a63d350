import numpy as np
import pytest
import torch

from mscv_viz.baselines.sad_sgm import sgm_volume
from mscv_viz.diagnostics.volumes import (
    Volume,
    epipolar_rgb,
    epipolar_slice,
    quantize,
    quantize_volume,
    sgbm_volumes,
    upsample_nearest,
    volumes_from_stages,
    wta_disparity,
)
from mscv_viz.model.stages import Stages
from mscv_viz.ops.census import census_cost_volume


def test_wta_polarity_and_full_resolution_units():
    data = np.zeros((10, 2, 3), np.float32)
    data[3] = -1.0  # the lowest cost
    data[7] = 5.0  # the highest similarity
    cost = Volume("census", data, 2, "cost", "c")
    similarity = Volume("corr_s4", data, 4, "similarity", "s")
    assert np.all(wta_disparity(cost) == 6.0)  # index 3 at stride 2
    assert np.all(wta_disparity(similarity) == 28.0)  # index 7 at stride 4
    assert wta_disparity(cost, (3, 5)).shape == (3, 5)
    with pytest.raises(ValueError, match="polarity"):
        Volume("x", data, 2, "lower", "x")


def test_upsample_nearest_maps_x_to_x_div_stride():
    small = np.arange(6).reshape(2, 3)
    up = upsample_nearest(small, 2, (3, 5))  # odd sizes: the last row/column repeat
    np.testing.assert_array_equal(up, [[0, 0, 1, 1, 2], [0, 0, 1, 1, 2], [3, 3, 4, 4, 5]])


def test_known_shift_recovered_by_census_wta():
    rng = np.random.default_rng(1)
    shift = 5
    right = rng.random((1, 1, 24, 60)).astype(np.float32)
    left = np.roll(right, shift, axis=-1)  # left(x) = right(x - shift)
    vol = census_cost_volume(torch.from_numpy(left), torch.from_numpy(right), 12)[0].numpy()
    wta = wta_disparity(Volume("census", vol, 2, "cost", "census", (0.0, 24.0)))
    assert np.mean(wta[2:-2, 2 * shift + 2 : -2] == 2 * shift) > 0.98  # 2 x the half-resolution shift


def test_quantize_census_is_exact_and_stored_good_high():
    data = np.random.default_rng(0).integers(0, 25, (4, 3, 5)).astype(np.float32)
    q = quantize(Volume("census", data, 2, "cost", "census", (0.0, 24.0)))
    # A cost: stored flipped, so the best match (distance 0) is the brightest code 24.
    assert q.data.dtype == np.uint8 and q.value_range == (0.0, 24.0) and q.real_range == (24.0, 0.0)
    np.testing.assert_array_equal(q.data, 24 - data)
    np.testing.assert_array_equal(q.dequantize(), data)
    similarity = quantize(Volume("corr", data, 2, "similarity", "corr", (0.0, 24.0)))
    np.testing.assert_array_equal(similarity.data, data)  # already good = high
    assert similarity.real_range == (0.0, 24.0)


def test_quantize_flip_keeps_values_and_puts_low_values_high():
    data = np.linspace(-1.0, 1.0, 2 * 3 * 100, dtype=np.float32).reshape(2, 3, 100)
    plain, flipped = quantize_volume(data, -1.0, 1.0), quantize_volume(data, -1.0, 1.0, flip=True)
    np.testing.assert_array_equal(flipped.data, 255 - plain.data)
    np.testing.assert_allclose(flipped.dequantize(), plain.dequantize(), atol=1e-6)
    assert flipped.real_range == pytest.approx((1.0, -1.0))  # dark = high cost .. bright = low


def test_quantize_floats_within_half_a_step_and_clipped():
    data = np.linspace(-1.0, 1.0, 2 * 3 * 100, dtype=np.float32).reshape(2, 3, 100)
    data[0, 0, 0] = np.nan
    q = quantize_volume(data, -1.0, 1.0)
    assert q.value_range == (0.0, 255.0) and q.real_range == pytest.approx((-1.0, 1.0))
    back = q.dequantize()
    assert back[0, 0, 0] == pytest.approx(-1.0)  # NaN -> the lowest code
    assert np.nanmax(np.abs(back - data)[np.isfinite(data)]) <= q.scale / 2 + 1e-6
    clipped = quantize_volume(data * 3, -1.0, 1.0).dequantize()
    assert np.nanmin(clipped) == pytest.approx(-1.0) and np.nanmax(clipped) == pytest.approx(1.0)
    assert quantize_volume(np.zeros((1, 2, 2), np.float32) + 0.5).data.shape == (1, 2, 2)  # constant


def test_quantize_decides_over_every_slab(monkeypatch):
    # The volume is processed a few slices at a time: one non-integer in the last slab still
    # sends it to the linear mapping, and an all-NaN first slab does not decide anything.
    monkeypatch.setattr("mscv_viz.diagnostics.volumes.CHUNK_VALUES", 6)  # one (2, 3) slice per slab
    data = np.random.default_rng(1).integers(0, 25, (5, 2, 3)).astype(np.float32)
    data[0] = np.nan
    exact = quantize_volume(data)
    assert exact.scale == 1.0 and exact.data[0].max() == 0
    np.testing.assert_array_equal(exact.data[1:], data[1:])
    data[-1, -1, -1] = 3.5
    mapped = quantize_volume(data)
    assert mapped.scale != 1.0 and mapped.value_range == (0.0, 255.0)


def test_epipolar_slice_and_image_mark_the_best_path():
    data = np.ones((6, 4, 8), np.float32)
    data[2, 1, :] = 0.0  # row 1: best disparity index 2 everywhere
    v = Volume("census", data, 2, "cost", "c")
    assert epipolar_slice(v, 1).shape == (6, 8)
    gt = np.full((8, 16), np.nan, np.float32)
    gt[2, :] = 8.0  # full-res row 2 = volume row 1: index 4
    rgb = epipolar_rgb(v, 1, ground_truth=gt, value_range=(0.0, 1.0))
    assert rgb.shape == (6, 8, 3)
    assert np.all(rgb[2] == 255)  # WTA path white
    assert np.all(rgb[4] == (40, 255, 40))  # ground truth green
    with pytest.raises(ValueError, match="outside"):
        epipolar_slice(v, 4)


def test_volumes_from_stages_names_polarity_and_dtype():
    z = torch.zeros(1, 3, 4, 6)
    stages = Stages(
        left_s2=z,
        right_s2=z,
        census_cost_s2=torch.zeros(1, 8, 4, 6),
        corr_s4=torch.zeros(1, 4, 2, 3, dtype=torch.bfloat16),
    )
    vols = volumes_from_stages(stages)
    assert [(v.name, v.stride, v.polarity) for v in vols] == [
        ("census", 2, "cost"),
        ("corr_s4", 4, "similarity"),
    ]
    assert all(v.data.dtype == np.float32 for v in vols)


def test_sgm_smooths_a_wrong_column():
    cost = np.ones((8, 1, 9), np.float32)
    cost[3] = 0.0  # disparity index 3 everywhere ...
    cost[6, 0, 4], cost[3, 0, 4] = 0.0, 0.5  # ... except one ambiguous column that prefers 6
    assert wta_disparity(Volume("sad", cost, 1, "cost", "s"))[0, 4] == 6
    smooth = sgm_volume(cost, p1=0.5, p2=2.0)
    assert np.all(np.argmin(smooth, axis=0) == 3)


def test_sgbm_volumes_recover_a_shift():
    rng = np.random.default_rng(2)
    right = rng.integers(0, 256, (32, 96, 3), dtype=np.uint8)
    left = np.roll(right, 8, axis=1)
    sad, sgm = sgbm_volumes(left, right, max_disp=32)
    assert sad.data.shape == (16, 16, 48) and sad.polarity == sgm.polarity == "cost"
    assert np.all(wta_disparity(sgm)[3:-3, 12:-3] == 8)


@pytest.mark.parametrize("width", [120, 310, 620])
def test_the_epipolar_legend_wraps_inside_the_figure(width):
    """One row of legend ran off a narrow slice (the share's 1/4 volume): it wraps, and no text
    touches the figure's right edge."""
    from mscv_viz.diagnostics.volumes import epipolar_figure

    rgb = np.zeros((48, width, 3), np.uint8)
    fig = epipolar_figure(rgb, 4)
    text = (fig > 150).all(axis=2)
    assert text.any() and not text[:, -2:].any()
    assert (fig[-4:, :] > 150).all(axis=2).sum() == 0  # nothing cut at the bottom either


def test_a_grey_pairs_colour_volumes_say_they_are_flat():
    from mscv_viz.diagnostics.cost_curves import pixel_cost_curves
    from mscv_viz.diagnostics.volumes import NO_COLOUR, Volume, colourless, note_colourless

    grey = np.repeat(np.arange(12, dtype=np.uint8).reshape(3, 4, 1), 3, axis=2)
    colour = grey.copy()
    colour[0, 0, 2] = 9
    assert colourless(grey, grey) and not colourless(grey, colour)
    volumes = [Volume(n, np.zeros((2, 3, 4), np.float32), 1, "cost", n.upper()) for n in ("census", "ad_u", "ad_v")]
    assert [v.label for v in note_colourless(volumes, grey, grey)] == [
        "CENSUS",
        f"AD_U; {NO_COLOUR}",
        f"AD_V; {NO_COLOUR}",
    ]
    assert note_colourless(volumes, grey, colour) is volumes
    curves = pixel_cost_curves(note_colourless(volumes, grey, grey), 1, 1, None, None).curves
    assert [c.title for c in curves] == ["census", f"ad_u ({NO_COLOUR})", f"ad_v ({NO_COLOUR})"]
