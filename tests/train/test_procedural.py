"""Procedural stereo generator: shapes, determinism, exact occlusion and left-right geometry."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from mscv_viz.train.procedural import (
    PHOTO_NAMES,
    ProceduralStereoConfig,
    ProceduralStereoDataset,
    _composite,
    _Scene,
    generate_batch,
)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small tensors: thread start-up costs more than it saves, badly so on a busy machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


SMALL = ProceduralStereoConfig(height=64, width=128, max_disparity=64)
CLEAN = replace(SMALL, photometric=False)


def _sample_columns(img: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """img (B, C, H, W) linearly interpolated along x at fractional columns q (B, 1, H, W)."""
    i0 = q.floor().clamp(0, img.shape[-1] - 2)
    w = (q - i0).clamp(0, 1)
    i0 = i0.long().expand(-1, img.shape[1], -1, -1)
    v0 = img.gather(3, i0)
    return v0 + w * (img.gather(3, i0 + 1) - v0)


def _visible(batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """Right-view column q = x - d of every left pixel, and the non-occluded mask with q in the image."""
    W = batch["disparity"].shape[-1]
    q = torch.arange(W, dtype=torch.float32) - batch["disparity"]
    return q, ~batch["occlusion"] & (q >= 0) & (q <= W - 1)


def test_shapes_dtypes_ranges():
    b = generate_batch(3, 0, SMALL)
    assert set(b) == {"left", "right", "disparity", "disparity_right", "occlusion"}
    for k in ("left", "right"):
        assert b[k].shape == (3, 3, 64, 128) and b[k].dtype == torch.float32
        assert 0 <= b[k].min() and b[k].max() <= 1
    for k in ("disparity", "disparity_right"):
        assert b[k].shape == (3, 1, 64, 128) and b[k].dtype == torch.float32
    assert b["occlusion"].shape == (3, 1, 64, 128) and b["occlusion"].dtype == torch.bool
    assert "occlusion" not in generate_batch(1, 0, replace(SMALL, occlusion=False))
    odd = generate_batch(1, 0, replace(SMALL, height=37, width=91))
    assert odd["right"].shape == (1, 3, 37, 91) and odd["disparity_right"].shape == (1, 1, 37, 91)


@pytest.mark.parametrize("wide_prob", [0.0, 1.0])
def test_disparity_dense_and_in_range(wide_prob):
    cfg = replace(SMALL, wide_prob=wide_prob)
    b = generate_batch(8, 1, cfg)
    for k in ("disparity", "disparity_right"):
        assert torch.isfinite(b[k]).all()
        assert b[k].min() >= 0 and b[k].max() < cfg.max_disparity
    assert b["disparity"].amax() > (0.55 if wide_prob else 0.3) * cfg.max_disparity  # near objects exist


def test_deterministic_by_seed_and_generator():
    a, b, c = generate_batch(2, 7, SMALL), generate_batch(2, 7, SMALL), generate_batch(2, 8, SMALL)
    for k in a:
        assert torch.equal(a[k], b[k])
    assert not torch.equal(a["left"], c["left"]) and not torch.equal(a["disparity"], c["disparity"])
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(generate_batch(1, g1, SMALL)["right"], generate_batch(1, g2, SMALL)["right"])


def test_nearer_surface_wins_in_both_views():
    """One ellipse of constant disparity before the far wall: each view shows max(wall, object)."""
    cfg = replace(CLEAN, num_objects=(1, 1), shape_weights=(1, 0, 0, 0), fronto_prob=1.0, road_prob=0.0,
                  object_radius=(0.3, 0.3))  # fmt: skip
    xs, ys = torch.arange(128.0)[None], torch.arange(64.0)[:, None]
    checked = 0
    for seed in range(6):
        bank = torch.randn(64 + 64, 128 + 64 + 64, generator=torch.Generator().manual_seed(seed))
        scene = _Scene(cfg, np.random.default_rng(seed), bank)
        if len(scene.layers) < 2:
            continue  # the object fell outside both views
        wall, obj = scene.layers
        for view, xl_wall, xl_obj in (
            ("left", xs, xs),
            ("right", (xs + wall.a + wall.c * ys) / (1 - wall.b), xs + obj.a),
        ):
            rgb, disp = _composite(scene, view)
            d_wall = wall.a + wall.b * xl_wall + wall.c * ys
            inside = obj.shape.inside(xl_obj, ys).expand(64, 128)
            front = inside & (obj.a > d_wall)
            expected = torch.where(front, torch.full_like(d_wall, obj.a), d_wall)
            torch.testing.assert_close(disp, expected, atol=1e-4, rtol=0)
            if view == "left" and front.any():  # the object's own texture shows where it wins
                painted = torch.zeros(3, 64, 128)
                w = min(obj.x1, 128) - obj.x0
                painted[:, obj.y0 : obj.y1, obj.x0 : obj.x0 + w] = obj.tile[:, :, :w]
                torch.testing.assert_close(rgb[:, front], painted[:, front], atol=1e-5, rtol=0)
            checked += int(front.sum())
    assert checked > 500


def test_occluded_pixels_lie_behind_the_object():
    cfg = replace(CLEAN, num_objects=(1, 1), shape_weights=(1, 0, 0, 0), fronto_prob=1.0, road_prob=0.0,
                  object_radius=(0.3, 0.3), wide_prob=1.0)  # fmt: skip
    b = generate_batch(6, 2, cfg)
    d, occ = b["disparity"], b["occlusion"]
    q = torch.arange(128.0) - d
    hidden = occ & (q >= 0)  # hidden by the object, not by the image border
    assert hidden.sum() > 100
    obj_d = d.amax(dim=(1, 2, 3), keepdim=True)
    assert (d[hidden.expand_as(d)] < obj_d.expand_as(d)[hidden]).all()  # only the far wall gets hidden
    assert not occ[q < 0].logical_not().any()  # leaving the right image counts as occluded


def test_warped_right_image_matches_left_on_visible_pixels():
    b = generate_batch(4, 3, CLEAN)
    q, vis = _visible(b)
    warped = _sample_columns(b["right"], q)
    err = (warped - b["left"]).abs().mean(1, keepdim=True)[vis].mean()
    err_zero = (b["right"] - b["left"]).abs().mean(1, keepdim=True)[vis].mean()
    assert vis.float().mean() > 0.4
    assert err < 0.02 and err < 0.15 * err_zero, (err, err_zero)  # ~0.013 vs ~0.15: resampling, edges


def test_left_and_right_disparities_agree_on_visible_pixels():
    b = generate_batch(4, 4, CLEAN)
    q, vis = _visible(b)
    diff = (_sample_columns(b["disparity_right"], q) - b["disparity"]).abs()
    assert diff[vis].median() < 1e-4 and (diff[vis] < 1e-3).float().mean() > 0.9
    # the misses are where the interpolation straddles an edge in the right view
    i0 = q.floor().clamp(0, 126).long()
    right = b["disparity_right"]
    smooth = vis & ((right.gather(3, i0 + 1) - right.gather(3, i0)).abs() < 0.05)
    assert (diff[smooth] < 1e-3).float().mean() > 0.99


def test_thin_structures_appear():
    cfg = replace(CLEAN, shape_weights=(0, 0, 0, 1), pole_prob=1.0, fence_prob=0.0, fronto_prob=1.0)
    d = generate_batch(4, 5, cfg)["disparity"][:, 0]
    # a pole at most 6 px wide (6.4 px across when leaning): 7 px away on both sides is background
    thin = (d[:, :, 7:-7] > torch.maximum(d[:, :, :-14], d[:, :, 14:]) + 0.5).sum()
    thick = generate_batch(4, 5, replace(cfg, shape_weights=(1, 0, 0, 0)))["disparity"][:, 0]
    thick = (thick[:, :, 7:-7] > torch.maximum(thick[:, :, :-14], thick[:, :, 14:]) + 0.5).sum()
    assert thin > 50 and thin > 2 * thick  # ellipses are narrow only at their tips


def test_dataset_items_match_generate_batch():
    ds = ProceduralStereoDataset(SMALL, length=4, base_seed=10)
    item = ds[2]
    ref = generate_batch(1, 12, SMALL)
    assert len(ds) == 4 and item["left"].shape == (3, 64, 128) and item["disparity"].shape == (1, 64, 128)
    assert torch.equal(item["left"], ref["left"][0])
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=2, num_workers=2)))
    assert torch.equal(batch["disparity"][0], ds[0]["disparity"])
    with pytest.raises(IndexError, match="outside"):
        ds[4]


def test_config_validation_and_photo_pool_has_no_stereo_benchmark():
    with pytest.raises(ValueError, match="texture_weights needs 6"):
        ProceduralStereoConfig(texture_weights=(1.0,))
    with pytest.raises(ValueError, match="shape_weights needs 4"):
        ProceduralStereoConfig(shape_weights=(1.0, 1.0))
    with pytest.raises(ValueError, match="not a"):
        ProceduralStereoConfig(num_objects=(5, 2))
    assert not any("motorcycle" in n or "stereo" in n for n in PHOTO_NAMES)
