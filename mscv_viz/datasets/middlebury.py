"""Middlebury stereo: the 2014 layout plus two older ones (2003, and 2006 as OpenCV ships Aloe).

- middlebury2014: `<scene>/im0.png`, `im1.png`, `disp0GT.pfm` (or `disp0.pfm`; inf = unknown),
  `disp1GT.pfm`, `mask0nocc.png` (255 = non-occluded), `calib.txt`.
- middlebury2003: `<scene>/im2.png` (left), `im6.png` (right), `disp2.png` (uint8, disparity =
  value / 4 for the quarter-size 450 x 375 images, 0 = unknown).
- middlebury2006 as OpenCV ships Aloe: `<stem>L.jpg`, `<stem>R.jpg`, `<stem>GT.png` (uint8,
  disparity = value in pixels at the images' own size, 0 = unknown).

`root` may be one scene folder, a folder of scenes, or MiddEval3's own layout (`MiddEval3/`
holding `trainingQ/<scene>/`, `testQ/<scene>/`, ...); a scene in such a folder is named
`trainingQ/<scene>` whichever of these roots it was found from. Each scene's layout is
detected. ETH3D two-view (`two_view_training/<scene>/` with the 2014 file names) reads the same
way as `ETH3DDataset`, scored by ETH3D's own headline, bad-1.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mscv_viz.datasets.calibration import middlebury_calib_fields, read_middlebury_calib
from mscv_viz.datasets.kitti import check_shape, listing
from mscv_viz.datasets.sample import StereoSample
from mscv_viz.errors import DatasetLayoutError
from mscv_viz.io.disparity import read_disparity
from mscv_viz.io.images import read_pair
from mscv_viz.io.kitti_png import read_gray_png

logger = logging.getLogger(__name__)

OPENCV_LEFT = re.compile(r"^(.+)L\.(jpg|jpeg|png)$", re.IGNORECASE)
MIDDEVAL3_SPLIT = re.compile(r"^(training|test|additional)[QHF]$")  # MiddEval3's resolution folders
MIDDLEBURY2003_SCALE = 4.0  # quarter-size images
MIDDLEBURY2003_WIDTH = 450


@dataclass(frozen=True)
class MiddleburyScene:
    """Paths of one scene; optional files may not exist."""

    name: str
    layout: str  # 'middlebury2014', 'middlebury2003' or 'middlebury2006'
    left: Path
    right: Path
    disparity: Path | None
    disparity_scale: float | None  # for uint8 PNG ground truth
    disparity_right: Path | None = None
    mask_nocc: Path | None = None
    calib: Path | None = None


def _first(folder: Path, *names: str) -> Path | None:
    return next((folder / n for n in names if (folder / n).is_file()), None)


def scene_name(folder: Path) -> str:
    """A scene's name whatever root it was found from: its folder's, under MiddEval3's resolution
    folder where it sits in one ('trainingQ/Adirondack')."""
    folder = Path(os.path.abspath(folder))
    return f"{folder.parent.name}/{folder.name}" if MIDDEVAL3_SPLIT.match(folder.parent.name) else folder.name


def detect_scene(folder: Path) -> MiddleburyScene | None:
    """The scene in `folder` if it has one of the three layouts, else None."""
    name = scene_name(folder)
    if (folder / "im0.png").is_file() and (folder / "im1.png").is_file():
        return MiddleburyScene(
            name,
            "middlebury2014",
            folder / "im0.png",
            folder / "im1.png",
            _first(folder, "disp0GT.pfm", "disp0.pfm"),
            None,
            _first(folder, "disp1GT.pfm", "disp1.pfm"),
            _first(folder, "mask0nocc.png"),
            _first(folder, "calib.txt"),
        )
    if (folder / "im2.png").is_file() and (folder / "im6.png").is_file():
        return MiddleburyScene(
            name,
            "middlebury2003",
            folder / "im2.png",
            folder / "im6.png",
            _first(folder, "disp2.png"),
            MIDDLEBURY2003_SCALE,
        )
    for left in sorted(folder.iterdir()) if folder.is_dir() else []:
        match = OPENCV_LEFT.match(left.name)
        right = folder / f"{match.group(1)}R.{match.group(2)}" if match else None
        if right is not None and right.is_file():
            return MiddleburyScene(name, "middlebury2006", left, right, _first(folder, f"{match.group(1)}GT.png"), 1.0)
    return None


class MiddleburyDataset:
    """Middlebury scenes: `len(ds)`, `ds[i]` (or `ds['cones']`) -> StereoSample, `ds.names`.

    `name` is the layout's dataset name ('middlebury2014', 'middlebury2003', 'middlebury2006'),
    or 'middlebury' when a folder mixes layouts.
    """

    dataset_label = "Middlebury"

    def __init__(self, root: str | os.PathLike):
        root = Path(root)
        if not root.is_dir():
            raise DatasetLayoutError(f"{root}: {self.dataset_label} root does not exist or is not a folder")
        self.root, self.scenes = root, self._find_scenes(root)
        if not self.scenes:
            raise DatasetLayoutError(
                f"{root}: not a {self.dataset_label} scene or folder of scenes: expected im0.png + im1.png (2014, "
                f"ETH3D; MiddEval3's trainingQ/<scene>/ too), im2.png + im6.png (2003) or <name>L.jpg + "
                f"<name>R.jpg; found {listing(root)}"
            )
        layouts = {s.layout for s in self.scenes}
        self.name = layouts.pop() if len(layouts) == 1 else "middlebury"
        self.names = [s.name for s in self.scenes]

    @staticmethod
    def _find_scenes(root: Path) -> list[MiddleburyScene]:
        scene = detect_scene(root)
        if scene is not None:
            return [scene]
        folders = sorted(p for p in root.iterdir() if p.is_dir())
        scenes = [s for s in map(detect_scene, folders) if s is not None]
        if scenes:
            return scenes
        splits = [p for p in folders if MIDDEVAL3_SPLIT.match(p.name)]  # MiddEval3/trainingQ/<scene>/
        return [
            s
            for split in splits
            for s in map(detect_scene, sorted(p for p in split.iterdir() if p.is_dir()))
            if s is not None
        ]

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int | str) -> StereoSample:
        scene = self.scenes[self.names.index(index) if isinstance(index, str) else index]
        left, right = read_pair(scene.left, scene.right)
        shape = left.shape[:2]
        if scene.layout == "middlebury2003" and shape[1] != MIDDLEBURY2003_WIDTH:
            logger.warning("%s: not quarter-size (%d px wide); disparity scale 4 assumed", scene.left, shape[1])

        def optional(path: Path | None, scale: float | None = None) -> np.ndarray | None:
            return check_shape(read_disparity(path, scale), shape, path) if path is not None else None

        disparity = optional(scene.disparity, scene.disparity_scale)
        disparity_noc = None
        if disparity is not None and scene.mask_nocc is not None:
            mask = check_shape(read_gray_png(scene.mask_nocc, depths=(8,)), shape, scene.mask_nocc)
            disparity_noc = np.where(mask == 255, disparity, np.float32(np.nan))
        meta = {"dataset": scene.layout, "layout": scene.layout}
        if scene.calib is not None:
            meta.update(
                {k: v for k, v in middlebury_calib_fields(scene.calib).items() if not isinstance(v, np.ndarray)}
            )
        return StereoSample(
            name=f"{scene.layout}/{scene.name}",
            left=left,
            right=right,
            disparity=disparity,
            disparity_noc=disparity_noc,
            disparity_right=optional(scene.disparity_right),
            calib=read_middlebury_calib(scene.calib) if scene.calib is not None else None,
            left_path=scene.left,
            right_path=scene.right,
            meta=meta,
        )


class ETH3DDataset(MiddleburyDataset):
    """ETH3D two-view: `<scene>/im0.png`, `im1.png`, `disp0GT.pfm` (inf = unknown),
    `mask0nocc.png` (255 = non-occluded), `calib.txt`, under `two_view_training/` (or a folder
    of such scenes, or one scene). Read like Middlebury 2014; named 'eth3d', so that it is scored
    by ETH3D's headline (bad-1, on all and on non-occluded pixels)."""

    dataset_label = "ETH3D two-view"

    def __init__(self, root: str | os.PathLike):
        root = Path(root)
        if (root / "two_view_training").is_dir() and detect_scene(root) is None:
            root = root / "two_view_training"
        super().__init__(root)
        self.scenes = [replace(s, layout="eth3d") for s in self.scenes if s.layout == "middlebury2014"]
        if not self.scenes:
            raise DatasetLayoutError(f"{root}: no ETH3D two-view scene (im0.png + im1.png); found {listing(root)}")
        self.name = "eth3d"
