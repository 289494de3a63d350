"""KITTI 2015 and KITTI 2012 stereo in their own folder layouts.

Only the `XXXXXX_10` frames are stereo pairs with ground truth. Ground truth, object map and
calibration are optional per pair (a sample may ship an occ map only, or no calibration).
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mscv_viz.datasets.calibration import read_kitti2012_calib, read_kitti_cam_to_cam
from mscv_viz.datasets.sample import Calibration, StereoSample
from mscv_viz.errors import DatasetLayoutError, InputError
from mscv_viz.io.images import read_pair
from mscv_viz.io.kitti_png import read_kitti_disparity, read_obj_map

FRAME_PATTERN = re.compile(r"^\d{6}_10\.png$")


@dataclass(frozen=True)
class KittiLayout:
    """Folder names of one KITTI version, inside `training/` or `testing/`."""

    left: str
    right: str
    disp_occ: str
    disp_noc: str
    obj_map: str | None
    calib: str
    read_calib: Callable[[Path], Calibration]


LAYOUTS = {
    2015: KittiLayout(
        "image_2", "image_3", "disp_occ_0", "disp_noc_0", "obj_map", "calib_cam_to_cam", read_kitti_cam_to_cam
    ),
    2012: KittiLayout("colored_0", "colored_1", "disp_occ", "disp_noc", None, "calib", read_kitti2012_calib),
}


def listing(folder: Path, limit: int = 12) -> str:
    """A short, sorted list of what a folder holds, for layout error messages."""
    try:
        names = sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir())
    except OSError:
        return "nothing (not a readable folder)"
    if not names:
        return "nothing (empty folder)"
    return ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")


def check_shape(array: np.ndarray, shape: tuple[int, int], path: Path) -> np.ndarray:
    """`array` unchanged if it is (H, W) of the image; InputError otherwise."""
    if array.shape[:2] != tuple(shape):
        raise InputError(
            f"{path}: size {array.shape[1]}x{array.shape[0]} differs from the image's {shape[1]}x{shape[0]}"
        )
    return array


class KittiDataset:
    """KITTI stereo pairs: `len(ds)`, `ds[i]` (or `ds['000000_10']`) -> StereoSample, `ds.names`.

    `root` is the dataset folder holding `training/` / `testing/`, or that split folder itself.
    """

    def __init__(self, root: str | os.PathLike, version: int = 2015, split: str = "training"):
        if version not in LAYOUTS:
            raise InputError(f"KITTI version must be 2015 or 2012, not {version!r}")
        if split not in ("training", "testing"):
            raise InputError(f"KITTI split must be 'training' or 'testing', not {split!r}")
        self.version, self.split, self.layout = version, split, LAYOUTS[version]
        self.name = f"kitti{version}"
        self.root = self._split_folder(Path(root))
        left_dir, right_dir = self.root / self.layout.left, self.root / self.layout.right
        if not right_dir.is_dir():
            raise DatasetLayoutError(
                f"{self.root}: KITTI {version} needs {self.layout.left}/ and {self.layout.right}/; "
                f"found {listing(self.root)}"
            )
        self.names = sorted(p.name[:-4] for p in left_dir.iterdir() if FRAME_PATTERN.match(p.name))
        if not self.names:
            raise DatasetLayoutError(f"{left_dir}: no XXXXXX_10.png images; found {listing(left_dir)}")
        missing = [n for n in self.names if not (right_dir / f"{n}.png").is_file()]
        if missing:
            raise DatasetLayoutError(
                f"{right_dir}: missing right images for {len(missing)} pairs, e.g. {missing[0]}.png"
            )

    def _split_folder(self, root: Path) -> Path:
        if not root.is_dir():
            raise DatasetLayoutError(f"{root}: KITTI root does not exist or is not a folder")
        for folder in (root / self.split, root):
            if (folder / self.layout.left).is_dir():
                return folder
        raise DatasetLayoutError(
            f"{root}: not a KITTI {self.version} root: expected {self.split}/{self.layout.left}/ and "
            f"{self.split}/{self.layout.right}/ (or {self.layout.left}/ directly); found {listing(root)}"
        )

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, index: int | str) -> StereoSample:
        name = index if isinstance(index, str) else self.names[index]
        if name not in self.names:
            raise KeyError(name)
        lay, root = self.layout, self.root
        left_path, right_path = root / lay.left / f"{name}.png", root / lay.right / f"{name}.png"
        left, right = read_pair(left_path, right_path)
        shape = left.shape[:2]

        def optional(folder: str | None, reader):
            path = root / folder / f"{name}.png" if folder else None
            return check_shape(reader(path), shape, path) if path is not None and path.is_file() else None

        calib_path = root / lay.calib / f"{name[:6]}.txt"
        calib = lay.read_calib(calib_path) if calib_path.is_file() else None
        return StereoSample(
            name=f"{self.name}/{self.split}/{name}",
            left=left,
            right=right,
            disparity=optional(lay.disp_occ, read_kitti_disparity),
            disparity_noc=optional(lay.disp_noc, read_kitti_disparity),
            obj_map=optional(lay.obj_map, read_obj_map),
            calib=calib,
            left_path=left_path,
            right_path=right_path,
            meta={
                "dataset": self.name,
                "split": self.split,
                "frame": name,
                "calib_source": str(calib_path) if calib else "none shipped",
            },
        )
