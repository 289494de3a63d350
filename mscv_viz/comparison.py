"""Two methods on the same pairs: who is right where, and which pairs got worse.

The engine behind `mscv eval --compare A,B` and `app.py --compare A,B`. A and B are method
specs (`parse_method_spec`): a registry method (`mscvnet`, `sgbm`, ...), a weights name
(`mscvnet-lite-thin`, `mscvnet`, `untrained`) or checkpoint path (an adapted one too) run by MSCVNet, or
METHOD@WEIGHTS.

Each pixel with ground truth is right or wrong by its dataset's error rule (`ERROR_RULES`, the
rule of the primary metric in `PRIMARY_METRIC`), after the devkit's interpolation of holes, as
the metrics do. The who-is-right map sorts those pixels into four classes (`WHO_CLASSES`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mscv_viz.errors import InputError
from mscv_viz.metrics import evaluate_pair, fill_prediction, metric_family, summarize
from mscv_viz.metrics.kitti import d1_outliers
from mscv_viz.metrics.sceneflow import sceneflow_valid

# The per-pixel error rule of each metric family's primary metric: (description, threshold rule).
ERROR_RULES = {
    "kitti2015": "D1: |e| > 3 px and > 5 % of the true disparity",
    "kitti2012": "Out-3: |e| > 3 px",
    "middlebury": "bad-2: |e| > 2 px",
    "eth3d": "bad-1: |e| > 1 px",
    "sceneflow": "|e| > 3 px, true disparity < 192 px",
    "pairs": "D1: |e| > 3 px and > 5 % of the true disparity",
}
# The metric a pair's difference is sorted by (lower is better for every one of them).
PRIMARY_METRIC = {
    "kitti2015": "d1_all",
    "kitti2012": "out_all_3",
    "middlebury": "bad_2",
    "eth3d": "bad_1",
    "sceneflow": "epe",
    "pairs": "d1_all",
}

NO_GROUND_TRUTH, BOTH_RIGHT, ONLY_A_RIGHT, ONLY_B_RIGHT, NEITHER_RIGHT = range(5)
WHO_CLASSES = {
    NO_GROUND_TRUTH: "no ground truth",
    BOTH_RIGHT: "both right",
    ONLY_A_RIGHT: "only A right",
    ONLY_B_RIGHT: "only B right",
    NEITHER_RIGHT: "neither right",
}


@dataclass(frozen=True)
class MethodSpec:
    """One side of a comparison: `label` as given, the registry `method` and its `weights`."""

    label: str
    method: str
    weights: str | None = None


def parse_method_spec(text: str) -> MethodSpec:
    """A method spec: a registry name, METHOD@WEIGHTS, or weights (a name or a checkpoint path) for
    MSCVNet. Raises InputError naming the choices for anything else."""
    from mscv_viz.inference import NAMED_WEIGHTS, UNTRAINED
    from mscv_viz.methods import METHOD_NAMES, METHODS

    text = text.strip()
    name, at, weights = text.partition("@")
    if at:
        if name not in METHODS or METHODS[name].kind != "network":
            raise InputError(f"{text!r}: METHOD@WEIGHTS needs a network method before the @, got {name!r}")
        if not weights:
            raise InputError(f"{text!r}: nothing after the @")
        return MethodSpec(text, name, weights)
    if text in METHODS:
        return MethodSpec(text, text)
    if text == UNTRAINED or text in NAMED_WEIGHTS or Path(text).is_file():
        return MethodSpec(text, "mscvnet", text)
    raise InputError(
        f"{text!r} is neither a method ({', '.join(METHOD_NAMES)}), a weights name "
        f"({', '.join([UNTRAINED, *NAMED_WEIGHTS])}) nor an existing checkpoint file"
    )


def method_from_spec(spec: MethodSpec, device: str = "cpu", precision: str = "auto", fill: bool = True) -> Callable:
    """The (left, right) -> disparity function of `spec` (methods.get_method)."""
    from mscv_viz.methods import get_method

    return get_method(spec.method, spec.weights, device, precision, fill=fill)


def parse_compare(text: str) -> tuple[MethodSpec, MethodSpec]:
    """'A,B' -> the two specs; A and B must differ."""
    parts = [p for p in text.split(",")]
    if len(parts) != 2 or not all(p.strip() for p in parts):
        raise InputError(f"--compare takes two methods as A,B, got {text!r}")
    a, b = (parse_method_spec(p) for p in parts)
    if a == b:
        raise InputError(f"--compare: A and B are the same ({a.label})")
    return a, b


def pixel_errors(dataset_name: str, pred: np.ndarray, sample) -> tuple[np.ndarray, np.ndarray]:
    """(has_gt, wrong), (H, W) bool each, by the family's rule (ERROR_RULES) on the interpolated
    prediction; `wrong` is False where there is no ground truth."""
    family = metric_family(dataset_name)
    gt = sample.disparity
    if gt is None:
        empty = np.zeros(tuple(sample.shape), bool)
        return empty, empty
    filled = fill_prediction(np.asarray(pred, np.float32))
    if family == "sceneflow":
        has_gt = sceneflow_valid(gt)
    elif family in ("middlebury", "eth3d"):
        has_gt = np.isfinite(gt)
    else:
        has_gt = np.isfinite(gt) & (gt > 0)
    err = np.where(has_gt, np.abs(filled - np.where(has_gt, gt, 0)), 0)
    if family in ("kitti2015", "pairs"):
        wrong = d1_outliers(filled, np.where(has_gt, gt, np.nan))
    else:
        wrong = has_gt & (err > {"middlebury": 2.0, "eth3d": 1.0}.get(family, 3.0))
    return has_gt, wrong


def who_is_right(has_gt: np.ndarray, wrong_a: np.ndarray, wrong_b: np.ndarray) -> np.ndarray:
    """(H, W) uint8 of WHO_CLASSES: per pixel with ground truth, which of A and B is right."""
    who = np.full(has_gt.shape, NO_GROUND_TRUTH, np.uint8)
    who[has_gt & ~wrong_a & ~wrong_b] = BOTH_RIGHT
    who[has_gt & ~wrong_a & wrong_b] = ONLY_A_RIGHT
    who[has_gt & wrong_a & ~wrong_b] = ONLY_B_RIGHT
    who[has_gt & wrong_a & wrong_b] = NEITHER_RIGHT
    return who


def class_shares(who: np.ndarray) -> dict[str, float]:
    """Percent of the ground-truth pixels in each class but NO_GROUND_TRUTH (empty dict without any)."""
    counted = who != NO_GROUND_TRUTH
    total = int(counted.sum())
    if not total:
        return {}
    return {WHO_CLASSES[c]: 100.0 * float((who == c).sum()) / total for c in WHO_CLASSES if c != NO_GROUND_TRUTH}


@dataclass
class PairComparison:
    """One pair's predictions and scores under A and B."""

    name: str
    pred_a: np.ndarray
    pred_b: np.ndarray
    metrics_a: dict
    metrics_b: dict
    who: np.ndarray
    seconds_a: float
    seconds_b: float

    def difference(self, key: str) -> float | None:
        """B - A of metric `key` (positive: B is worse), None where either lacks it."""
        a, b = self.metrics_a.get(key), self.metrics_b.get(key)
        return None if a is None or b is None else float(b) - float(a)


def compare_pair(dataset_name: str, sample, method_a: Callable, method_b: Callable) -> PairComparison:
    """Run both methods on `sample` and score them."""
    preds, seconds = [], []
    for method in (method_a, method_b):
        t0 = time.perf_counter()
        preds.append(np.asarray(method(sample.left, sample.right), np.float32))
        seconds.append(time.perf_counter() - t0)
    return score_pair(dataset_name, sample, *preds, *seconds)


def score_pair(
    dataset_name: str, sample, pred_a: np.ndarray, pred_b: np.ndarray, seconds_a: float = 0.0, seconds_b: float = 0.0
) -> PairComparison:
    """Both predictions of `sample` scored: metrics and the who-is-right map."""
    metrics = [evaluate_pair(dataset_name, p, sample) for p in (pred_a, pred_b)]
    has_gt, wrong_a = pixel_errors(dataset_name, pred_a, sample)
    _, wrong_b = pixel_errors(dataset_name, pred_b, sample)
    who = who_is_right(has_gt, wrong_a, wrong_b)
    return PairComparison(str(sample.name), pred_a, pred_b, *metrics, who, seconds_a, seconds_b)


class ComparisonTable:
    """The per-pair table of compared pairs, added one at a time (their predictions are not kept).

    A row: name, `a` and `b` (the primary metric), `difference` (b - a), the who-is-right shares
    (percent of ground-truth pixels) and both methods' seconds. The summary: `metric`, `rule`,
    `a` and `b` (the dataset summaries of both), `difference` (of the primary metric), `pairs`.
    """

    def __init__(self, dataset_name: str):
        self.dataset_name = dataset_name
        self.metric = PRIMARY_METRIC[metric_family(dataset_name)]
        self._rows: list[dict] = []
        self._scored: tuple[list[dict], list[dict]] = ([], [])

    def add(self, c: PairComparison) -> dict:
        key = self.metric
        row = {
            "name": c.name,
            "a": c.metrics_a.get(key),
            "b": c.metrics_b.get(key),
            "difference": c.difference(key),
            **class_shares(c.who),
            "seconds_a": c.seconds_a,
            "seconds_b": c.seconds_b,
        }
        self._rows.append(row)
        if c.metrics_a.get(key) is not None:
            self._scored[0].append(c.metrics_a)
            self._scored[1].append(c.metrics_b)
        return row

    def rows(self) -> list[dict]:
        """The rows sorted so the pairs where B got most worse come first; pairs without ground truth last."""
        return sorted(self._rows, key=lambda r: (r["difference"] is None, -(r["difference"] or 0.0)))

    def summary(self) -> dict:
        summary_a, summary_b = (summarize(self.dataset_name, s) if s else {} for s in self._scored)
        a, b = summary_a.get(self.metric), summary_b.get(self.metric)
        return {
            "metric": self.metric,
            "rule": ERROR_RULES[metric_family(self.dataset_name)],
            "a": summary_a,
            "b": summary_b,
            "difference": None if a is None or b is None else float(b) - float(a),
            "pairs": len(self._rows),
        }

    def markdown(self, label_a: str = "A", label_b: str = "B") -> str:
        """The sorted rows and the summary as a markdown table."""
        s, key = self.summary(), self.metric
        shares = ("only A right", "only B right", "both right", "neither right")
        lines = [
            f"**A = {label_a}, B = {label_b}**: {key} per pair, the pairs where B got worse first. "
            f"Right or wrong per pixel: {s['rule']}; shares in % of ground-truth pixels.",
            "",
            f"| pair | A | B | B - A | {' | '.join(shares)} |",
            "|---" * (4 + len(shares)) + "|",
        ]
        for r in self.rows():
            cells = [r["a"], r["b"], r["difference"], *(r.get(k) for k in shares)]
            lines.append(f"| {r['name']} | " + " | ".join(_fmt(v) for v in cells) + " |")
        total = [s["a"].get(key), s["b"].get(key), s["difference"]]
        lines.append("| **summary** | " + " | ".join(_fmt(v) for v in total) + " |" + " |" * len(shares))
        return "\n".join(lines)


def compare_dataset(
    dataset_name: str, dataset, method_a: Callable, method_b: Callable, progress: bool = True
) -> tuple[list[dict], dict]:
    """Per-pair rows sorted so the pairs where B got most worse come first, and the summary
    (`ComparisonTable`)."""
    indices = range(len(dataset))
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc=f"compare {dataset_name}", unit="pair")
    table = ComparisonTable(dataset_name)
    for i in indices:
        table.add(compare_pair(dataset_name, dataset[i], method_a, method_b))
    return table.rows(), table.summary()


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.3f}"
