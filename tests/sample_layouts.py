"""The bundled KITTI 2015 pair re-cut into every folder layout the loaders read, so a clone runs
the real-pair tests without any other data.

Cutting the left and right images at the same window keeps every disparity, so each crop is a
true stereo pair with true ground truth, written the way each dataset writes it:

    kitti2015/training        000000_10 as shipped (375 x 1242, noc + calibration);
                              000001_10 a 370 x 1224 crop, occ only, no calibration
    kitti2012/training        000000_10, 000001_10: 370 x 1226 crops (colored_0/1, disp_occ)
    sceneflow/FlyingThings3D  TRAIN/A/0000/0006, TRAIN/B/0749/0015, TEST/A/0000/0006,
                              TEST/B/0149/0015: 192 x 480 clean-pass crops, the ground truth made
                              dense by the devkit interpolation, PFM written as Scene Flow does
                              (rows bottom-up, little endian), not by mscv_viz's own writer
    middlebury2003/kitti      im2 / im6 / disp2.png (uint8 quarter pixels, 0 = unknown), 375 x 450
    middlebury2006-opencv/kitti  kittiL.jpg / kittiR.jpg / kittiGT.png (uint8 pixels), 320 x 600
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np

from mscv_viz.ops.hole_filling import kitti_interpolate

KITTI_SAMPLE = Path(__file__).resolve().parents[1] / "mscv_viz" / "samples" / "kitti2015"
TRAINING = KITTI_SAMPLE / "training"
SCENEFLOW_ROWS = slice(183, 375)
SCENEFLOW_FRAMES = {"TRAIN/A/0000/0006": 0, "TRAIN/B/0749/0015": 100, "TEST/A/0000/0006": 200, "TEST/B/0149/0015": 300}
"""Scene Flow frame -> first column of its 480 px wide crop of rows SCENEFLOW_ROWS."""


def crop(rows: slice, cols: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left and right BGR images and the raw uint16 KITTI ground truth (disparity * 256, 0 = none)
    of one window of the bundled pair."""

    def read(sub: str) -> np.ndarray:
        return cv2.imread(str(TRAINING / sub / "000000_10.png"), cv2.IMREAD_UNCHANGED)[rows, cols]

    return read("image_2"), read("image_3"), read("disp_occ_0")


def _write(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def _write_scene_flow_pfm(path: Path, disparity: np.ndarray) -> None:
    height, width = disparity.shape
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"Pf\n%d %d\n-1.0\n" % (width, height) + np.flipud(disparity).astype("<f4").tobytes())


def write_sample_layouts(root: Path) -> Path:
    """Writes the layouts of the module docstring under `root`; returns `root`."""
    kitti2015 = root / "kitti2015" / "training"
    shutil.copytree(TRAINING, kitti2015)
    for sub, image in zip(("image_2", "image_3", "disp_occ_0"), crop(slice(5, 375), slice(9, 1233))):
        _write(kitti2015 / sub / "000001_10.png", image)
    for name, x0 in (("000000_10", 0), ("000001_10", 16)):
        for sub, image in zip(("colored_0", "colored_1", "disp_occ"), crop(slice(5, 375), slice(x0, x0 + 1226))):
            _write(root / "kitti2012" / "training" / sub / f"{name}.png", image)
    flying = root / "sceneflow" / "FlyingThings3D"
    for frame, x0 in SCENEFLOW_FRAMES.items():
        left, right, gt = crop(SCENEFLOW_ROWS, slice(x0, x0 + 480))
        folder, number = frame.rsplit("/", 1)
        _write(flying / "frames_cleanpass" / folder / "left" / f"{number}.png", left)
        _write(flying / "frames_cleanpass" / folder / "right" / f"{number}.png", right)
        dense = kitti_interpolate(np.where(gt > 0, gt / 256.0, np.nan))
        _write_scene_flow_pfm(flying / "disparity" / folder / "left" / f"{number}.pfm", dense)
    left, right, gt = crop(slice(0, 375), slice(0, 450))  # disparities up to 63.7 px fit quarter pixels in uint8
    cones = root / "middlebury2003" / "kitti"
    _write(cones / "im2.png", left)
    _write(cones / "im6.png", right)
    _write(cones / "disp2.png", np.clip(np.round(gt / 64.0), 0, 255).astype(np.uint8))
    left, right, gt = crop(slice(55, 375), slice(150, 750))
    aloe = root / "middlebury2006-opencv" / "kitti"
    _write(aloe / "kittiL.jpg", left)
    _write(aloe / "kittiR.jpg", right)
    _write(aloe / "kittiGT.png", np.round(gt / 256.0).astype(np.uint8))
    return root
