"""Scene Flow end-point error over pixels with 0 <= d_gt < 192 (the usual benchmark rule).

Keys: epe (mean |error|, px), bad_1 / bad_3 (percent of those pixels with |error| > 1 / 3 px),
density (fraction 0..1 of those pixels with a valid raw prediction). All None when no pixel counts.
"""

from __future__ import annotations

import numpy as np

from mscv_viz.metrics.interpolation import density, fill_prediction

SCENEFLOW_MAX_DISP_PX = 192.0


def sceneflow_valid(gt: np.ndarray, max_disp: float = SCENEFLOW_MAX_DISP_PX) -> np.ndarray:
    """(H, W) bool: finite and 0 <= gt < max_disp."""
    return np.isfinite(gt) & (gt >= 0) & (gt < max_disp)


def sceneflow_metrics(
    pred: np.ndarray, gt: np.ndarray, max_disp: float = SCENEFLOW_MAX_DISP_PX
) -> dict[str, float | None]:
    """EPE and > 1 / > 3 px rates; `pred` holes are filled by the devkit interpolation first."""
    valid = sceneflow_valid(gt, max_disp)
    if not valid.any():
        return {"epe": None, "bad_1": None, "bad_3": None, "density": density(pred)}
    err = np.abs(fill_prediction(pred) - gt)[valid]
    return {
        "epe": float(err.mean()),
        "bad_1": 100.0 * float((err > 1).mean()),
        "bad_3": 100.0 * float((err > 3).mean()),
        "density": density(pred, valid),
    }
