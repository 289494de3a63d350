import numpy as np
import pytest

from mscv_viz.datasets.sample import Calibration
from mscv_viz.diagnostics.pointcloud import disparity_to_depth, disparity_to_points, voxel_downsample

N = np.nan
CALIB = Calibration(focal_px=100.0, cx_px=1.0, cy_px=0.5, baseline_m=0.5)


def test_hand_worked_back_projection():
    # depth = f * B / d = 100 * 0.5 / 10 = 5 m; x = (u - cx) z / f, y = (v - cy) z / f (camera RDF).
    d = np.array([[10.0, 10.0, 25.0], [N, 0.0, 10.0]], np.float32)
    cloud = disparity_to_points(d, CALIB, max_depth_m=None)
    assert cloud.xyz.dtype == np.float32 and cloud.rgb.dtype == np.uint8
    assert cloud.pixel_index.tolist() == [0, 1, 2, 5]  # NaN and d = 0 have no depth
    np.testing.assert_allclose(
        cloud.xyz,
        [[-0.05, -0.025, 5.0], [0.0, -0.025, 5.0], [0.02, -0.01, 2.0], [0.05, 0.025, 5.0]],
        rtol=1e-6,
    )


def test_doffs_enters_the_depth():
    # Middlebury: depth = f * B / (d + doffs).
    calib = Calibration(focal_px=100.0, cx_px=0.0, cy_px=0.0, baseline_m=0.5, doffs_px=15.0)
    np.testing.assert_allclose(disparity_to_depth(np.array([[10.0, -15.0]]), calib), [[2.0, N]])


def test_depth_clipping_and_step():
    d = np.array([[1.0, 5.0, 50.0, 100.0]], np.float32)  # depths 50, 10, 1, 0.5 m
    assert disparity_to_points(d, CALIB, max_depth_m=10.0).pixel_index.tolist() == [1, 2, 3]
    assert disparity_to_points(d, CALIB, max_depth_m=None, min_depth_m=0.9).pixel_index.tolist() == [0, 1, 2]
    stepped = disparity_to_points(np.full((4, 4), 10.0), CALIB, step=2)
    assert stepped.pixel_index.tolist() == [0, 2, 8, 10]


def test_colours_come_from_the_pixels():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (3, 4, 3), dtype=np.uint8)
    d = np.full((3, 4), 20.0, np.float32)
    d[1, 2] = N
    cloud = disparity_to_points(d, CALIB, image)
    v, u = np.divmod(cloud.pixel_index, 4)
    np.testing.assert_array_equal(cloud.rgb, image[v, u])
    other = rng.integers(0, 256, (3, 4, 3), dtype=np.uint8)
    np.testing.assert_array_equal(cloud.colored_by(other), other[v, u])
    with pytest.raises(ValueError, match="differs"):
        cloud.colored_by(other[:2])
    with pytest.raises(ValueError, match="differ in size"):
        disparity_to_points(d, CALIB, image[:, :3])


def test_voxel_downsample_keeps_the_first_point_per_voxel():
    # 1 px apart at 5 m is 5 cm: a 0.2 m voxel holds 4 x 4 pixels of this fronto-parallel plane.
    cloud = disparity_to_points(np.full((8, 8), 10.0, np.float32), Calibration(100.0, 0.0, 0.0, 0.5))
    down = voxel_downsample(cloud, 0.2)
    assert len(down) == 4
    assert down.pixel_index.tolist() == [0, 4, 32, 36]
    assert voxel_downsample(cloud, 0.0) is cloud


@pytest.mark.parametrize("voxel_m", [0.3, 1e-7])  # the packed sort, and the fallback for tiny voxels
def test_voxel_downsample_matches_a_loop_over_points(voxel_m):
    rng = np.random.default_rng(0)
    d = rng.uniform(5, 60, (40, 50)).astype(np.float32)
    cloud = disparity_to_points(d, CALIB, rng.integers(0, 255, (40, 50, 3), dtype=np.uint8))
    first: dict[tuple, int] = {}
    for i, p in enumerate(cloud.xyz):
        first.setdefault(tuple(np.floor(p / voxel_m).astype(np.int64)), i)
    down = voxel_downsample(cloud, voxel_m)
    assert down.pixel_index.tolist() == cloud.pixel_index[sorted(first.values())].tolist()
    assert 0 < len(down) <= len(cloud)


def test_scene_cloud_drops_sky_low_confidence_and_far_points_and_counts_them():
    from mscv_viz.datasets.sample import Calibration
    from mscv_viz.diagnostics.pointcloud import scene_cloud, sky_mask

    H, W = 40, 60
    image = np.zeros((H, W, 3), np.uint8)
    image[:10] = (170, 200, 240)  # a flat bright sky at the top
    rng = np.random.default_rng(0)
    image[10:] = rng.integers(0, 255, (H - 10, W, 3), dtype=np.uint8)  # texture below
    sky = sky_mask(image)
    assert sky[:10].all() and not sky[14:].any()  # to the horizon: grown over the texture window's edge
    d = np.full((H, W), 40.0, np.float32)
    d[:10] = 1.0  # the sky is far (25 m with this camera)
    d[30:, :5] = 2.0  # far: 25 m, 20 times the scene's median depth
    d[20, 20] = np.nan
    low = np.zeros((H, W), bool)
    low[15, 30:40] = True
    calib = Calibration(100.0, W / 2, H / 2, 0.5)
    scene = scene_cloud(d, calib, image, low)
    assert scene.dropped == {"no disparity": 1, "low confidence": 10, "sky": int(sky.sum()), "far": 50}
    assert len(scene.cloud) == H * W - 1 - 10 - int(sky.sum()) - 50
    assert scene.max_depth_m == pytest.approx(3.8)  # 3 x the median depth, 1.25 m, rounded up to 0.1
    assert scene.point_size_m == pytest.approx(0.02) and scene.voxel_m == pytest.approx(0.01)  # 1.25 m / 100 px
    assert len(scene_cloud(d, calib, image, None, drop_sky=False).cloud) > len(scene.cloud)


def test_a_bright_flat_region_at_the_top_is_sky_only_when_it_is_far():
    from mscv_viz.diagnostics.pointcloud import sky_mask

    H, W = 40, 60
    rng = np.random.default_rng(1)
    image = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    image[:10, :25] = (170, 200, 240)  # flat, bright, at the top, left
    image[:10, 35:] = (200, 200, 200)  # flat, bright, at the top, right
    d = np.full((H, W), 30.0, np.float32)
    d[:10, :25] = 3.0  # far: a sky
    d[:10, 35:] = 80.0  # near: a grey box (FlyingThings3D's kind)
    without = sky_mask(image)
    assert without[:5, :20].all() and without[:5, 40:].all()  # the image alone cannot tell them apart
    sky = sky_mask(image, d)
    assert sky[:5, :20].all() and not sky[:, 30:].any()
    d[:10, 35:] = 20.0  # farther than the rest, but not far: a wall at the back of a room
    assert not sky_mask(image, d)[:, 30:].any()
    assert sky_mask(image, d, far_disparity_px=25.0)[:5, 40:].all()  # a metric camera says 25 px is far


def test_the_sky_takes_the_fringe_its_texture_window_leaves_beside_a_pole():
    from mscv_viz.diagnostics.pointcloud import sky_mask

    H, W = 40, 60
    image = np.full((H, W, 3), (170, 200, 240), np.uint8)  # sky everywhere at the top
    image[:, 28:32] = (40, 30, 20)  # a dark pole through it
    image[24:] = np.random.default_rng(2).integers(0, 90, (H - 24, W, 3), dtype=np.uint8)  # dark ground
    sky = sky_mask(image)
    assert sky[:20, 27].all() and sky[:20, 32].all()  # the sky-coloured pixels touching the pole
    assert not sky[:, 28:32].any()  # the pole stays


def _layered_scene(depths_m, shares, calib, H=60, W=80, seed=0):
    """(H, W) disparity of bands of rows at the given depths (each band's share of the rows),
    with a textured image (no sky): a stand-in for a real scene's depth layers."""
    rows = np.round(np.cumsum([0.0, *shares]) / sum(shares) * H).astype(int)
    d = np.zeros((H, W), np.float32)
    for z, r0, r1 in zip(depths_m, rows[:-1], rows[1:]):
        d[r0:r1] = calib.focal_px * calib.baseline_m / z
    d += np.random.default_rng(seed).normal(0, 0.05, d.shape).astype(np.float32)
    image = np.random.default_rng(seed).integers(0, 120, (H, W, 3), dtype=np.uint8)
    return d, image


def test_the_far_cut_keeps_a_close_range_scenes_background():
    """ETH3D-like: a 6 cm baseline, a fence at 2 m, a building at 5 m, trees at 9 m (about 1.6 px):
    the far cut follows the scene's own depths and keeps more than 90 % of the valid points (the
    old 8 px rule cut everything past 0.4 m here)."""
    from mscv_viz.diagnostics.pointcloud import scene_cloud

    calib = Calibration(focal_px=540.0, cx_px=40.0, cy_px=30.0, baseline_m=0.06)
    d, image = _layered_scene((2.0, 5.0, 9.0), (0.4, 0.35, 0.25), calib)
    scene = scene_cloud(d, calib, image)
    assert scene.dropped.get("sky", 0) == 0
    assert len(scene.cloud) > 0.9 * d.size
    assert scene.dropped["far"] < 0.1 * d.size
    assert scene.cloud.depth.max() > 8.0  # the trees are in


def test_the_far_cut_still_drops_kittis_far_streaks():
    """KITTI-like: road and cars at 6-20 m, streaks of guessed disparity at 60-200 m (under 7 px):
    they go, the near scene stays."""
    from mscv_viz.diagnostics.pointcloud import scene_cloud

    calib = Calibration(focal_px=721.5, cx_px=40.0, cy_px=30.0, baseline_m=0.54)
    d, image = _layered_scene((200.0, 60.0, 20.0, 10.0, 6.0), (0.06, 0.06, 0.28, 0.3, 0.3), calib)
    scene = scene_cloud(d, calib, image)
    streaks = int(np.round(0.12 * d.shape[0])) * d.shape[1]
    assert scene.dropped["far"] == streaks
    assert scene.cloud.depth.max() < 25.0
    assert len(scene.cloud) == d.size - streaks


def test_a_lamp_arms_sky_coloured_outline_goes_with_the_sky():
    """A thin dark arm across the sky with a band of noisy sky-coloured pixels around it (never
    "smooth", so never in the texture test's sky, and wider than half a window): the band takes
    the arm's disparity and made a light-blue outline in 3-D; it goes with the sky, the arm stays,
    and a white facade beside the blue sky stays too."""
    from mscv_viz.diagnostics.pointcloud import sky_mask

    H, W = 48, 80
    sky_rgb = np.array((150, 185, 235))
    image = np.empty((H, W, 3), np.uint8)
    image[:] = sky_rgb
    rng = np.random.default_rng(4)
    band = np.zeros((H, W), bool)
    band[12:24, 10:60] = True  # 6 px either side of the arm
    image[band] = np.clip(sky_rgb + rng.integers(-15, 16, (int(band.sum()), 3)), 0, 255)
    image[17:19, 10:60] = (35, 30, 25)  # the arm
    image[:30, 66:] = np.clip(235 + rng.integers(-20, 21, (30, W - 66, 3)), 0, 255)  # a white facade
    image[30:] = rng.integers(0, 90, (H - 30, W, 3), dtype=np.uint8)  # dark ground
    sky = sky_mask(image)
    assert sky[12:17, 12:58].all() and sky[19:24, 12:58].all()  # the outline, whole
    assert not sky[17:19, 10:60].any()  # the arm
    assert sky[:30, 66:].mean() < 0.2  # the facade: only its edge, a few px, at most
