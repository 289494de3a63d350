"""KITTI 2015 D1 and KITTI 2012 Out / Avg, as the official devkits compute them.

Predictions are first filled by the devkit's background interpolation (`fill_prediction`), and
the density of the raw prediction over the ground-truth pixels is reported.

KITTI 2015 per-pair keys (percentages are of the pixels with ground truth; `*_noc` use
`disp_noc_0`, the others `disp_occ_0`; bg / fg need the object map and are None without it, all
`*_noc` are None without noc ground truth):
    d1_bg, d1_fg, d1_all, d1_bg_noc, d1_fg_noc, d1_all_noc   outlier percentage
    d1_<region>[_noc]_outliers, d1_<region>[_noc]_valid       raw counts, pooled by `KittiD1`
    density          fraction (0..1) of 'all' ground-truth pixels with a valid raw prediction
    density_valid    the count behind it (denominator: d1_all_valid)
KITTI 2012 per-image keys (averaged over images, not pooled):
    out_noc_2 .. out_noc_5, out_all_2 .. out_all_5   percentage with |error| > 2..5 px
    avg_noc, avg_all   mean absolute error, px
    density            as above
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from mscv_viz.metrics.interpolation import density, fill_prediction, valid_prediction

D1_ABS_PX = 3.0
D1_REL = 0.05
KITTI2012_THRESHOLDS_PX = (2, 3, 4, 5)
D1_REGIONS = ("bg", "fg", "all")


def _gt_mask(gt: np.ndarray) -> np.ndarray:
    return np.isfinite(gt) & (gt > 0)


def d1_outliers(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(H, W) bool: |e| > 3 px and |e| > 5 % of gt (False where gt is missing)."""
    err = np.abs(pred - gt)
    err = np.where(np.isfinite(err), err, np.inf)
    return _gt_mask(gt) & (err > D1_ABS_PX) & (err > D1_REL * np.abs(gt))


def d1_counts(pred: np.ndarray, gt: np.ndarray, obj_map: np.ndarray | None = None) -> dict[str, int | None]:
    """Outlier and valid-pixel counts for bg / fg / all: keys `<region>_outliers`, `<region>_valid`.

    `pred` is used as given (interpolate it first); bg = obj_map == 0, fg = obj_map > 0;
    without `obj_map` the bg / fg counts are None.
    """
    has_gt, bad = _gt_mask(gt), d1_outliers(pred, gt)
    counts: dict[str, int | None] = {"all_outliers": int(bad.sum()), "all_valid": int(has_gt.sum())}
    for region in ("bg", "fg"):
        if obj_map is None:
            counts[f"{region}_outliers"] = counts[f"{region}_valid"] = None
        else:
            in_region = (obj_map == 0) if region == "bg" else (obj_map > 0)
            counts[f"{region}_outliers"] = int((bad & in_region).sum())
            counts[f"{region}_valid"] = int((has_gt & in_region).sum())
    return counts


def _percent(outliers: int | None, valid: int | None) -> float | None:
    return None if outliers is None or not valid else 100.0 * outliers / valid


def kitti2015_metrics(
    pred: np.ndarray, gt_all: np.ndarray, gt_noc: np.ndarray | None = None, obj_map: np.ndarray | None = None
) -> dict[str, float | int | None]:
    """Per-pair D1 (see the module docstring for the keys); `pred` may have holes (NaN / negative)."""
    filled = fill_prediction(pred)
    out: dict[str, float | int | None] = {}
    for suffix, gt in (("", gt_all), ("_noc", gt_noc)):
        counts = (
            d1_counts(filled, gt, obj_map)
            if gt is not None
            else dict.fromkeys([f"{r}_{k}" for r in D1_REGIONS for k in ("outliers", "valid")])
        )
        for region in D1_REGIONS:
            o, v = counts[f"{region}_outliers"], counts[f"{region}_valid"]
            out[f"d1_{region}{suffix}_outliers"], out[f"d1_{region}{suffix}_valid"] = o, v
            out[f"d1_{region}{suffix}"] = _percent(o, v)
    has_gt = _gt_mask(gt_all)
    out["density_valid"] = int((valid_prediction(pred) & has_gt).sum())
    out["density"] = density(pred, has_gt) if has_gt.any() else density(pred)
    return out


class KittiD1:
    """Pools D1 counts over images (the KITTI 2015 rule: sum outliers, sum pixels, then divide).

    acc = KittiD1()
    for pred, sample in ...: acc.add(pred, sample.disparity, sample.disparity_noc, sample.obj_map)
    acc.result()  # {'d1_all': ..., 'd1_all_noc': ..., 'd1_bg': ..., 'density': ..., 'pairs': n}
    """

    COUNT_KEYS = tuple(f"d1_{r}{s}_{k}" for s in ("", "_noc") for r in D1_REGIONS for k in ("outliers", "valid"))

    def __init__(self) -> None:
        self.totals: dict[str, int | None] = dict.fromkeys(self.COUNT_KEYS + ("density_valid",))
        self.pairs = 0

    def add(
        self,
        pred: np.ndarray,
        gt_all: np.ndarray,
        gt_noc: np.ndarray | None = None,
        obj_map: np.ndarray | None = None,
    ) -> dict[str, float | int | None]:
        """Evaluate one pair, pool its counts and return its own per-pair dict."""
        per_pair = kitti2015_metrics(pred, gt_all, gt_noc, obj_map)
        self.update(per_pair)
        return per_pair

    def update(self, per_pair: dict) -> None:
        """Pool the counts of a per-pair dict from `kitti2015_metrics` (None counts are skipped)."""
        for key in self.totals:
            if per_pair.get(key) is not None:
                self.totals[key] = (self.totals[key] or 0) + per_pair[key]
        self.pairs += 1

    def result(self) -> dict[str, float | int | None]:
        """Pooled percentages d1_<region>[_noc], density, and the number of pairs."""
        t = self.totals
        out: dict[str, float | int | None] = {
            f"d1_{r}{s}": _percent(t[f"d1_{r}{s}_outliers"], t[f"d1_{r}{s}_valid"])
            for s in ("", "_noc")
            for r in D1_REGIONS
        }
        valid = t["d1_all_valid"]
        out["density"] = t["density_valid"] / valid if valid and t["density_valid"] is not None else None
        out["pairs"] = self.pairs
        return out


def kitti2012_outliers(
    pred: np.ndarray, gt_noc: np.ndarray | None, gt_all: np.ndarray | None
) -> dict[str, float | None]:
    """Per-image Out-Noc / Out-All at 2..5 px (percent, |e| > t, no relative term) and Avg-Noc /
    Avg-All (mean |e|, px); keys None where that ground truth is missing or empty."""
    filled = fill_prediction(pred)
    out: dict[str, float | None] = {}
    for region, gt in (("noc", gt_noc), ("all", gt_all)):
        has_gt = _gt_mask(gt) if gt is not None else None
        err = np.abs(filled - gt)[has_gt] if has_gt is not None and has_gt.any() else None
        for t in KITTI2012_THRESHOLDS_PX:
            out[f"out_{region}_{t}"] = None if err is None else 100.0 * float((err > t).mean())
        out[f"avg_{region}"] = None if err is None else float(err.mean())
    reference = gt_all if gt_all is not None else gt_noc
    has_gt = _gt_mask(reference) if reference is not None else None
    out["density"] = density(pred, has_gt) if has_gt is not None and has_gt.any() else density(pred)
    return out


def average_per_image(results: Iterable[dict]) -> dict[str, float | None]:
    """Mean of each key over the images where it is not None (None if it never is); adds `pairs`."""
    results = list(results)
    keys = dict.fromkeys(k for r in results for k in r)
    out: dict[str, float | None] = {}
    for key in keys:
        values = [r[key] for r in results if r.get(key) is not None]
        out[key] = float(np.mean(values)) if values else None
    out["pairs"] = len(results)
    return out
