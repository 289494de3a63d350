"""A stereo sample, or a Middlebury scene folder, at another size: images resized, disparities
resized and multiplied by the width ratio, the camera's pixel quantities scaled with them.

`scale_sample` is how the viewer shows a pair whose disparity range exceeds the network's (at
the size where it fits); `write_scaled_scene` makes a full-size MiddEval3 scene from its
quarter-size one (the check of a range beyond 192 px, docs/range.md).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from mscv_viz.datasets.calibration import middlebury_calib_fields
from mscv_viz.datasets.sample import StereoSample
from mscv_viz.errors import InputError
from mscv_viz.io.disparity import read_disparity
from mscv_viz.io.images import read_image, write_png
from mscv_viz.io.kitti_png import read_gray_png
from mscv_viz.io.pfm import write_pfm

# calib.txt entries in pixels (they scale with the image); cam0 / cam1 scale their f, cx, cy.
_PIXEL_FIELDS = ("doffs", "width", "height", "ndisp", "vmin", "vmax")


def scaled_size(height: int, width: int, factor: float) -> tuple[int, int]:
    """(height, width) of an image resized by `factor` (rounded, at least 1 px)."""
    return max(1, round(height * factor)), max(1, round(width * factor))


def scale_disparity(disparity: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) disparity resized to `size` (h, w) by nearest neighbour (no invented values at
    edges; NaN stays NaN) and multiplied by the width ratio."""
    h, w = size
    out = cv2.resize(disparity, (w, h), interpolation=cv2.INTER_NEAREST)
    return (out * np.float32(w / disparity.shape[1])).astype(np.float32)


def scale_sample(sample: StereoSample, factor: float) -> StereoSample:
    """`sample` resized by `factor`: images area-resized (bicubic when enlarging), ground truth
    by `scale_disparity`, the object map nearest, the calibration's focal length and principal
    point scaled (baseline kept). meta gets 'scale' (the factor) and 'full_size' (H, W)."""
    if not factor > 0:
        raise InputError(f"scale factor must be positive, got {factor}")
    H, W = sample.shape
    h, w = scaled_size(H, W, factor)
    interpolation = cv2.INTER_AREA if factor < 1 else cv2.INTER_CUBIC

    def image(a):
        return cv2.resize(a, (w, h), interpolation=interpolation)

    def disparity(a):
        return None if a is None else scale_disparity(a, (h, w))

    calib = sample.calib
    if calib is not None:
        sx = w / W
        ndisp = None if calib.ndisp_px is None else calib.ndisp_px * sx
        calib = replace(calib, focal_px=calib.focal_px * sx, cx_px=calib.cx_px * sx, cy_px=calib.cy_px * h / H,
                        doffs_px=calib.doffs_px * sx, ndisp_px=ndisp)  # fmt: skip
    meta = {**sample.meta, "scale": w / W, "full_size": (H, W)}
    for key in ("ndisp", "vmin", "vmax", "width", "height"):
        if key in meta:
            meta[key] = meta[key] * (h / H if key == "height" else w / W)
    return replace(
        sample,
        left=image(sample.left),
        right=image(sample.right),
        disparity=disparity(sample.disparity),
        disparity_noc=disparity(sample.disparity_noc),
        disparity_right=disparity(sample.disparity_right),
        obj_map=None if sample.obj_map is None else cv2.resize(sample.obj_map, (w, h), interpolation=cv2.INTER_NEAREST),
        calib=calib,
        meta=meta,
    )


def _scaled_calib_text(path: Path, factor: float) -> str:
    fields = middlebury_calib_fields(path)
    lines = []
    for line in path.read_text().splitlines():
        key = line.partition("=")[0].strip()
        if key in ("cam0", "cam1"):
            cam = fields[key].copy()
            cam[:2] *= factor
            rows = "; ".join(" ".join(f"{v:g}" for v in row) for row in cam)
            line = f"{key}=[{rows}]"
        elif key in _PIXEL_FIELDS:
            value = fields[key] * factor
            line = f"{key}={round(value) if key in ('width', 'height', 'ndisp') else f'{value:g}'}"
        lines.append(line)
    return "\n".join(lines) + "\n"


def write_scaled_scene(scene: str | os.PathLike, out: str | os.PathLike, factor: float) -> Path:
    """A Middlebury 2014 scene folder (im0/im1.png, disp0GT.pfm, mask0nocc.png, calib.txt)
    written to `out` at `factor` times its size: images bicubic (area when shrinking), the truth
    nearest and times `factor` (inf stays unknown), the mask nearest, calib.txt's cam0 / cam1,
    doffs, width, height, ndisp, vmin and vmax scaled. Returns `out`."""
    scene, out = Path(scene), Path(out)
    if not (scene / "im0.png").is_file():
        raise InputError(f"{scene}: not a Middlebury 2014 scene (no im0.png)")
    out.mkdir(parents=True, exist_ok=True)
    left = read_image(scene / "im0.png")
    H, W = left.shape[:2]
    h, w = scaled_size(H, W, factor)
    interpolation = cv2.INTER_AREA if factor < 1 else cv2.INTER_CUBIC
    for name in ("im0.png", "im1.png"):
        write_png(out / name, cv2.resize(read_image(scene / name), (w, h), interpolation=interpolation))
    for name in ("disp0GT.pfm", "disp1GT.pfm"):
        if (scene / name).is_file():
            d = scale_disparity(read_disparity(scene / name), (h, w))
            write_pfm(out / name, np.where(np.isfinite(d), d, np.float32(np.inf)).astype(np.float32))
    if (scene / "mask0nocc.png").is_file():
        mask = read_gray_png(scene / "mask0nocc.png", depths=(8,))
        write_png(out / "mask0nocc.png", cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST))
    if (scene / "calib.txt").is_file():
        (out / "calib.txt").write_text(_scaled_calib_text(scene / "calib.txt", w / W))
    return out
