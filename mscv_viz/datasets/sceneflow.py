"""Scene Flow (FlyingThings3D, Driving, Monkaa) in the layout of its official downloads.

    <subset>/frames_{cleanpass,finalpass}/<rel>/{left,right}/NNNN.png
    <subset>/disparity/<rel>/{left,right}/NNNN.pfm

where <rel> is `{TRAIN,TEST}/{A,B,C}/NNNN` (FlyingThings3D),
`{15mm,35mm}_focallength/scene_{backwards,forwards}/{fast,slow}` (Driving) or `<scene>` (Monkaa).
Pairs are found by walking for `left` folders, so any of these (or a folder holding several
subsets) works as `root`. Disparities are returned as stored; the 0 <= d < 192 validity rule of
the benchmark belongs to the metric.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mscv_viz.datasets.kitti import check_shape, listing
from mscv_viz.datasets.sample import SCENEFLOW_FOCAL_PX, Calibration, StereoSample
from mscv_viz.errors import DatasetLayoutError, InputError
from mscv_viz.io.disparity import read_disparity
from mscv_viz.io.images import read_pair

PASS_FOLDERS = {"clean": "frames_cleanpass", "final": "frames_finalpass"}
DRIVING_15MM_FOCAL_PX = 450.0
SPLITS = ("TRAIN", "TEST")


@dataclass(frozen=True)
class SceneFlowPair:
    """Paths of one pair; the disparity paths may not exist (not every download has them)."""

    name: str  # '<subset>/<pass>/<rel>/<frame>', e.g. 'FlyingThings3D/clean/TRAIN/A/0000/0006'
    left: Path
    right: Path
    disparity: Path
    disparity_right: Path
    focal_px: float


def _subset_roots(root: Path) -> list[Path]:
    """`root` if it holds frames_*pass folders, else its sub-folders that do."""

    def has_frames(folder: Path) -> bool:
        return any((folder / f).is_dir() for f in PASS_FOLDERS.values())

    if has_frames(root):
        return [root]
    return sorted(p for p in root.iterdir() if p.is_dir() and has_frames(p))


class SceneFlowDataset:
    """Scene Flow pairs: `len(ds)`, `ds[i]` -> StereoSample, `ds.names`.

    `split` ('TRAIN', 'TEST' or None for both) filters FlyingThings3D; Driving and Monkaa have no
    split folder and are training data, so they are kept for None and 'TRAIN' only.
    """

    name = "sceneflow"

    def __init__(self, root: str | os.PathLike, split: str | None = None, passes: tuple[str, ...] = ("clean",)):
        root = Path(root)
        if split is not None and split.upper() not in SPLITS:
            raise InputError(f"Scene Flow split must be 'TRAIN', 'TEST' or None, not {split!r}")
        unknown = [p for p in passes if p not in PASS_FOLDERS]
        if unknown or not passes:
            raise InputError(f"Scene Flow passes must be among {tuple(PASS_FOLDERS)}, not {tuple(passes)!r}")
        if not root.is_dir():
            raise DatasetLayoutError(f"{root}: Scene Flow root does not exist or is not a folder")
        self.root, self.split, self.passes = root, split.upper() if split else None, tuple(passes)
        subsets = _subset_roots(root)
        if not subsets:
            raise DatasetLayoutError(
                f"{root}: not a Scene Flow root: expected frames_cleanpass/ or frames_finalpass/ (and "
                f"disparity/) here or in its sub-folders; found {listing(root)}"
            )
        self.pairs = [pair for subset in subsets for p in self.passes for pair in self._walk(subset, p)]
        if not self.pairs:
            raise DatasetLayoutError(
                f"{root}: no Scene Flow pairs (.../left/NNNN.png with .../right/NNNN.png) for passes "
                f"{self.passes} and split {self.split}; found {listing(root)}"
            )
        self.names = [p.name for p in self.pairs]

    def _in_split(self, top: str) -> bool:
        """Whether a pair under the first relative folder `top` belongs to the requested split."""
        if self.split is None:
            return True
        return top == self.split if top in SPLITS else self.split == "TRAIN"

    def _walk(self, subset: Path, pass_name: str) -> list[SceneFlowPair]:
        frames = subset / PASS_FOLDERS[pass_name]
        pairs = []
        for folder, dirs, _files in os.walk(frames):
            dirs.sort()
            left_dir = Path(folder)
            if left_dir.name != "left" or not (left_dir.parent / "right").is_dir():
                continue
            rel = left_dir.parent.relative_to(frames)
            top = rel.parts[0] if rel.parts else ""
            if not self._in_split(top):
                continue
            focal = DRIVING_15MM_FOCAL_PX if top == "15mm_focallength" else SCENEFLOW_FOCAL_PX
            disp_dir = subset / "disparity" / rel
            for left in sorted(left_dir.glob("*.png")):
                right = left_dir.parent / "right" / left.name
                if right.is_file():
                    pairs.append(
                        SceneFlowPair(
                            name="/".join((subset.name, pass_name, *rel.parts, left.stem)),
                            left=left,
                            right=right,
                            disparity=disp_dir / "left" / f"{left.stem}.pfm",
                            disparity_right=disp_dir / "right" / f"{left.stem}.pfm",
                            focal_px=focal,
                        )
                    )
        return pairs

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int | str) -> StereoSample:
        pair = self.pairs[self.names.index(index) if isinstance(index, str) else index]
        left, right = read_pair(pair.left, pair.right)
        height, width = left.shape[:2]

        def optional(path: Path):
            return check_shape(read_disparity(path), (height, width), path) if path.is_file() else None

        calib = Calibration(
            focal_px=pair.focal_px,
            cx_px=width / 2.0,
            cy_px=height / 2.0,
            baseline_m=1.0,
            is_metric=False,
            source=f"Scene Flow documented camera: focal {pair.focal_px:g} px (1050, Driving 15 mm: 450), "
            "principal point at the image centre, baseline 1.0 (arbitrary): depth is only up to scale",
        )
        return StereoSample(
            name=f"{self.name}/{pair.name}",
            left=left,
            right=right,
            disparity=optional(pair.disparity),
            disparity_right=optional(pair.disparity_right),
            calib=calib,
            left_path=pair.left,
            right_path=pair.right,
            meta={"dataset": self.name, "pass": pair.name.split("/")[1]},
        )
