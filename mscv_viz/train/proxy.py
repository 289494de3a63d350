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
- "self:WEIGHTS" (self-training, beyond the paper): the student's own left-right-consistent
  disparity and the census teacher's label, arbitrated pixel by pixel by the photometric error
  the training loss uses (`arbitrate`): where both label a pixel and differ by more than
  AGREEMENT_PX, the one whose warped right view matches the left image better over a
  ARBITRATION_WINDOW square keeps it; where only one labels it, that one. The census teacher can
  then only correct the student where the pair says it is right, and the student's labels are no
  longer capped by what census + SGM finds.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

PROXY_TEACHERS = ("census-sgm", "sgbm", "net:WEIGHTS", "self:WEIGHTS")
NETWORK_TEACHER = "net:"
SELF_TEACHER = "self:"
AGREEMENT_PX = 1.0  # census-SGM and SGBM 3-way must agree this closely; so must student and teacher
ARBITRATION_WINDOW = 5  # px: the square over which "self:" compares two labels' photometric error


def network_weights(teacher: str) -> str | None:
    """The WEIGHTS of a "net:WEIGHTS" or "self:WEIGHTS" teacher; None for a classical one."""
    for prefix in (NETWORK_TEACHER, SELF_TEACHER):
        if teacher.startswith(prefix) and len(teacher) > len(prefix):
            return teacher[len(prefix) :]
    return None


def proxy_labels(left: np.ndarray, right: np.ndarray, teacher: str = "census-sgm") -> np.ndarray:
    """(H, W) float32 px of a rectified RGB pair, NaN where the teacher is not sure."""
    weights = network_weights(teacher)
    if teacher.startswith(NETWORK_TEACHER) and weights:
        from mscv_viz.inference import predict

        return predict(left, right, model=_network(weights), fill=False).astype(np.float32)
    if teacher.startswith(SELF_TEACHER) and weights:
        from mscv_viz.inference import predict

        student = predict(left, right, model=_network(weights), fill=False, precision="fp32")
        return arbitrate(left, right, student, census_labels(left, right))
    if teacher == "sgbm":
        from mscv_viz.baselines.sgbm import sgbm_confident_disparity

        return sgbm_confident_disparity(left, right)
    if teacher != "census-sgm":
        raise ValueError(f"unknown proxy teacher {teacher!r}; choose one of {', '.join(PROXY_TEACHERS)}")
    return census_labels(left, right)


def census_labels(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The "census-sgm" teacher's label: census + SGM where SGBM 3-way agrees, else NaN."""
    from mscv_viz.baselines.census_sgm import NUM_DISP, census_sgm_disparity
    from mscv_viz.baselines.sgbm import sgbm_padded

    census = census_sgm_disparity(left, right, min(NUM_DISP, left.shape[1] - 1))  # narrow images too
    second = sgbm_padded(left, right, "sgbm3way")
    with np.errstate(invalid="ignore"):
        agree = np.abs(census - second) <= AGREEMENT_PX  # NaN on either side: False
    return np.where(agree, census, np.nan).astype(np.float32)


def arbitrate(left: np.ndarray, right: np.ndarray, student: np.ndarray, teacher: np.ndarray) -> np.ndarray:
    """(H, W) float32: per pixel the student's label or the teacher's (both (H, W) px, NaN where
    unsure). Where both are finite and differ by more than AGREEMENT_PX, the one with the lower
    `windowed_photometric_error` wins (the student on a tie); elsewhere whichever is finite,
    the student's first."""
    label = np.where(np.isfinite(student), student, teacher).astype(np.float32)
    with np.errstate(invalid="ignore"):
        disagree = np.abs(student - teacher) > AGREEMENT_PX  # NaN on either side: False
    if disagree.any():
        # Each map's holes take the other's label (else 0) so that a window around a contested
        # pixel compares the two candidates there, not the holes beside it.
        fallback = np.nan_to_num(label, nan=0.0)
        error_student = windowed_photometric_error(left, right, np.where(np.isfinite(student), student, fallback))
        error_teacher = windowed_photometric_error(left, right, np.where(np.isfinite(teacher), teacher, fallback))
        label = np.where(disagree & (error_teacher < error_student), teacher, label)
    return label.astype(np.float32)


def windowed_photometric_error(left: np.ndarray, right: np.ndarray, disparity: np.ndarray) -> np.ndarray:
    """(H, W): the training loss's photometric error (ops.photometric: SSIM + L1 of the right
    view warped by `disparity`) averaged over an ARBITRATION_WINDOW square around each pixel."""
    import torch
    import torch.nn.functional as F

    from mscv_viz.ops.photometric import photometric_error, warp_right_to_left

    def image(a):
        return torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1)[None].float() / 255.0

    d = torch.from_numpy(np.ascontiguousarray(disparity, dtype=np.float32))[None, None]
    with torch.no_grad():
        error = photometric_error(image(left), warp_right_to_left(image(right), d))
        pad = ARBITRATION_WINDOW // 2
        error = F.avg_pool2d(error, ARBITRATION_WINDOW, 1, pad, count_include_pad=False)
    return error[0, 0].numpy()


@lru_cache(maxsize=2)
def _network(weights: str):
    from mscv_viz.inference import load_model

    return load_model(weights)


def teacher_key(teacher: str) -> str:
    """A file-name-safe name of `teacher` for label caches; a network teacher's names its weights'
    content, so new weights under the same path are new labels."""
    weights = network_weights(teacher)
    if weights is None:
        return teacher
    import hashlib
    from pathlib import Path

    from mscv_viz.inference import weights_path

    path = weights_path(weights)
    digest = hashlib.sha1(Path(path).read_bytes()).hexdigest()[:12] if Path(str(path)).is_file() else str(path)
    return f"{teacher.split(':', 1)[0]}-{digest}"


def labelled_share(label: np.ndarray) -> float:
    """Share of a proxy label's pixels that carry a disparity."""
    return float(np.isfinite(label).mean())
