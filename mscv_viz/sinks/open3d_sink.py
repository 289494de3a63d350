"""Point-cloud clean-up and PLY export with Open3D (imported lazily: it costs about a second and
pulls in dash and plotly, so nothing imports it until a cloud is cleaned or written)."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mscv_viz.diagnostics.pointcloud import PointCloud
from mscv_viz.errors import InputError, MissingDependencyError
from mscv_viz.io.atomic import atomic_path

log = logging.getLogger(__name__)


def _open3d():
    try:
        import open3d as o3d
    except ImportError as e:
        raise MissingDependencyError(
            f"open3d is needed for point-cloud clean-up and PLY export ({e}): pip install 'open3d==0.20.0' "
            "(on Debian it also needs: apt-get install libusb-1.0-0)"
        ) from None
    return o3d


@dataclass(frozen=True)
class CleanupOptions:
    """Clean-up applied before export, in this order."""

    voxel_m: float = 0.0  # voxel down-sampling cube side (0: off)
    outlier_neighbors: int = 0  # statistical outlier removal: neighbours considered (0: off)
    outlier_std: float = 2.0  # ... points farther than mean + std_ratio * std are removed


def to_open3d(xyz: np.ndarray, rgb: np.ndarray):
    o3d = _open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    pcd.colors = o3d.utility.Vector3dVector(np.asarray(rgb, np.float64) / 255.0)
    return pcd


def clean(xyz: np.ndarray, rgb: np.ndarray, options: CleanupOptions) -> tuple[np.ndarray, np.ndarray]:
    """(xyz float32, rgb uint8) after optional voxel down-sampling and statistical outlier removal."""
    if options.voxel_m <= 0 and options.outlier_neighbors <= 0:
        return xyz, rgb
    pcd = to_open3d(xyz, rgb)
    if options.voxel_m > 0:
        pcd = pcd.voxel_down_sample(options.voxel_m)
    if options.outlier_neighbors > 0 and len(pcd.points) > options.outlier_neighbors:
        pcd, _ = pcd.remove_statistical_outlier(options.outlier_neighbors, options.outlier_std)
    colors = np.round(np.asarray(pcd.colors) * 255).clip(0, 255).astype(np.uint8)
    return np.asarray(pcd.points, np.float32), colors


def write_ply(path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray) -> Path:
    """Binary PLY with colours, written to a temporary file beside `path` and renamed into place."""
    o3d = _open3d()
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise InputError(f"{path}: a point-cloud file must end in .ply")
    if not path.parent.is_dir():
        raise InputError(f"{path}: folder {path.parent} does not exist")
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), to_open3d(xyz, rgb), write_ascii=False):
            raise InputError(f"{path}: Open3D could not write the point cloud")
    return path


# The PLY frame: Y up, as MeshLab, Blender's importer, CloudCompare and three.js expect: x right,
# y up, z towards the viewer; the left camera sits at the origin looking along -z. It is the
# camera's RDF frame (x right, y down, z forward) turned 180 degrees about x.
RDF_TO_PLY = np.diag([1.0, -1.0, -1.0]).astype(np.float32)


def export_cloud(
    path: str | os.PathLike,
    cloud: PointCloud,
    options: CleanupOptions | None = None,
    rgb: np.ndarray | None = None,
) -> tuple[Path, int]:
    """Clean `cloud` (coloured by `rgb` if given, else its own colours) and write it as PLY in
    the Y-up frame of RDF_TO_PLY. Returns the path and the number of points written."""
    xyz, colors = clean(cloud.xyz, cloud.rgb if rgb is None else rgb, options or CleanupOptions())
    return write_ply(path, xyz @ RDF_TO_PLY.T, colors), len(xyz)


class PlyFiles:
    """The `Sink` of `--ply`: each pair's cleaned cloud as a Y-up PLY at `path_of(frame)`."""

    def __init__(self, path_of, options: CleanupOptions | None = None):
        self.path_of, self.options = path_of, options or CleanupOptions()
        self.written: list[Path] = []

    def log(self, index: int, frame) -> None:
        path = Path(self.path_of(frame))
        path.parent.mkdir(parents=True, exist_ok=True)
        path, n = export_cloud(path, frame.cloud, self.options)
        log.info("wrote %s (%d points)", path, n)
        self.written.append(path)

    def close(self) -> list[Path]:
        return self.written
