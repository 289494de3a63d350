"""`mscv adapt`: self-supervised adaptation of a checkpoint to a user's own pairs, no ground truth.

The same loop as `mscv train` (`train.trainer.train`: progress bar, `OUT/last.pt` written
atomically, `--resume` continues exactly) on the user's pairs alone, with the real-pair
objectives of the `real-mix-cpu` recipe: SGBM proxy labels where left-right consistent,
photometric SSIM + L1 through the model's left-right check, edge-aware smoothness, and the
correlation volumes' own cross-entropy. Before and after, every pair's photometric error is
measured (`photometric_report`), and the devkit metrics where a pair has ground truth (which is
never trained on). The adapted `OUT/last.pt` loads like any checkpoint (`--weights OUT/last.pt`).
"""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from mscv_viz.model.checkpoint import read_checkpoint
from mscv_viz.train.recipe import RECIPES, TrainConfig

log = logging.getLogger(__name__)

# The real-pair half of real-mix-cpu, on the user's pairs only; short, gentle, resumable.
ADAPT_RECIPE = replace(
    RECIPES["real-mix-cpu"],
    name="adapt",
    data="none",
    real_fraction=1.0,
    steps=300,
    batch_size=4,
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
            row = {"name": sample.name, "photometric": float(error[visible].mean())}
            row["visible"] = float(visible.float().mean())
            if sample.disparity is not None:
                layout = getattr(dataset, "name", "pairs")
                row.update({k: v for k, v in evaluate_pair(layout, d, sample).items() if v is not None})
            rows.append(row)
    return rows


def compare_reports(before: list[dict], after: list[dict]) -> str:
    """A markdown table of every number in both reports, pair by pair, with the change."""
    keys = [k for k in before[0] if k not in ("name", "visible")] if before else []
    lines = ["| pair | " + " | ".join(f"{k} before | after" for k in keys) + " |"]
    lines.append("|---" * (1 + 2 * len(keys)) + "|")
    for b, a in zip(before, after):
        cells = [f"{b.get(k, float('nan')):.4g} | {a.get(k, float('nan')):.4g}" for k in keys]
        lines.append(f"| {b['name']} | " + " | ".join(cells) + " |")
    mean = lambda rows, k: float(np.nanmean([r.get(k, np.nan) for r in rows]))  # noqa: E731
    lines.append("| **mean** | " + " | ".join(f"{mean(before, k):.4g} | {mean(after, k):.4g}" for k in keys) + " |")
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
    path = train(cfg, out_dir, resume=resume, progress=progress, steps=overrides.get("steps"))
    after = photometric_report(path, cfg.unlabeled, report_limit)
    (out_dir / "report.json").write_text(json.dumps({"before": before, "after": after}, indent=1))
    table = compare_reports(before, after)
    (out_dir / "report.md").write_text(f"# Adaptation of {cfg.init_from}\n\n{table}\n")
    print(table)
    return path
