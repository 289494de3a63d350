"""What each cost volume alone predicts: winner-take-all D1 of every MSCVNet volume on real pairs.

    python scripts/volume_wta.py --root DIR [--weights W ...] [--json OUT]

For each checkpoint and every labelled pair under DIR (dataset layouts, as `mscv eval` reads
them), runs the exact fp32 path with every stage, takes each volume's winner-take-all (argmin of
census / AD-U / AD-V costs, argmax of the corr_s2 / corr_s4 similarities) up-sampled to the
input, and prints its D1 (|e| > 3 px and > 5 %, the KITTI 2015 rule, over all ground-truth
pixels) and EPE per dataset group, pixels summed over the group's pairs. The learned volumes
earn their place when corr_s2's D1 is well under census's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mscv_viz.diagnostics.volumes import upsample_nearest
from mscv_viz.evaluation import discover_datasets
from mscv_viz.inference import load_model, run_model

VOLUMES = {  # stage field -> (stride, higher is better)
    "census_cost_s2": (2, False),
    "ad_u_cost_s2": (2, False),
    "ad_v_cost_s2": (2, False),
    "corr_s2": (2, True),
    "corr_s4": (4, True),
    "logits_s2": (2, True),  # the head's logits: what the network as a whole matches with
}


def volume_errors(model, sample) -> dict[str, tuple[int, int, float]]:
    """{volume: (outliers, pixels, sum |e|)} of one pair's winner-take-all against its ground truth."""
    stages = run_model(model, sample.left, sample.right, return_stages=True, precision="fp32").stages
    gt = sample.disparity
    valid = np.isfinite(gt) & (gt > 0)
    out = {}
    for name, (stride, higher) in VOLUMES.items():
        volume = getattr(stages, name)
        if volume is None:
            continue
        v = volume[0].float().numpy()
        index = v.argmax(0) if higher else v.argmin(0)
        d = upsample_nearest(index.astype(np.float32) * stride, stride, gt.shape)
        e = np.abs(d - gt)[valid]
        out[name] = (int(((e > 3) & (e > 0.05 * gt[valid])).sum()), int(valid.sum()), float(e.sum()))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, required=True, help="folder of labelled pairs in dataset layouts")
    p.add_argument("--weights", nargs="+", default=[None], help="checkpoints (default: the CPU's, the lighter network)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    report = {}
    for weights in args.weights:
        model = load_model(weights)
        label = str(weights or "shipped")
        totals: dict[str, dict[str, list[float]]] = {}
        for group, _, dataset in discover_datasets(args.root):
            for i in range(len(dataset)):
                sample = dataset[i]
                if sample.disparity is None:
                    continue
                for name, counts in volume_errors(model, sample).items():
                    acc = totals.setdefault(group, {}).setdefault(name, [0, 0, 0.0])
                    for k in range(3):
                        acc[k] += counts[k]
        report[label] = {
            g: {n: {"d1": 100 * a[0] / a[1], "epe": a[2] / a[1]} for n, a in v.items()} for g, v in totals.items()
        }
        names = list(VOLUMES)
        print(f"\n{label}: winner-take-all D1 % (EPE px) of each volume alone\n")
        print("| group | " + " | ".join(names) + " |")
        print("|---" * (len(names) + 1) + "|")
        for group, vols in report[label].items():
            cells = [f"{vols[n]['d1']:.1f} ({vols[n]['epe']:.1f})" if n in vols else "-" for n in names]
            print(f"| {group} | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
