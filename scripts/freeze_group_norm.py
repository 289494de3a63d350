"""Write the GroupNorm network trained here as a BatchNorm network calibrated on procedural pairs.

    python scripts/freeze_group_norm.py [--pairs 24] [--out mscv_viz/weights/mscvnet.pt]

This is how the shipped weights (mscv_viz/weights/mscvnet.pt) are made from mscvnet-gn.pt.

See mscv_viz/model/frozen_norm.py. The calibration pairs are procedural (mscv_viz.train), never
the validation pairs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from tqdm import tqdm

from mscv_viz.inference import GROUP_NORM_WEIGHTS, SHIPPED_WEIGHTS
from mscv_viz.model.checkpoint import model_from_checkpoint, save_checkpoint
from mscv_viz.model.frozen_norm import freeze_group_norm
from mscv_viz.train.procedural import ProceduralStereoConfig, generate_batch

SEED = 10_000  # procedural scenes SEED .. SEED + pairs - 1 (training uses seeds from 0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", type=Path, default=GROUP_NORM_WEIGHTS, help="GroupNorm checkpoint to freeze")
    p.add_argument("--pairs", type=int, default=24, help="procedural calibration pairs")
    p.add_argument("--size", default="320x960", help="HxW of the calibration pairs")
    p.add_argument("--out", type=Path, default=SHIPPED_WEIGHTS)
    args = p.parse_args()
    H, W = (int(v) for v in args.size.split("x"))
    model, payload = model_from_checkpoint(args.weights)
    config = ProceduralStereoConfig(height=H, width=W, occlusion=True)

    def pairs():
        for i in tqdm(range(args.pairs), desc="calibration pairs"):
            batch = generate_batch(1, torch.Generator().manual_seed(SEED + i), config)
            yield batch["left"], batch["right"]

    frozen = freeze_group_norm(model, pairs())
    provenance = dict(payload.get("provenance", {}))
    provenance.update(
        frozen_from=args.weights.name,
        frozen_norm=f"GroupNorm -> BatchNorm, statistics of {args.pairs} procedural {H}x{W} pairs (seeds {SEED}..)",
    )
    print(f"wrote {save_checkpoint(args.out, frozen, provenance=provenance, half=True)}")


if __name__ == "__main__":
    main()
