"""Point clouds from a disparity map and a rectified camera (numpy only).

Coordinates are the left camera's RDF frame (x right, y down, z forward), in metres when the
calibration is metric (else in the calibration's arbitrary unit):

    depth_m = focal_px * baseline_m / (d + doffs_px),  x = (u - cx) z / f,  y = (v - cy) z / f

with (u, v) the pixel centre's column and row.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    xyz = np.stack(
        [(u - calib.cx_px) * z / calib.focal_px, (v - calib.cy_px) * z / calib.focal_px, z], axis=1
    )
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
