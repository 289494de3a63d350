"""Scoring a method on a dataset with the devkit metrics: the engine behind `mscv eval`."""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mscv_viz.errors import InputError, MscvError
from mscv_viz.metrics import evaluate_pair, summarize

logger = logging.getLogger(__name__)

VALIDATION_ROOT_ENV = "MSCV_VIZ_VALIDATION_ROOT"


def default_validation_root() -> Path | None:
    """The folder of validation pairs named by $MSCV_VIZ_VALIDATION_ROOT, or None when it is unset
    (or not a folder: then a warning says so). Never guessed from where the checkout sits."""
    value = os.environ.get(VALIDATION_ROOT_ENV, "").strip()
    if not value:
        return None
    root = Path(value).expanduser()
    if not root.is_dir():
        logger.warning("%s=%s is not a folder; no validation pairs", VALIDATION_ROOT_ENV, value)
        return None
    return root


def discover_datasets(root: str | Path) -> list[tuple[str, str, object]]:
    """(folder, dataset name, dataset) for every folder of `datasets.FOLDER_LAYOUTS` directly
    under `root`, a folder of validation pairs, in that registry's order."""
    from mscv_viz.datasets import FOLDER_LAYOUTS, open_dataset

    root = Path(root)
    found = [(sub, name) for sub, name in FOLDER_LAYOUTS.items() if (root / sub).is_dir()]
    return [(sub, name, open_dataset(name, root / sub)) for sub, name in found]


def evaluate_dataset(
    dataset_name: str,
    dataset,
    method: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    predictions: Callable[[object], np.ndarray] | None = None,
    progress: bool = True,
    pair_range: Callable[[object], float | None] | None = None,
) -> tuple[list[dict], dict]:
    """Per-pair metrics (with `name` and `seconds`) and the dataset summary.

    Either `method` (run on each pair) or `predictions` (sample -> disparity, e.g. read from a
    folder) gives each prediction. `pair_range` (sample -> its disparity range in px, or None)
    is passed to `method` with the pair's name, as `methods.get_method`'s functions take them:
    method(left, right, max_disparity=..., name=...). A pair that cannot be read or predicted (an MscvError: a
    corrupt file, a prediction missing from a folder, a pair too large) is left out with a
    warning and listed in the summary's `skipped` ({name, error} each); InputError when none is left.
    """
    rows, skipped = [], []
    indices = range(len(dataset))
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc=f"eval {dataset_name}", unit="pair")
    for i in indices:
        name = _pair_name(dataset, i)
        try:
            sample = dataset[i]
            name = sample.name
            t0 = time.perf_counter()
            if method is None:
                pred = predictions(sample)
            elif pair_range is None:
                pred = method(sample.left, sample.right)
            else:
                pred = method(sample.left, sample.right, max_disparity=pair_range(sample), name=sample.name)
            seconds = time.perf_counter() - t0
            metrics = evaluate_pair(dataset_name, pred, sample) if sample.disparity is not None else {}
        except MscvError as e:
            logger.warning("%s: left out of the scores: %s", name, e)
            skipped.append({"name": name, "error": str(e)})
            continue
        rows.append({"name": name, "seconds": seconds, **metrics})
    if skipped and not rows:
        first = skipped[0]
        raise InputError(f"{dataset_name}: no pair could be scored; the first: {first['name']}: {first['error']}")
    scored = [{k: v for k, v in r.items() if k not in ("name", "seconds")} for r in rows if len(r) > 2]
    summary = summarize(dataset_name, scored) if scored else {}
    summary["pairs"] = len(rows)
    summary["seconds_per_pair"] = float(np.mean([r["seconds"] for r in rows])) if rows else float("nan")
    if skipped:
        summary["skipped"] = skipped
    return rows, summary


def _pair_name(dataset, index: int) -> str:
    """Pair `index`'s name before it is read (the dataset's `names`, else its index)."""
    names = getattr(dataset, "names", None)
    return str(names[index]) if names is not None and index < len(names) else f"pair {index}"
