"""The splat renderer on hand-placed points, and the files of a turntable."""

from dataclasses import replace

import numpy as np
from PIL import Image

from mscv_viz.sinks.turntable import (
    BACKGROUND_RGB,
    TurntableOptions,
    look_at,
    orbit,
    render_splats,
    render_turntable,
    still_frames,
    write_turntable,
    yaw_deg,
)

SMALL = TurntableOptions(frames=6, width=64, gif_width=32, stills=2, splat_m=0.0)


def test_look_at_forward_is_the_identity():
    R = look_at(np.zeros(3), np.array([0.0, 0.0, 5.0]))
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)


def test_a_point_on_the_axis_lands_in_the_centre_and_the_nearer_point_wins():
    xyz = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 3.0], [0.0, 0.0, -1.0]])
    rgb = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
    image = render_splats(xyz, rgb, np.eye(3), np.zeros(3), SMALL)
    H, W = SMALL.height, SMALL.width
    assert image.shape == (H, W, 3)
    assert tuple(image[H // 2, W // 2]) == (0, 255, 0)  # z = 3 hides z = 5; z = -1 is behind
    coloured = np.argwhere((image != BACKGROUND_RGB).any(axis=2))
    assert coloured.tolist() == [[H // 2, W // 2]]  # splat_m = 0: one pixel each


def test_splats_grow_nearer():
    options = TurntableOptions(width=64, splat_m=0.5)
    near, far = (
        render_splats(np.array([[0.0, 0.0, z]]), np.array([[255, 255, 255]], np.uint8), np.eye(3), np.zeros(3), options)
        for z in (5.0, 50.0)
    )
    lit = [int((im != BACKGROUND_RGB).any(axis=2).sum()) for im in (near, far)]
    assert lit == [25, 1]  # 5 x 5 px at 5 m (capped), one pixel at 50 m


def test_the_swing_looks_at_the_median_depth_and_comes_back():
    xyz = np.array([[0.0, 0.0, 10.0], [1.0, 0.0, 20.0], [0.0, 1.0, 30.0]])
    poses = orbit(xyz, SMALL)
    assert len(poses) == SMALL.frames
    for R, p in poses:
        ahead = R @ (np.array([0.0, 0.0, 20.0]) - p)
        np.testing.assert_allclose(ahead[:2], 0.0, atol=1e-9)  # the target is on the optical axis
    np.testing.assert_allclose(poses[0][1][0], 0.0, atol=1e-12)  # starts behind the left camera
    assert poses[len(poses) // 4][1][0] < -1.0  # swung to the side


def test_turntable_files(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.uniform((-5, -2, 5), (5, 2, 20), size=(2000, 3))
    rgb = rng.integers(0, 255, size=(2000, 3), dtype=np.uint8)
    frames = render_turntable(xyz, rgb, SMALL)
    assert len(frames) == SMALL.frames
    paths = write_turntable(tmp_path, frames, SMALL)
    assert [p.name for p in paths] == ["turntable.gif", "turntable_002.jpg", "turntable_005.jpg"]
    with Image.open(paths[0]) as gif:
        assert gif.size == (32, 18)
        durations = []
        for k in range(gif.n_frames):  # Pillow merges repeated frames into one longer frame
            gif.seek(k)
            durations.append(gif.info["duration"])
    assert sum(durations) == SMALL.frames * 80  # 12 fps in whole centiseconds


def test_the_stills_are_four_different_views(tmp_path):
    """The sine swing passes each pose twice (frames k and frames/2 - k): the stills are picked by
    yaw, -15, -5, 5 and 15 degrees, not every ninth frame (0 and 18 were the same image)."""
    options = TurntableOptions(width=96, gif_width=32)
    chosen = still_frames(options)
    yaws = [yaw_deg(k, options) for k in chosen]
    assert len(chosen) == 4 and len({round(y, 3) for y in yaws}) == 4
    np.testing.assert_allclose(sorted(yaws), [-15.0, -5.0, 5.0, 15.0], atol=1.5)
    rng = np.random.default_rng(1)
    xyz = rng.uniform((-5, -2, 5), (5, 2, 20), size=(3000, 3))
    rgb = rng.integers(0, 255, size=(3000, 3), dtype=np.uint8)
    stills = [
        np.asarray(Image.open(p)) for p in write_turntable(tmp_path, render_turntable(xyz, rgb, options), options)[1:]
    ]
    assert len(stills) == 4
    for i in range(4):
        for j in range(i + 1, 4):
            assert np.abs(stills[i].astype(int) - stills[j].astype(int)).mean() > 1.0, (i, j)


def test_an_unset_splat_follows_the_scenes_depth():
    """splat_m None: a share of the median depth, so a 2 m scene gets centimetre splats, not 10 cm."""
    options = TurntableOptions(width=320, frames=2, stills=1)
    xyz = np.array([[0.0, 0.0, 2.0], [0.1, 0.0, 2.0], [0.0, 0.1, 2.0]])
    rgb = np.full((3, 3), 255, np.uint8)
    lit_fitted = int((render_turntable(xyz, rgb, options)[0] != BACKGROUND_RGB).any(axis=2).sum())
    lit_fixed = int((render_turntable(xyz, rgb, replace(options, splat_m=0.1))[0] != BACKGROUND_RGB).any(axis=2).sum())
    assert lit_fitted < lit_fixed
