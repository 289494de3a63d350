"""Benchmark metrics (numpy only), one family per dataset.

`evaluate_pair(dataset_name, pred, sample)` returns a flat dict for one pair, `summarize` pools
or averages those dicts over a set. Families and keys (each module documents its own):

- kitti2015 (`metrics.kitti`): d1_bg, d1_fg, d1_all and their `_noc` versions (percent), the raw
  counts `d1_<region>[_noc]_outliers` / `_valid` (summarize pools them over images, as KITTI
  does), density, and epe (mean |e| over all ground-truth pixels after the devkit's
  interpolation; averaged per image, not a devkit figure).
- kitti2012 (`metrics.kitti`): out_noc_2..5, out_all_2..5 (percent), avg_noc, avg_all (px),
  epe (= avg_all), density; summarize averages per-image values.
- sceneflow (`metrics.sceneflow`): epe (px), bad_1, bad_3 (percent), density.
- middlebury2014 / middlebury2003 / middlebury2006 (`metrics.middlebury`): bad_0_5, bad_1, bad_2,
  bad_4 (percent), avgerr, rms (px), each also `_nocc`, density.
- pairs: epe (px), d1_all (percent with |e| > 3 px and > 5 %), bad_1, bad_2, bad_3 (percent),
  density.

Every family first fills prediction holes (NaN, inf, negative) with the KITTI devkit's
background interpolation; `density` (fraction 0..1 of ground-truth pixels with a valid raw
prediction) says how much was filled. Without ground truth only `density` (over the image) is
returned. Values are None where a metric is undefined (e.g. D1 bg / fg without an object map).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np

from mscv_viz.errors import InputError
from mscv_viz.metrics.interpolation import density, fill_prediction
from mscv_viz.metrics.kitti import (
    KittiD1,
    average_per_image,
    d1_outliers,
    kitti2012_outliers,
    kitti2015_metrics,
)
from mscv_viz.metrics.middlebury import middlebury_metrics
from mscv_viz.metrics.sceneflow import sceneflow_metrics

if TYPE_CHECKING:
    from mscv_viz.datasets.sample import StereoSample

METRIC_FAMILIES = ("kitti2015", "kitti2012", "sceneflow", "middlebury", "eth3d", "pairs")


def metric_family(dataset_name: str) -> str:
    """The metric family of a dataset name ('middlebury*' names all share one)."""
    if dataset_name.startswith("middlebury"):
        return "middlebury"
    if dataset_name not in METRIC_FAMILIES:
        raise InputError(
            f"no metrics for dataset {dataset_name!r} (expected kitti2015, kitti2012, "
            "sceneflow, middlebury2014, eth3d or pairs)"
        )
    return dataset_name


def pairs_metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float | None]:
    """Generic metrics for any ground truth (finite, > 0): epe, d1_all, bad_1/2/3, density."""
    has_gt = np.isfinite(gt) & (gt > 0)
    if not has_gt.any():
        return {
            "epe": None,
            "d1_all": None,
            "bad_1": None,
            "bad_2": None,
            "bad_3": None,
            "density": density(pred),
        }
    filled = fill_prediction(pred)
    err = np.abs(filled - gt)[has_gt]
    out = {"epe": float(err.mean()), "d1_all": 100.0 * float(d1_outliers(filled, gt)[has_gt].mean())}
    out.update({f"bad_{t}": 100.0 * float((err > t).mean()) for t in (1, 2, 3)})
    out["density"] = density(pred, has_gt)
    return out


def evaluate_pair(dataset_name: str, pred: np.ndarray, sample: StereoSample) -> dict[str, float | None]:
    """The metrics of `dataset_name`'s family for one (H, W) prediction in pixels."""
    family = metric_family(dataset_name)
    pred = np.asarray(pred, dtype=np.float32)
    if pred.shape != tuple(sample.shape):
        raise InputError(f"{sample.name}: prediction shape {pred.shape} differs from the image's {tuple(sample.shape)}")
    gt = sample.disparity
    if gt is None:
        return {"density": density(pred)}
    if family in ("kitti2015", "kitti2012"):
        out = (
            kitti2015_metrics(pred, gt, sample.disparity_noc, sample.obj_map)
            if family == "kitti2015"
            else kitti2012_outliers(pred, sample.disparity_noc, gt)
        )
        has_gt = np.isfinite(gt) & (gt > 0)
        out["epe"] = float(np.abs(fill_prediction(pred) - gt)[has_gt].mean()) if has_gt.any() else None
        return out
    if family == "sceneflow":
        return sceneflow_metrics(pred, gt)
    if family in ("middlebury", "eth3d"):  # ETH3D's keys are Middlebury's; its headline is bad_1
        return middlebury_metrics(pred, gt, sample.disparity_noc)
    return pairs_metrics(pred, gt)


def summarize(dataset_name: str, results: Iterable[dict] | KittiD1) -> dict[str, float | None]:
    """Metrics over a set of pairs: KITTI 2015 pools D1 counts (sum of outliers / sum of pixels),
    every other family averages the per-pair values. Adds `pairs` (the number of pairs)."""
    if isinstance(results, KittiD1):
        return results.result()
    results = list(results)
    if metric_family(dataset_name) == "kitti2015":
        acc = KittiD1()
        for r in results:
            acc.update(r)
        epes = [r["epe"] for r in results if r.get("epe") is not None]
        return {**acc.result(), "epe": float(np.mean(epes)) if epes else None}
    return average_per_image(results)


__all__ = ["KittiD1", "evaluate_pair", "fill_prediction", "metric_family", "pairs_metrics", "summarize"]


# What one line about a pair shows, per family: its benchmark's headline first.
HEADLINE = {
    "kitti2015": ("d1_all", "d1_all_noc", "epe"),
    "kitti2012": ("out_all_3", "out_noc_3", "avg_all"),
    "sceneflow": ("epe", "bad_1", "bad_3"),
    "middlebury": ("bad_2", "bad_1", "avgerr"),
    "eth3d": ("bad_1", "bad_2", "avgerr"),
    "pairs": ("d1_all", "epe", "bad_3"),
}


def metrics_line(dataset_name: str, metrics: dict) -> str:
    """'bad_2 6.86 %, bad_1 12.40 %, avgerr 1.20 px': the family's headline metrics present in
    `metrics` (percent for outlier shares, px for errors); '' where none is."""
    cells = []
    for key in HEADLINE[metric_family(dataset_name)]:
        value = metrics.get(key)
        if value is not None and np.isfinite(value):
            unit = "px" if key == "epe" or key.startswith(("avg", "rms")) else "%"
            cells.append(f"{key} {value:.2f} {unit}")
    return ", ".join(cells)
