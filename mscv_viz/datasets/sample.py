"""The records every dataset reader returns: a stereo pair, its ground truth and its camera."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# File stems that only say which view a file is (Middlebury's im0 / im2 / view1, left, L).
GENERIC_STEM = re.compile(r"(im|img|image|view|left|l|cam)[_-]?\d*", re.IGNORECASE)
# Scene Flow's documented focal length; used when a reader has no calibration of its own.
SCENEFLOW_FOCAL_PX = 1050.0


@dataclass(frozen=True)
class Calibration:
    """Rectified stereo camera of the left view.

    Depth of a left-image pixel with disparity d (pixels): depth_m = focal_px * baseline_m / (d + doffs_px).
    `is_metric` is False for a documented default camera (depth is then only up to scale).
    """

    focal_px: float  # fx = fy of the rectified left camera, pixels
    cx_px: float  # principal point x, pixels
    cy_px: float  # principal point y, pixels
    baseline_m: float  # distance between the two camera centres, metres
    doffs_px: float = 0.0  # Middlebury's x-difference of principal points; 0 elsewhere
    is_metric: bool = True
    source: str = ""  # where it came from (file path, or 'default ...')
    ndisp_px: float | None = None  # the pair's disparity range, px (Middlebury's ndisp); None: not stated

    @property
    def K(self) -> np.ndarray:  # noqa: N802 (the usual name)
        """3x3 intrinsic matrix of the left camera."""
        return np.array([[self.focal_px, 0.0, self.cx_px], [0.0, self.focal_px, self.cy_px], [0.0, 0.0, 1.0]])

    @staticmethod
    def default(width: int, height: int, focal_px: float | None = None) -> Calibration:
        """A stated default camera: focal = image width (about 53 degrees), baseline 0.54 m (KITTI's)."""
        return Calibration(
            focal_px=float(focal_px if focal_px is not None else width),
            cx_px=(width - 1) / 2.0,
            cy_px=(height - 1) / 2.0,
            baseline_m=0.54,
            is_metric=False,
            source="default (focal = image width, baseline 0.54 m): depth is not metric",
        )


@dataclass
class StereoSample:
    """One rectified stereo pair with whatever ground truth its dataset has.

    Images are (H, W, 3) uint8 RGB. Disparities are (H, W) float32 pixels of the left image,
    positive, NaN where there is no ground truth (never a magic 0).
    """

    name: str  # e.g. 'kitti2015/training/000000_10'
    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray | None = None  # all pixels with ground truth (KITTI 'occ')
    disparity_noc: np.ndarray | None = None  # non-occluded subset (KITTI 'noc', Middlebury mask0nocc)
    disparity_right: np.ndarray | None = None  # right-view disparity where the dataset has it
    obj_map: np.ndarray | None = None  # KITTI 2015 (H, W) uint8, > 0 = foreground object
    calib: Calibration | None = None
    left_path: Path | None = None
    right_path: Path | None = None
    meta: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.left.shape[:2]


def pair_name(left: str | Path) -> str:
    """A pair's name from its left image's path: the file's stem ('000000_10'), or its folder's
    name where the stem only says which view it is ('teddy/im2.png' -> 'teddy')."""
    left = Path(left)
    folder = left.resolve().parent.name
    if GENERIC_STEM.fullmatch(left.stem) and folder and not GENERIC_STEM.fullmatch(folder):
        return folder
    return left.stem


def stated_range(ndisp: float | None, width: int) -> float | None:
    """`ndisp` as a disparity range, px, for an image `width` px wide: None where none is stated
    or it is no bound (ETH3D's calib.txt gives the image's width: no disparity reaches it)."""
    return float(ndisp) if ndisp is not None and 0 < ndisp < width else None


def sample_range(sample: StereoSample) -> float | None:
    """The pair's disparity range in px as its dataset states it (calib.txt's ndisp), else None."""
    ndisp = sample.calib.ndisp_px if sample.calib is not None else None
    return stated_range(ndisp if ndisp is not None else sample.meta.get("ndisp"), sample.shape[1])
