"""How far two MSCVNet runs' disparities are apart on every pair of a folder of validation pairs.

    python scripts/disparity_gap.py --root DIR                        # the shipped weights, bf16 (default) vs fp32
    python scripts/disparity_gap.py --root DIR --against mscvnet-gn   # the shipped weights vs the GroupNorm ones

Per pair: mean |delta d| of the network's output, of the final (filled) disparity, the median
where both keep a pixel, and the share of left-right verdicts that differ. The README's
fast-path and frozen-BatchNorm gaps come from this script.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mscv_viz.evaluation import default_validation_root, discover_datasets
from mscv_viz.inference import disparity_to_numpy, load_model, run_model


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    root = default_validation_root()
    p.add_argument("--root", type=Path, default=root, required=root is None, help="default: $MSCV_VIZ_VALIDATION_ROOT")
    p.add_argument("--weights", default=None, help="MSCVNet checkpoint (default: the CPU's, the lighter network)")
    p.add_argument("--against", default="fp32", help="'fp32' (the same weights' exact path) or other weights")
    args = p.parse_args()
    model = load_model(args.weights)
    other = model if args.against == "fp32" else load_model(args.against)
    precision = "fp32" if args.against == "fp32" else "auto"
    print("| pair | network px | filled px | median kept px | verdicts differing % |\n|---|---|---|---|---|")
    for _, _, dataset in discover_datasets(args.root):
        for i in range(len(dataset)):
            sample = dataset[i]
            a = run_model(model, sample.left, sample.right)
            b = run_model(other, sample.left, sample.right, precision=precision)
            network = (a.disparity - b.disparity).abs().mean().item()
            filled = np.abs(disparity_to_numpy(a) - disparity_to_numpy(b)).mean()
            kept_a, kept_b = disparity_to_numpy(a, fill=False), disparity_to_numpy(b, fill=False)
            both = np.isfinite(kept_a) & np.isfinite(kept_b)
            median = np.median(np.abs(kept_a - kept_b)[both]) if both.any() else float("nan")
            flips = (np.isfinite(kept_a) != np.isfinite(kept_b)).mean() * 100
            print(f"| {sample.name} | {network:.4f} | {filled:.3f} | {median:.4f} | {flips:.2f} |")


if __name__ == "__main__":
    main()
