"""Score inference variants of one set of weights on training data only: procedural scenes with
exact ground truth, and unlabeled real pairs against their confident census-SGM proxy labels.

    python scripts/training_data_probe.py --weights W --unlabeled DIR/unlabeled/pairs.csv \
        --variant readout=soft_argmin,upsample=bilinear,head_window=box --variant head_window=guided

How the read-out and the guided windows were chosen before any validation pair saw them
(docs/runs.md): a variant sets inference-only config fields (no parameters) on the weights. For
each it prints bad-2 % and the mean error on `--scenes` procedural scenes (seeds from 7,000,000,
the training generator's low-texture and wide settings) and, per domain of the manifest (its
first folder), on `--per-domain` pairs drawn with seed 0 against the census-SGM labels that pass
their checks (`train.proxy`), and the mean over domains. No validation pair is read.
"""

from __future__ import annotations

import argparse
import csv
import random
from pathlib import Path

import numpy as np
import torch

from mscv_viz.accel import accelerate
from mscv_viz.config import MSCVConfig
from mscv_viz.inference import predict, weights_path
from mscv_viz.io.images import read_image
from mscv_viz.model.checkpoint import model_from_checkpoint
from mscv_viz.train.procedural import ProceduralStereoConfig, generate_batch
from mscv_viz.train.proxy import proxy_labels

SEED0 = 7_000_000


def _variant(text: str) -> dict:
    fields = {}
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        if key not in MSCVConfig.PARAMETER_FREE:
            raise SystemExit(f"--variant {text!r}: {key!r} is not one of {', '.join(MSCVConfig.PARAMETER_FREE)}")
        fields[key] = float(value) if key == "lr_check_px" else value
    return fields


def _uint8(t: torch.Tensor) -> np.ndarray:
    return (t[0].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)


def _scores(err: np.ndarray) -> tuple[float, float]:
    return 100.0 * float((err > 2).mean()), float(err.mean())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", default=None, help="checkpoint (default: the CPU's, the lighter network)")
    p.add_argument("--variant", action="append", required=True, help="FIELD=VALUE[,FIELD=VALUE] (repeatable)")
    p.add_argument("--unlabeled", type=Path, default=None, help="a pairs.csv manifest of real pairs without truth")
    p.add_argument("--scenes", type=int, default=12)
    p.add_argument("--per-domain", type=int, default=1)
    args = p.parse_args()
    variants = [_variant(v) for v in args.variant]
    path = weights_path(args.weights)
    models = [accelerate(model_from_checkpoint(path, overrides=fields)[0]) for fields in variants]
    names = [",".join(f"{k}={v}" for k, v in f.items()) or "as saved" for f in variants]

    scene_cfg = ProceduralStereoConfig(height=384, width=768, low_texture_prob=0.3, wide_prob=0.1)
    rows = {n: [] for n in names}
    for i in range(args.scenes):
        batch = generate_batch(1, SEED0 + i, scene_cfg)
        left, right, truth = _uint8(batch["left"]), _uint8(batch["right"]), batch["disparity"][0, 0].numpy()
        for name, model in zip(names, models):
            rows[name].append(_scores(np.abs(predict(left, right, model=model, precision="fp32") - truth)))
    print(f"procedural scenes ({args.scenes}, seeds {SEED0}..): bad-2 % / mean error px")
    for name in names:
        b, e = np.mean(rows[name], axis=0)
        print(f"  {name:50s} {b:6.2f} {e:6.3f}")

    if args.unlabeled is None:
        return
    root = args.unlabeled.parent
    by_domain: dict[str, list[dict]] = {}
    for row in csv.DictReader(args.unlabeled.open()):
        by_domain.setdefault(row["left"].split("/")[0], []).append(row)
    rng = random.Random(0)
    per = {n: {} for n in names}
    for domain, pairs in sorted(by_domain.items()):
        for row in rng.sample(pairs, min(args.per_domain, len(pairs))):
            left, right = read_image(root / row["left"]), read_image(root / row["right"])
            label = proxy_labels(left, right, "census-sgm")
            sure = np.isfinite(label)
            for name, model in zip(names, models):
                err = np.abs(predict(left, right, model=model, precision="fp32") - label)[sure]
                per[name].setdefault(domain, []).append(_scores(err)[0])
    domains = sorted(next(iter(per.values())))
    print(f"unlabeled pairs ({args.per_domain} per domain): bad-2 % against confident census-SGM labels")
    print("  " + " ".join(d[:10].rjust(10) for d in domains) + "   mean  variant")
    for name in names:
        vals = [float(np.mean(per[name][d])) for d in domains]
        print("  " + " ".join(f"{v:10.2f}" for v in vals) + f" {np.mean(vals):6.2f}  {name}")


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    main()
