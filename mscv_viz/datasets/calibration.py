"""Calibration files of KITTI 2015, KITTI 2012 and Middlebury 2014, read into `Calibration`.

KITTI: the rectified projection matrices of the left (P2) and right (P3) colour cameras give
fx = P2[0, 0], cx = P2[0, 2], cy = P2[1, 2] and baseline = (P2[0, 3] - P3[0, 3]) / fx (metres).
Middlebury: cam0 = [f 0 cx; 0 f cy; 0 0 1], doffs (px), baseline (mm).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from mscv_viz.datasets.sample import Calibration
from mscv_viz.errors import InputError


def _text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text calibration file") from None


def _fields(path: Path, separator: str) -> dict[str, str]:
    """'key<separator>value' lines as a dict (blank lines and lines without the separator ignored)."""
    fields = {}
    for line in _text(path).splitlines():
        key, sep, value = line.partition(separator)
        if sep and key.strip():
            fields[key.strip()] = value.strip()
    return fields


def _numbers(path: Path, fields: dict[str, str], key: str, count: int) -> np.ndarray:
    """The `count` finite numbers of field `key` (Middlebury's '[a b; c d]' brackets allowed)."""
    if key not in fields:
        raise InputError(f"{path}: no '{key}' entry")
    try:
        values = [float(v) for v in fields[key].strip("[]").replace(";", " ").split()]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise InputError(f"{path}: '{key}' must hold {count} finite numbers, found {fields[key][:60]!r}")
    return np.array(values)


def _from_projections(path: Path, p_left: np.ndarray, p_right: np.ndarray) -> Calibration:
    P2, P3 = p_left.reshape(3, 4), p_right.reshape(3, 4)
    fx = P2[0, 0]
    if not fx > 0:
        raise InputError(f"{path}: focal length must be positive, found {fx}")
    baseline_m = (P2[0, 3] - P3[0, 3]) / fx
    if not baseline_m > 0:
        raise InputError(f"{path}: baseline must be positive, found {baseline_m:.4g} m")
    return Calibration(
        focal_px=float(fx),
        cx_px=float(P2[0, 2]),
        cy_px=float(P2[1, 2]),
        baseline_m=float(baseline_m),
        source=str(path),
    )


def read_kitti_cam_to_cam(path: str | os.PathLike) -> Calibration:
    """KITTI 2015 `calib_cam_to_cam/XXXXXX.txt`, from P_rect_02 (left) and P_rect_03 (right)."""
    path = Path(path)
    fields = _fields(path, ":")
    return _from_projections(path, _numbers(path, fields, "P_rect_02", 12), _numbers(path, fields, "P_rect_03", 12))


def read_kitti2012_calib(path: str | os.PathLike) -> Calibration:
    """KITTI 2012 `calib/XXXXXX.txt` (lines P0..P3), from P2 (left colour) and P3 (right colour)."""
    path = Path(path)
    fields = _fields(path, ":")
    return _from_projections(path, _numbers(path, fields, "P2", 12), _numbers(path, fields, "P3", 12))


MIDDLEBURY_NUMBERS = (
    "doffs",
    "baseline",
    "width",
    "height",
    "ndisp",
    "isint",
    "vmin",
    "vmax",
    "dyavg",
    "dymax",
)


def middlebury_calib_fields(path: str | os.PathLike) -> dict[str, float | np.ndarray]:
    """The known entries of a Middlebury `calib.txt`: cam0 / cam1 as 3x3 arrays, the others
    (MIDDLEBURY_NUMBERS) as floats; other keys are ignored."""
    path = Path(path)
    fields = _fields(path, "=")
    out: dict[str, float | np.ndarray] = {}
    for key in fields:
        if key in ("cam0", "cam1"):
            out[key] = _numbers(path, fields, key, 9).reshape(3, 3)
        elif key in MIDDLEBURY_NUMBERS:
            out[key] = float(_numbers(path, fields, key, 1)[0])
    for key in ("cam0", "baseline"):
        if key not in out:
            raise InputError(f"{path}: no '{key}' entry")
    return out


def read_middlebury_calib(path: str | os.PathLike) -> Calibration:
    """Middlebury 2014 `calib.txt`; depth = baseline * f / (d + doffs).

    doffs defaults to cam1's cx - cam0's cx when the file has no doffs entry."""
    path = Path(path)
    fields = middlebury_calib_fields(path)
    cam0 = fields["cam0"]
    doffs = fields.get("doffs")
    if doffs is None:
        doffs = float(fields["cam1"][0, 2] - cam0[0, 2]) if "cam1" in fields else 0.0
    if not cam0[0, 0] > 0 or not fields["baseline"] > 0:
        raise InputError(f"{path}: focal length and baseline must be positive")
    return Calibration(
        focal_px=float(cam0[0, 0]),
        cx_px=float(cam0[0, 2]),
        cy_px=float(cam0[1, 2]),
        baseline_m=float(fields["baseline"]) / 1000.0,
        doffs_px=float(doffs),
        source=str(path),
        ndisp_px=fields.get("ndisp"),
    )


def ndisp_beside(image: str | os.PathLike) -> float | None:
    """Middlebury's ndisp from a calib.txt in `image`'s folder (a scene's), None where there is none
    (`sample.stated_range` says whether it bounds the pair's disparities)."""
    path = Path(image).parent / "calib.txt"
    if not path.is_file():
        return None
    try:
        ndisp = middlebury_calib_fields(path).get("ndisp")
    except InputError:  # another format, or a file without cam0 / baseline: no range stated
        return None
    return float(ndisp) if ndisp is not None else None


def read_calib(path: str | os.PathLike) -> Calibration:
    """Any of the three formats, recognised by its keys (for manifests that name a calibration file)."""
    path = Path(path)
    text = _text(path)
    if "P_rect_02" in text:
        return read_kitti_cam_to_cam(path)
    if "cam0" in text and "=" in text:
        return read_middlebury_calib(path)
    if "P2:" in text:
        return read_kitti2012_calib(path)
    raise InputError(f"{path}: not a KITTI or Middlebury calibration file (no P_rect_02, P2 or cam0 entry)")


# Typical rectified cameras of each dataset, for pairs that come without a calibration file:
# (focal / image width, baseline, doffs / image width, metric?, what it is).
_DEFAULT_CAMERAS = {
    "kitti": (
        721.5377 / 1242,
        0.54,
        0.0,
        True,
        "KITTI's rectified colour camera (f 721.5 px at 1242 wide, baseline 0.54 m)",
    ),
    "middlebury": (
        1.40,
        0.18,
        0.07,
        True,
        "a typical Middlebury 2014 camera (f = 1.4 x width, baseline 0.18 m, doffs = 0.07 x width): depth approximate",
    ),
    "sceneflow": (1050.0 / 960, 1.0, 0.0, False, "Scene Flow's camera (f 1050 px at 960 wide, baseline 1 scene unit)"),
    "generic": (1.0, 0.54, 0.0, False, "a generic camera (f = image width, baseline 0.54 m): depth is not metric"),
}


def guess_camera(dataset: str, width: int, height: int) -> str:
    """Which default camera fits: from the dataset's name, else (single pairs) from the image size."""
    name = dataset.lower()
    if name.startswith("kitti"):
        return "kitti"
    if name.startswith("middlebury"):
        return "middlebury"
    if name in ("sceneflow", "flyingthings3d", "monkaa", "driving"):
        return "sceneflow"
    if 1200 <= width <= 1250 and 360 <= height <= 380:
        return "kitti"
    if (width, height) == (960, 540):
        return "sceneflow"
    return "generic"


def default_calibration(dataset: str, width: int, height: int) -> Calibration:
    """A stated default camera for a pair without calibration, chosen by `guess_camera`; its
    `source` says which and that it is a default."""
    kind = guess_camera(dataset, width, height)
    focal, baseline, doffs, metric, what = _DEFAULT_CAMERAS[kind]
    return Calibration(
        focal_px=focal * width,
        cx_px=(width - 1) / 2.0,
        cy_px=(height - 1) / 2.0,
        baseline_m=baseline,
        doffs_px=doffs * width,
        is_metric=metric,
        source=f"default: {what}",
    )
