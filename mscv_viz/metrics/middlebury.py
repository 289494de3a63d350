"""Middlebury's bad-pixel rates, average error and RMS, on all ground-truth pixels and on the
non-occluded ones (`mask0nocc.png` == 255, given as the `gt_nocc` disparity).

Keys: bad_0_5, bad_1, bad_2, bad_4 (percent with |error| > t px), avgerr (mean |error|, px),
rms (sqrt of mean squared error, px), each also with the suffix `_nocc`; density (fraction 0..1
of ground-truth pixels with a valid raw prediction). None where that ground truth is missing.
"""

from __future__ import annotations

import numpy as np

from mscv_viz.metrics.interpolation import density, fill_prediction

MIDDLEBURY_THRESHOLDS_PX = (0.5, 1.0, 2.0, 4.0)


def _key(t: float) -> str:
    return f"bad_{t:g}".replace(".", "_")


def middlebury_metrics(pred: np.ndarray, gt: np.ndarray, gt_nocc: np.ndarray | None = None) -> dict[str, float | None]:
    """All Middlebury keys for one pair; `pred` holes are filled by the devkit interpolation first."""
    filled = fill_prediction(pred)
    out: dict[str, float | None] = {}
    for suffix, reference in (("", gt), ("_nocc", gt_nocc)):
        mask = np.isfinite(reference) if reference is not None else None
        err = np.abs(filled - reference)[mask] if mask is not None and mask.any() else None
        for t in MIDDLEBURY_THRESHOLDS_PX:
            out[_key(t) + suffix] = None if err is None else 100.0 * float((err > t).mean())
        out["avgerr" + suffix] = None if err is None else float(err.mean())
        out["rms" + suffix] = None if err is None else float(np.sqrt(np.mean(err.astype(np.float64) ** 2)))
    has_gt = np.isfinite(gt)
    out["density"] = density(pred, has_gt) if has_gt.any() else density(pred)
    return out
