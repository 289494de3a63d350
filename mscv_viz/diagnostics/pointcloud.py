"""Point clouds from a disparity map and a rectified camera (numpy only).

Coordinates are the left camera's RDF frame (x right, y down, z forward), in metres when the
calibration is metric (else in the calibration's arbitrary unit):

    depth_m = focal_px * baseline_m / (d + doffs_px),  x = (u - cx) z / f,  y = (v - cy) z / f

with (u, v) the pixel centre's column and row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mscv_viz.datasets.sample import Calibration


@dataclass(frozen=True)
class PointCloud:
    """N points of one disparity map. `pixel_index` (row-major v * W + u) maps every point back to
    its pixel, so any (H, W, 3) image can colour the cloud: `image.reshape(-1, 3)[pixel_index]`."""

    xyz: np.ndarray  # (N, 3) float32, camera RDF
    rgb: np.ndarray  # (N, 3) uint8
    pixel_index: np.ndarray  # (N,) int64
    image_shape: tuple[int, int]  # (H, W) of the disparity map

    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def depth(self) -> np.ndarray:
        """(N,) float32 z, the distance along the optical axis."""
        return self.xyz[:, 2]

    def colored_by(self, image: np.ndarray) -> np.ndarray:
        """(N, 3) uint8 colours of the points taken from an (H, W, 3) image of the same size."""
        if image.shape[:2] != self.image_shape:
            raise ValueError(f"colour image {image.shape[:2]} differs from the cloud's {self.image_shape}")
        return image.reshape(-1, image.shape[-1])[self.pixel_index]

    def subset(self, keep: np.ndarray) -> PointCloud:
        """The points where the (N,) boolean (or index array) `keep` selects."""
        return PointCloud(self.xyz[keep], self.rgb[keep], self.pixel_index[keep], self.image_shape)


def disparity_to_depth(disparity: np.ndarray, calib: Calibration) -> np.ndarray:
    """(H, W) depth along z; NaN where d + doffs <= 0 or d is not finite."""
    d = np.asarray(disparity, dtype=np.float64) + calib.doffs_px
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(np.isfinite(d) & (d > 0), calib.focal_px * calib.baseline_m / d, np.nan)
    return depth.astype(np.float32)


def disparity_to_points(
    disparity: np.ndarray,
    calib: Calibration,
    image: np.ndarray | None = None,
    max_depth_m: float | None = 80.0,
    min_depth_m: float = 0.0,
    step: int = 1,
) -> PointCloud:
    """Back-project a disparity map into a coloured cloud.

    disparity: (H, W) pixels of the left image (NaN = none). image: (H, W, 3) uint8 colours
    (grey if None). Points farther than `max_depth_m` (None: no limit) or nearer than
    `min_depth_m` are dropped. `step` > 1 keeps every step-th pixel in both directions.
    """
    disparity = np.asarray(disparity)
    if disparity.ndim != 2:
        raise ValueError(f"disparity must be (H, W), got {disparity.shape}")
    H, W = disparity.shape
    if image is not None and image.shape[:2] != (H, W):
        raise ValueError(f"image {image.shape[:2]} and disparity {(H, W)} differ in size")
    depth = disparity_to_depth(disparity, calib)
    keep = np.isfinite(depth) & (depth > min_depth_m)
    if max_depth_m is not None:
        keep &= depth <= max_depth_m
    if step > 1:
        grid = np.zeros((H, W), bool)
        grid[::step, ::step] = True
        keep &= grid
    v, u = np.nonzero(keep)
    z = depth[v, u].astype(np.float64)
    xyz = np.stack([(u - calib.cx_px) * z / calib.focal_px, (v - calib.cy_px) * z / calib.focal_px, z], axis=1)
    index = v.astype(np.int64) * W + u
    rgb = image.reshape(-1, 3)[index] if image is not None else np.full((len(index), 3), 160, np.uint8)
    return PointCloud(xyz.astype(np.float32), np.ascontiguousarray(rgb, dtype=np.uint8), index, (H, W))


def voxel_downsample(cloud: PointCloud, voxel_m: float) -> PointCloud:
    """Keep one point (the first in pixel order) per cube of side `voxel_m`; <= 0 keeps all.

    Near surfaces of a stereo cloud are far denser than distant ones, so a few centimetres
    shrink a KITTI cloud several times while distant structure keeps every point.
    """
    if voxel_m <= 0 or len(cloud) == 0:
        return cloud
    x, y, z = np.floor(cloud.xyz.T / voxel_m).astype(np.int64)  # one row per axis: fast reductions
    x -= x.min()
    y -= y.min()
    z -= z.min()
    nx, ny, nz = int(x.max()) + 1, int(y.max()) + 1, int(z.max()) + 1
    n = len(x)
    if nx * ny * nz * n >= 2**62:  # tiny voxels over a wide cloud: no room to pack (rare, slower)
        _, first = np.unique(np.stack([x, y, z], axis=1), axis=0, return_index=True)
        return cloud.subset(np.sort(first))
    flat = (x * ny + y) * nz + z  # the voxel's index
    # First point of each voxel: sort (voxel, point index) pairs packed in one int64 (a plain sort,
    # 4x faster than np.unique's stable argsort here), keep each run's first.
    packed = np.sort(flat * n + np.arange(n))
    voxel = packed // n
    first = np.ones(n, dtype=bool)
    np.not_equal(voxel[1:], voxel[:-1], out=first[1:])
    return cloud.subset(np.sort(packed[first] % n))


def fit_voxel(cloud: PointCloud, max_points: int, start_m: float) -> float:
    """The smallest voxel side on the ladder `start_m` x 2^(k/4), k = 0, 1, ... that leaves at
    most `max_points` of `cloud` (`voxel_downsample`); `start_m` (the scene's point spacing at its
    median depth, `SceneCloud.voxel_m`) when it already does. A budget of points, not a metric
    constant: a 2 m Middlebury scene keeps its detail at millimetres where KITTI needs 5 cm."""
    if start_m <= 0:
        raise ValueError(f"fit_voxel: start_m must be positive, got {start_m}")
    voxel = start_m
    while len(voxel_downsample(cloud, voxel)) > max_points:
        voxel *= 2**0.25
    return voxel


# --- The stakeholder scene: what is dropped, and sizes fitted to the scene ---------------------


SKY_MIN_DEPTH_M = 30.0  # with a metric camera, a sky region lies at least this far away
SKY_RELATIVE_DISPARITY = 0.35  # without one: its median disparity at most this share of the rest's
SKY_COLOUR_STEP = 24  # an RGB channel's largest difference from the sky around it that is still sky
# Far: beyond 3 x the scene's median depth, where a pixel of disparity error is a third of the
# median disparity: KITTI's streaks past ~52 m (7.3 px), yet an ETH3D scene at 3-6 m keeps its fence.
FAR_RATIO = 3.0


def sky_mask(
    image: np.ndarray,
    disparity: np.ndarray | None = None,
    max_std: float = 3.0,
    window: int = 9,
    max_row_share: float = 0.6,
    min_grey: float = 140.0,
    far_disparity_px: float | None = None,
) -> np.ndarray:
    """(H, W) bool guess at the sky: bright (grey above `min_grey`, or blue above red) textureless
    pixels (grey standard deviation below `max_std` over a `window` square) connected to the top
    row, within the top `max_row_share` of the image, grown by half a window into the sky-coloured
    pixels beside it (the window straddles a pole's or a branch's edge there: left in, they take
    the foreground's disparity and float as light-blue fringes), and by a whole window into the
    pixels of the local sky's colour (within SKY_COLOUR_STEP: a lamp arm's blended outline).
    Stereo has nothing to match in the sky, so its disparities are guesses that make streaks; a
    grey road is darker and not connected to the top.

    With `disparity`, a region counts as sky only if it is far: its median disparity at most
    `far_disparity_px` (the disparity of SKY_MIN_DEPTH_M with a metric camera, `scene_cloud`), or
    without that, at most SKY_RELATIVE_DISPARITY of the median of the pixels outside every
    candidate region. A bright flat wall at the top of an indoor or synthetic scene (Middlebury,
    FlyingThings3D) is near, and stays: on KITTI the sky's median is 0.16-0.29 of the rest's, on
    Middlebury 2014 walls 0.44-0.78 with the shipped network."""
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    mean = cv2.boxFilter(grey, -1, (window, window))
    var = cv2.boxFilter(grey * grey, -1, (window, window)) - mean * mean
    rgb = image.astype(np.int16)
    skyish = (grey > min_grey) | ((rgb[..., 2] > rgb[..., 0] + 10) & (rgb[..., 2] > 100))
    smooth = ((np.sqrt(np.maximum(var, 0.0)) < max_std) & skyish).astype(np.uint8)
    H = smooth.shape[0]
    smooth[int(np.ceil(max_row_share * H)) :] = 0
    _, labels = cv2.connectedComponents(smooth, connectivity=4)
    top = np.unique(labels[0][smooth[0] > 0])
    if disparity is not None and top.size:
        known = np.isfinite(disparity)
        limit = far_disparity_px
        if limit is None:
            rest = disparity[known & ~np.isin(labels, top)]
            limit = SKY_RELATIVE_DISPARITY * float(np.median(rest)) if rest.size else math.inf
        top = np.array(
            [t for t in top if np.median(np.nan_to_num(disparity[labels == t], nan=0.0)) <= limit],
            dtype=labels.dtype,
        )
    sky = np.isin(labels, top) & (smooth > 0)
    k = 2 * (window // 2) + 1
    sky |= (cv2.dilate(sky.astype(np.uint8), np.ones((k, k), np.uint8)) > 0) & skyish
    # Then, within a window of it, the sky-coloured pixels the texture test left: a street lamp's
    # arm or a pole's outline blended with the sky (noisy, so never "smooth") takes the arm's
    # disparity and floats as a light-blue outline in 3-D. "Sky-coloured" is within
    # SKY_COLOUR_STEP of the mean colour of the sky pixels around it, so a white facade next to
    # a blue sky stays.
    ring = 2 * window + 1
    m = sky.astype(np.float32)
    count = cv2.boxFilter(m, -1, (ring, ring), normalize=False)
    local = cv2.boxFilter(rgb.astype(np.float32) * m[..., None], -1, (ring, ring), normalize=False)
    local /= np.maximum(count, 1.0)[..., None]
    alike = np.abs(rgb.astype(np.float32) - local).max(axis=2) < SKY_COLOUR_STEP
    return sky | (alike & skyish & (count > 0))


@dataclass(frozen=True)
class SceneCloud:
    """The reprojected prediction as the 3-D scene shows it, and what was left out of it."""

    cloud: PointCloud
    dropped: dict[str, int]  # reason -> points: "no disparity", "low confidence", "sky", "far"
    max_depth_m: float  # depth limit used (fitted unless one was given)
    point_size_m: float  # a point's side that closes the gaps at the median depth
    voxel_m: float  # down-sampling cube fitted the same way (the .rrd's clouds)

    def summary(self, unit: str = "m") -> str:
        parts = ", ".join(f"{n} {reason}" for reason, n in self.dropped.items() if n)
        return f"{len(self.cloud)} points shown; dropped: {parts or 'none'} (depth limit {self.max_depth_m:.3g} {unit})"


def _nice(x: float) -> float:
    """x rounded to 1, 2 or 5 times a power of ten."""
    if not np.isfinite(x) or x <= 0:
        return 0.01
    power = 10.0 ** np.floor(np.log10(x))
    return float(min((1, 2, 5, 10), key=lambda m: abs(np.log(m * power / x))) * power)


def scene_cloud(
    disparity: np.ndarray,
    calib: Calibration,
    image: np.ndarray,
    low_confidence: np.ndarray | None = None,
    max_depth_m: float | None = None,
    drop_sky: bool = True,
    far_percentile: float = 98.0,
    far_ratio: float = FAR_RATIO,
) -> SceneCloud:
    """The prediction's cloud with the sky, low-confidence pixels (`low_confidence` (H, W) bool:
    MSCVNet's filled pixels) and far points dropped, each counted. The depth limit is
    `max_depth_m` if given, else the nearer of the `far_percentile` of the remaining depths and
    `far_ratio` times their median: far for this scene, whatever its scale (a metric constant
    tuned on KITTI cut a close-range ETH3D scene in half); point and voxel sizes come from the
    median depth's pixel footprint, depth / focal."""
    depth = disparity_to_depth(disparity, calib)
    valid = np.isfinite(depth) & (depth > 0)
    dropped = {"no disparity": int((~valid).sum())}
    keep = valid.copy()
    if low_confidence is not None:
        dropped["low confidence"] = int((keep & low_confidence).sum())
        keep &= ~low_confidence
    if drop_sky:
        far = calib.focal_px * calib.baseline_m / SKY_MIN_DEPTH_M - calib.doffs_px if calib.is_metric else None
        sky = sky_mask(image, disparity, far_disparity_px=far)
        dropped["sky"] = int((keep & sky).sum())
        keep &= ~sky
    if max_depth_m is None:
        remaining = depth[keep]
        if remaining.size:
            max_depth_m = min(float(np.percentile(remaining, far_percentile)), far_ratio * float(np.median(remaining)))
        else:
            max_depth_m = 80.0
        max_depth_m = float(np.ceil(max_depth_m * 10) / 10) if max_depth_m > 0 else 1.0  # one decimal, up
    dropped["far"] = int((keep & (depth > max_depth_m)).sum())
    cloud = disparity_to_points(np.where(keep, disparity, np.nan), calib, image, max_depth_m)
    footprint = float(np.median(cloud.depth)) / calib.focal_px if len(cloud) else 0.01
    return SceneCloud(cloud, dropped, max_depth_m, _nice(2.0 * footprint), _nice(footprint))
