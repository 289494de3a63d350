"""A turntable of a point cloud for slides: a camera swinging around the cloud, drawn by a NumPy
splat renderer (square splats, a z-buffer), written as an animated GIF and JPEG stills. NumPy, not
Open3D, on purpose: Open3D's offscreen renderer needs a Vulkan driver and, without one, aborts the
interpreter, where this runs on any headless machine.

Coordinates are the cloud's own: the left camera's RDF frame (x right, y down, z forward, metres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

BACKGROUND_RGB = (24, 26, 32)
SPLAT_DEPTH_SHARE = 0.007  # an unset splat side: this share of the median depth (KITTI's 14 m: 0.1 m)


@dataclass(frozen=True)
class TurntableOptions:
    """What the turntable looks like."""

    frames: int = 36  # one swing left, right and back
    fps: int = 12  # playback rate of the GIF
    width: int = 960  # frame width of the stills, px (height is 9/16 of it)
    fov_deg: float = 60.0  # horizontal field of view of the turntable camera
    yaw_deg: float = 15.0  # the swing's amplitude either side of the left camera's view
    splat_m: float | None = (
        None  # splat side in metres (drawn 1 to 5 px wide); None: SPLAT_DEPTH_SHARE of the median depth
    )
    gif_width: int = 400  # the GIF is smaller: a GIF of point splats grows fast with its size
    gif_colors: int = 64  # one palette for every frame (no flicker)
    stills: int = 4  # JPEG frames at full width, evenly spaced in yaw over the swing (each a different view)

    @property
    def height(self) -> int:
        return round(self.width * 9 / 16)


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, 3) R_camera_world of an RDF camera at `position` looking at `target`, world y down."""
    forward = target - position
    forward = forward / np.linalg.norm(forward)
    right = np.cross((0.0, 1.0, 0.0), forward)
    right = right / np.linalg.norm(right)
    return np.stack([right, np.cross(forward, right), forward])


def yaw_deg(k: int, options: TurntableOptions) -> float:
    """The swing's angle at frame k: 0, out to +yaw_deg, back through 0 to -yaw_deg, and home."""
    return options.yaw_deg * math.sin(2 * math.pi * k / options.frames)


def still_frames(options: TurntableOptions) -> list[int]:
    """The frames written as stills: the nearest to `stills` yaws spread evenly from -yaw_deg to
    +yaw_deg, so that no two stills show the same view (frames k and frames/2 - k of the sine
    swing are the same pose)."""
    yaws = np.array([yaw_deg(k, options) for k in range(options.frames)])
    chosen: list[int] = []
    for target in np.linspace(-options.yaw_deg, options.yaw_deg, options.stills):
        order = np.argsort(np.abs(yaws - target), kind="stable")
        k = next((int(i) for i in order if not any(abs(yaws[i] - yaws[j]) < 1e-6 for j in chosen)), None)
        if k is not None:
            chosen.append(k)
    return sorted(chosen)


def orbit(xyz: np.ndarray, options: TurntableOptions) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses (R_camera_world, position) of the swing around the cloud's median depth."""
    z_mid = float(np.median(xyz[:, 2])) if len(xyz) else 10.0
    target = np.array([0.0, 0.0, z_mid])
    start = np.array([0.0, -0.2 * z_mid, -0.25 * z_mid])  # behind and above the left camera
    poses = []
    for k in range(options.frames):
        yaw = math.radians(yaw_deg(k, options))
        c, s = math.cos(yaw), math.sin(yaw)
        rot_y = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        position = target + rot_y @ (start - target)
        poses.append((look_at(position, target), position))
    return poses


def render_splats(
    xyz: np.ndarray,
    rgb: np.ndarray,
    R_camera_world: np.ndarray,
    position: np.ndarray,
    options: TurntableOptions,
) -> np.ndarray:
    """(H, W, 3) uint8 image of the (N, 3) float cloud with (N, 3) uint8 colours, nearest splat wins."""
    W, H = options.width, options.height
    focal_px = 0.5 * W / math.tan(math.radians(options.fov_deg) / 2)
    cam = (xyz - position) @ R_camera_world.T
    front = cam[:, 2] > 0.1
    cam, colors = cam[front], rgb[front]
    z = cam[:, 2]
    u = np.round(focal_px * cam[:, 0] / z + W / 2).astype(np.int64)
    v = np.round(focal_px * cam[:, 1] / z + H / 2).astype(np.int64)
    half = np.clip(np.round(0.5 * focal_px * options.splat_m / z), 0, 2).astype(np.int64)
    us, vs, zs, idx = [], [], [], []
    for dy in range(-2, 3):
        for dx in range(-2, 3):
            sel = np.nonzero(half >= max(abs(dx), abs(dy)))[0]
            us.append(u[sel] + dx)
            vs.append(v[sel] + dy)
            zs.append(z[sel])
            idx.append(sel)
    u, v, z, idx = (np.concatenate(a) for a in (us, vs, zs, idx))
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    pixel, z, idx = v[inside] * W + u[inside], z[inside], idx[inside]
    zbuffer = np.full(H * W, np.inf)
    np.minimum.at(zbuffer, pixel, z)
    nearest = z == zbuffer[pixel]
    image = np.empty((H * W, 3), np.uint8)
    image[:] = BACKGROUND_RGB
    image[pixel[nearest]] = colors[idx[nearest]]
    return image.reshape(H, W, 3)


def render_turntable(xyz: np.ndarray, rgb: np.ndarray, options: TurntableOptions | None = None) -> list[np.ndarray]:
    """Every frame of the turntable of an (N, 3) cloud with (N, 3) uint8 colours."""
    options = options or TurntableOptions()
    xyz = np.asarray(xyz, np.float64)
    if options.splat_m is None:
        z_mid = float(np.median(xyz[:, 2])) if len(xyz) else 10.0
        options = replace(options, splat_m=SPLAT_DEPTH_SHARE * z_mid)
    return [render_splats(xyz, rgb, R, p, options) for R, p in orbit(xyz, options)]


def write_turntable(folder: Path, frames: list[np.ndarray], options: TurntableOptions | None = None) -> list[Path]:
    """turntable.gif and `options.stills` evenly spaced turntable_<k>.jpg frames under `folder`.

    A GIF, not a video: every slide tool plays one, and OpenCV's encoders here are either not played
    by browsers (mp4v) or slow (VP8/VP9, 20-90 s for 36 frames) at no smaller size.
    """
    from PIL import Image  # Pillow comes with viser (through imageio) and scikit-image

    options = options or TurntableOptions()
    folder.mkdir(parents=True, exist_ok=True)
    H, W = frames[0].shape[:2]
    size = (options.gif_width, round(H * options.gif_width / W))
    small = [Image.fromarray(cv2.resize(f, size, interpolation=cv2.INTER_AREA)) for f in frames]
    palette = small[len(small) // 4].quantize(colors=options.gif_colors, method=Image.Quantize.MEDIANCUT)
    indexed = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in small]
    gif = folder / "turntable.gif"
    duration = 10 * round(100 / options.fps)  # GIF delays are whole centiseconds
    indexed[0].save(gif, save_all=True, append_images=indexed[1:], duration=duration, loop=0)
    paths = [gif]
    for k in still_frames(replace(options, frames=len(frames))):
        path = folder / f"turntable_{k:03d}.jpg"
        cv2.imwrite(str(path), cv2.cvtColor(frames[k], cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88])
        paths.append(path)
    return paths
