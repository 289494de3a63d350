"""Train the full network's preset on an NVIDIA GPU for a fixed number of minutes, then score it.

    python scripts/gpu_train.py --minutes 10 --unlabeled DIR/pairs.csv --validation-root DIR --out runs/gpu
    python scripts/gpu_train.py ... --init-from checkpoints/fullself2/last.pt --no-reinit  # continue CPU run
    python scripts/gpu_train.py --tiny --minutes 0.5 ...      # the same on the CPU at a toy size (tests)

The recipe is `real-mix-cpu` (procedural scenes with ground truth, half the items; the real pairs
of --unlabeled without it, the other half: SGBM proxy labels, photometric SSIM + L1 through the
left-right check, edge-aware smoothness; every correlation volume trained by its own
cross-entropy) on `mscvnet-fast-context`, scaled to a GPU: procedural scenes drawn on the GPU in
the main process, batch 16 of 256 x 512 crops, bf16 autocast, constant learning rate after
warm-up (the run ends by time, not by a step count). Starts from the shipped full network unless
--init-from says otherwise. Writes OUT/last.pt (resumable with --resume) and OUT/validation.md:
the devkit metrics of the result, its untrained network and SGBM on every labelled group of
--validation-root, and each volume's winner-take-all D1.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from mscv_viz.diagnostics.volumes import upsample_nearest
from mscv_viz.evaluation import discover_datasets, evaluate_dataset
from mscv_viz.inference import FULL_WEIGHTS, load_model, predict, run_model
from mscv_viz.methods import get_method
from mscv_viz.train.recipe import RECIPES
from mscv_viz.train.trainer import train

PRIMARY = {"kitti2015": "d1_all", "kitti2012": "out_all_3", "middlebury2014": "bad_2", "sceneflow": "epe"}
TINY_MODEL = {"max_disp": 32, "feature_channels": [8, 8, 8, 8], "guidance_channels": [32, 8, 8, 8],
              "hourglass_channels": [8, 8, 8, 8]}  # fmt: skip
VOLUMES = {  # stage field -> (stride, higher is better)
    "census_cost_s2": (2, False),
    "ad_u_cost_s2": (2, False),
    "ad_v_cost_s2": (2, False),
    "corr_s2": (2, True),
    "corr_s4": (4, True),
    "logits_s2": (2, True),  # the head's logits: what the network as a whole matches with
}


def volume_errors(model, sample) -> dict[str, tuple[int, int]]:
    """{volume: (outliers, pixels)} of one pair's winner-take-all (argmin of a cost, argmax of a
    similarity, up-sampled to the input) against its ground truth: D1, the KITTI 2015 rule."""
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
        out[name] = (int(((e > 3) & (e > 0.05 * gt[valid])).sum()), int(valid.sum()))
    return out


def gpu_config(args, device: str):
    cfg = replace(
        RECIPES["real-mix-cpu"],
        name="gpu-real-mix",
        model_preset="mscvnet-fast-context",
        steps=10**7,  # the run ends by time
        lr_schedule="constant",
        batch_size=args.batch_size,
        crop=args.crop,
        unlabeled=tuple(args.unlabeled),
        init_from="" if args.tiny else str(args.init_from),
        validation_root=str(args.validation_root or ""),
        validate_every=0,
        checkpoint_every=200,
        procedural_device=device,
        num_workers=0 if device == "cuda" else 1,
        precision="auto",
    )
    if args.no_reinit:  # continuing weights whose U-Net already learned (e.g. checkpoints/fullself2/last.pt)
        cfg = replace(cfg, reinit=())
    if args.tiny:
        cfg = replace(cfg, model_overrides=TINY_MODEL, batch_size=2, crop=(64, 128), checkpoint_every=5, threads=1)
    return cfg


def validation_table(weights: Path, root: Path, tiny: bool) -> str:
    """Markdown: each group's primary metric for the trained weights, SGBM (and the untrained
    network at full size), then the trained weights' winner-take-all D1 per volume."""
    trained = load_model(weights)
    methods = {"trained": lambda left, right: predict(left, right, model=trained)}
    if not tiny:
        methods["untrained"] = get_method("mscvnet", "untrained")
    methods["sgbm"] = get_method("sgbm")
    lines = ["| group | metric | " + " | ".join(methods) + " |", "|---" * (2 + len(methods)) + "|"]
    wta: dict[str, dict[str, list[float]]] = {}
    for group, name, dataset in discover_datasets(root):
        key = PRIMARY.get(name, "epe")
        cells = []
        for fn in methods.values():
            _, summary = evaluate_dataset(name, dataset, method=fn, progress=False)
            cells.append(f"{summary[key]:.2f}" if summary.get(key) is not None else "-")
        lines.append(f"| {group} | {key} | " + " | ".join(cells) + " |")
        for i in range(len(dataset)):
            sample = dataset[i]
            if sample.disparity is not None:
                for volume, (bad, n) in volume_errors(trained, sample).items():
                    acc = wta.setdefault(group, {}).setdefault(volume, [0, 0])
                    acc[0], acc[1] = acc[0] + bad, acc[1] + n
    names = sorted({v for g in wta.values() for v in g})
    lines += ["", "Winner-take-all D1 % of each volume alone (trained weights):", "",
              "| group | " + " | ".join(names) + " |", "|---" * (1 + len(names)) + "|"]  # fmt: skip
    for group, vols in wta.items():
        lines.append(f"| {group} | " + " | ".join(f"{100 * vols[v][0] / max(vols[v][1], 1):.1f}" for v in names) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0, help="training time (default 10)")
    p.add_argument("--out", type=Path, default=Path("runs/gpu"), help="run folder")
    p.add_argument("--unlabeled", action="append", required=True, help="real pairs without ground truth (repeatable)")
    p.add_argument("--validation-root", type=Path, default=None, help="labelled pairs to score the result on")
    p.add_argument("--init-from", type=Path, default=FULL_WEIGHTS, help="starting weights")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--crop", type=lambda t: tuple(int(v) for v in t.split("x")), default=(256, 512),
                   help="HxW")  # fmt: skip
    p.add_argument(
        "--no-reinit",
        action="store_true",
        help="keep the starting U-Net (the recipe restarts it), e.g. for checkpoints/fullself2/last.pt",
    )
    p.add_argument("--resume", action="store_true", help="continue OUT/last.pt")
    p.add_argument("--tiny", action="store_true", help="a toy model and size: checks the script on a CPU")
    args = p.parse_args(argv)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu" and not args.tiny:
        print("gpu_train.py: no CUDA device here; use --tiny to check the script on the CPU", file=sys.stderr)
        return 2
    cfg = gpu_config(args, device)
    last = train(cfg, args.out, resume=args.resume, time_limit_s=60 * args.minutes)
    payload = torch.load(last, map_location="cpu", weights_only=False)
    summary = {"device": torch.cuda.get_device_name() if device == "cuda" else "cpu",
               "steps": payload["training"]["step"], "wall_s": payload["training"]["wall_s"],
               "samples": payload["training"]["step"] * cfg.batch_size}  # fmt: skip
    text = f"# {cfg.name}: {summary}\n"
    if args.validation_root:
        text += "\n" + validation_table(last, args.validation_root, args.tiny) + "\n"
    (args.out / "validation.md").write_text(text)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
