"""`mscv adapt`: self-supervised adaptation of a checkpoint to a user's own pairs, no ground truth.

The same loop as `mscv train` (`train.trainer.train`: progress bar, `OUT/last.pt` written
atomically, `--resume` continues exactly) on the user's pairs mixed with procedural scenes (the
shipped weights' own recipe), with the real-pair objectives of the `real-mix-cpu` recipe:
census-SGM proxy labels where it is sure (`train.proxy`: left-right consistent and agreeing
with SGBM 3-way),
photometric SSIM + L1 through the model's left-right check, edge-aware smoothness, and the
correlation volumes' own cross-entropy. Before and after, every pair's photometric error is
measured (`photometric_report`), and the devkit metrics where a pair has ground truth (which is
never trained on). The adapted `OUT/last.pt` loads like any checkpoint (`--weights OUT/last.pt`).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from mscv_viz.model.checkpoint import read_checkpoint
from mscv_viz.train.recipe import RECIPES, TrainConfig

log = logging.getLogger(__name__)

# The shipped weights' own last recipe with the user's pairs as its real half: 40 % procedural
# scenes with exact ground truth anchor what the proxy labels' errors would pull away (on the
# user's pairs alone, adaptation lost on three of four validation groups; docs/runs.md).
# Short, gentle, resumable.
ADAPT_RECIPE = replace(
    RECIPES["real-mix-cpu"],
    name="adapt",
    data="procedural",
    procedural={"low_texture_prob": 0.25, "wide_prob": 0.1, "object_radius": (0.04, 1.35)},
    real_fraction=0.6,
    head_ce_weight=0.2,
    steps=300,
    batch_size=2,
    crop=(128, 640),
    lr=5e-5,
    lr_warmup_steps=20,
    validate_every=0,
    checkpoint_every=25,
    reinit=(),  # adaptation keeps every trained weight
    lr_scales={},
)


def adapt_config(weights: str | Path, unlabeled: tuple[str, ...], **overrides) -> TrainConfig:
    """ADAPT_RECIPE starting from `weights`, its model exactly as the checkpoint describes it.

    A BatchNorm checkpoint keeps its running statistics (frozen_norm): adaptation batches are
    too small and too few to re-estimate them."""
    config = dict(read_checkpoint(weights)["config"])
    config.pop("loss_lambda", None)
    cfg = replace(
        ADAPT_RECIPE,
        init_from=str(weights),
        unlabeled=tuple(unlabeled),
        model_overrides=config,
        frozen_norm=config.get("norm") == "batch",
    )
    return replace(cfg, **{k: v for k, v in overrides.items() if v is not None})


def photometric_report(weights: str | Path, unlabeled: tuple[str, ...], limit: int | None = None) -> list[dict]:
    """Per pair: mean photometric error (SSIM + L1, as trained) of the right view warped by the
    model's filled disparity over the pixels visible in the right view, and the devkit metrics
    where the pair has ground truth."""
    from mscv_viz.inference import image_to_tensor, load_model, predict
    from mscv_viz.metrics import evaluate_pair
    from mscv_viz.ops.photometric import photometric_error, visible_in_right, warp_right_to_left
    from mscv_viz.train.trainer import open_unlabeled

    model = load_model(weights)
    rows = []
    for spec in unlabeled:
        dataset = open_unlabeled(spec)
        for i in range(len(dataset) if limit is None else min(limit, len(dataset))):
            sample = dataset[i]
            d = predict(sample.left, sample.right, model=model)
            left, right = image_to_tensor(sample.left), image_to_tensor(sample.right)
            disparity = torch.from_numpy(d)[None, None]
            visible = visible_in_right(disparity)
            error = photometric_error(left, warp_right_to_left(right, disparity))
            layout = getattr(dataset, "name", "pairs")
            row = {"name": sample.name, "dataset": layout, "photometric": float(error[visible].mean())}
            row["visible"] = float(visible.float().mean())
            if sample.disparity is not None:
                row.update({k: v for k, v in evaluate_pair(layout, d, sample).items() if v is not None})
            rows.append(row)
    return rows


def _headline(row: dict) -> tuple[str, str] | None:
    """(metric key, label) of the devkit's primary metric of a report row, None without ground truth."""
    from mscv_viz.comparison import PRIMARY_METRIC
    from mscv_viz.metrics import metric_family

    key = PRIMARY_METRIC[metric_family(row.get("dataset", "pairs"))]
    return (key, HEADLINE_LABELS.get(key, key)) if key in row else None


HEADLINE_LABELS = {
    "d1_all": "D1-all %",
    "out_all_3": "Out-All-3 %",
    "bad_2": "bad-2 %",
    "bad_1": "bad-1 %",
    "epe": "EPE px",
}


def compare_reports(before: list[dict], after: list[dict], seconds: float | None = None) -> str:
    """Markdown a person reads: per pair the devkit's primary metric before / after (where the
    pair has ground truth) and the photometric error; per dataset the mean of each; the time."""

    def num(v) -> str:
        return "-" if v is None or not np.isfinite(v) else f"{v:.2f}"

    def change(b, a) -> str:
        return "-" if b is None or a is None else f"{a - b:+.2f}"

    lines = [
        "| pair | metric | before | after | change | photometric before | after |",
        "|---|---|---|---|---|---|---|",
    ]
    per_dataset: dict[str, dict[str, list]] = {}
    for b, a in zip(before, after, strict=True):
        head = _headline(b)
        key, label = head if head else (None, "no ground truth")
        mb, ma = (b.get(key), a.get(key)) if key else (None, None)
        pb, pa = b["photometric"], a["photometric"]
        lines.append(f"| {b['name']} | {label} | {num(mb)} | {num(ma)} | {change(mb, ma)} | {pb:.4f} | {pa:.4f} |")
        group = per_dataset.setdefault(b.get("dataset", "pairs"), {"label": label, "m": [], "p": []})
        group["p"].append((pb, pa))
        if key:
            group["m"].append((mb, ma))
            group["label"] = label
    lines += ["", "| dataset | pairs | metric | before | after | change | photometric before | after |"]
    lines.append("|---|---|---|---|---|---|---|---|")
    for name, g in per_dataset.items():
        mb, ma = (float(np.mean([m[i] for m in g["m"]])) for i in (0, 1)) if g["m"] else (None, None)
        pb, pa = (float(np.mean([p[i] for p in g["p"]])) for i in (0, 1))
        cells = f"{num(mb)} | {num(ma)} | {change(mb, ma)} | {pb:.4f} | {pa:.4f}"
        lines.append(f"| {name} | {len(g['p'])} | {g['label']} | {cells} |")
    if seconds is not None:
        lines += ["", f"Adaptation took {seconds / 60:.1f} min (proxy labels and training)."]
    return "\n".join(lines)


def adapt(
    weights: str | Path,
    unlabeled: tuple[str, ...],
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    report_limit: int | None = None,
    **overrides,
) -> Path:
    """Adapt `weights` to the pairs of `unlabeled` (manifests or LAYOUT:ROOT specs) into
    `out_dir/last.pt`; writes `out_dir/report.json` and `out_dir/report.md` (before / after).
    Returns the adapted checkpoint."""
    from mscv_viz.train.trainer import train

    out_dir = Path(out_dir)
    last = out_dir / "last.pt"
    if resume and last.is_file():
        cfg = TrainConfig.from_dict(read_checkpoint(last)["training"]["train_config"])
    else:
        cfg = adapt_config(weights, unlabeled, **overrides)
    before_path = out_dir / "report-before.json"
    if before_path.is_file():
        before = json.loads(before_path.read_text())
    else:
        log.info("measuring the starting checkpoint on %s", ", ".join(cfg.unlabeled))
        before = photometric_report(cfg.init_from, cfg.unlabeled, report_limit)
        out_dir.mkdir(parents=True, exist_ok=True)
        before_path.write_text(json.dumps(before, indent=1))
    t0 = time.perf_counter()
    path = train(cfg, out_dir, resume=resume, progress=progress, steps=overrides.get("steps"))
    seconds = time.perf_counter() - t0
    after = photometric_report(path, cfg.unlabeled, report_limit)
    report = {"before": before, "after": after, "seconds": seconds}
    (out_dir / "report.json").write_text(json.dumps(report, indent=1))
    table = compare_reports(before, after, seconds)
    (out_dir / "report.md").write_text(f"# Adaptation of {cfg.init_from}\n\n{table}\n")
    print(table)
    return path
