"""Write the GroupNorm network trained here as a BatchNorm network calibrated on training pairs.

    python scripts/freeze_group_norm.py [--pairs 24] [--unlabeled SPEC ...] [--out mscv_viz/weights/mscvnet.pt]

This is how the shipped weights (mscv_viz/weights/mscvnet.pt) are made from mscvnet-gn.pt.

See mscv_viz/model/frozen_norm.py. The calibration pairs are procedural (mscv_viz.train) and,
with --unlabeled (a pairs.csv manifest, its folder, or LAYOUT:ROOT, as `mscv train
--unlabeled`), real training pairs too, resized so their longer side is at most --max-side;
never the validation pairs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from mscv_viz.inference import FULL_WEIGHTS, GROUP_NORM_WEIGHTS, image_to_tensor
from mscv_viz.model.checkpoint import model_from_checkpoint, save_checkpoint
from mscv_viz.model.frozen_norm import freeze_group_norm
from mscv_viz.train.procedural import ProceduralStereoConfig, generate_batch
from mscv_viz.train.trainer import open_unlabeled

SEED = 10_000  # procedural scenes SEED .. SEED + pairs - 1 (training uses seeds from 0)


def _fit(image: np.ndarray, max_side: int) -> np.ndarray:
    """`image` area-resized so that its longer side is at most `max_side`."""
    scale = max_side / max(image.shape[:2])
    if scale >= 1:
        return image
    size = (round(image.shape[1] * scale), round(image.shape[0] * scale))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", type=Path, default=GROUP_NORM_WEIGHTS, help="GroupNorm checkpoint to freeze")
    p.add_argument("--pairs", type=int, default=24, help="procedural calibration pairs")
    p.add_argument("--size", default="320x960", help="HxW of the calibration pairs")
    p.add_argument(
        "--unlabeled",
        action="append",
        default=[],
        metavar="SPEC",
        help="real training pairs to calibrate on as well (repeatable)",
    )
    p.add_argument("--max-side", type=int, default=1242, help="longer side of the real pairs, resized down to it")
    p.add_argument("--out", type=Path, default=FULL_WEIGHTS)
    args = p.parse_args()
    H, W = (int(v) for v in args.size.split("x"))
    model, payload = model_from_checkpoint(args.weights)
    config = ProceduralStereoConfig(height=H, width=W, occlusion=True)

    real = [open_unlabeled(spec) for spec in args.unlabeled]
    real_count = sum(len(d) for d in real)

    def pairs():
        for i in tqdm(range(args.pairs), desc="procedural calibration pairs"):
            batch = generate_batch(1, torch.Generator().manual_seed(SEED + i), config)
            yield batch["left"], batch["right"]
        samples = (d[i] for d in real for i in range(len(d)))
        for sample in tqdm(samples, total=real_count, desc="real calibration pairs"):
            yield tuple(image_to_tensor(_fit(im, args.max_side)) for im in (sample.left, sample.right))

    frozen = freeze_group_norm(model, pairs())
    provenance = dict(payload.get("provenance", {}))
    provenance.update(
        frozen_from=args.weights.name,
        frozen_norm=f"GroupNorm -> BatchNorm, statistics of {args.pairs} procedural {H}x{W} pairs (seeds {SEED}..)"
        + (f" and {real_count} real training pairs, longer side <= {args.max_side}" if real else ""),
    )
    print(f"wrote {save_checkpoint(args.out, frozen, provenance=provenance, half=True)}")


if __name__ == "__main__":
    main()
