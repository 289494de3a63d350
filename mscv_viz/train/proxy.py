"""Proxy labels for real pairs without ground truth: classical disparities kept where they are sure.

Confidence-filtered classical matches are how stereo networks are adapted without ground truth
(Tonioni et al., ICCV 2017): a label is kept only where a matcher passes its own checks, so a
network learns from the surest pixels and fills the rest itself.

- "census-sgm" (the teacher of new runs): census 9 x 7 + 8-path SGM where it is left-right
  consistent (1 px) **and** agrees within 1 px with a second, differently built matcher, OpenCV
  SGBM 3-way (block SAD on colour, 5 paths). Disagreement marks the ambiguous pixels.
- "sgbm" (runs made before the census teacher): OpenCV SGBM with its filters where left-right
  consistent (`baselines.sgbm.sgbm_confident_disparity`).
- "net:WEIGHTS" (distillation, e.g. "net:mscvnet" or "net:path/to/last.pt"): a trained MSCVNet's
  disparity of the whole image where it passes its own left-right check (`predict(fill=False)`),
  the teacher of a smaller network.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

PROXY_TEACHERS = ("census-sgm", "sgbm", "net:WEIGHTS")
NETWORK_TEACHER = "net:"
AGREEMENT_PX = 1.0  # census-SGM and SGBM 3-way must agree this closely


def proxy_labels(left: np.ndarray, right: np.ndarray, teacher: str = "census-sgm") -> np.ndarray:
    """(H, W) float32 px of a rectified RGB pair, NaN where the teacher is not sure."""
    if teacher.startswith(NETWORK_TEACHER):
        from mscv_viz.inference import predict

        return predict(left, right, model=_network(teacher[len(NETWORK_TEACHER) :]), fill=False).astype(np.float32)
    if teacher == "sgbm":
        from mscv_viz.baselines.sgbm import sgbm_confident_disparity

        return sgbm_confident_disparity(left, right)
    if teacher != "census-sgm":
        raise ValueError(f"unknown proxy teacher {teacher!r}; choose one of {', '.join(PROXY_TEACHERS)}")
    from mscv_viz.baselines.census_sgm import NUM_DISP, census_sgm_disparity
    from mscv_viz.baselines.sgbm import sgbm_padded

    census = census_sgm_disparity(left, right, min(NUM_DISP, left.shape[1] - 1))  # narrow images too
    second = sgbm_padded(left, right, "sgbm3way")
    with np.errstate(invalid="ignore"):
        agree = np.abs(census - second) <= AGREEMENT_PX  # NaN on either side: False
    return np.where(agree, census, np.nan).astype(np.float32)


@lru_cache(maxsize=2)
def _network(weights: str):
    from mscv_viz.inference import load_model

    return load_model(weights)


def teacher_key(teacher: str) -> str:
    """A file-name-safe name of `teacher` for label caches; a network teacher's names its weights'
    content, so new weights under the same path are new labels."""
    if not teacher.startswith(NETWORK_TEACHER):
        return teacher
    import hashlib
    from pathlib import Path

    from mscv_viz.inference import weights_path

    path = weights_path(teacher[len(NETWORK_TEACHER) :])
    digest = hashlib.sha1(Path(path).read_bytes()).hexdigest()[:12] if Path(str(path)).is_file() else str(path)
    return f"net-{digest}"


def labelled_share(label: np.ndarray) -> float:
    """Share of a proxy label's pixels that carry a disparity."""
    return float(np.isfinite(label).mean())
