"""Turn a training checkpoint into the shipped weights: fp16, no optimizer state, with provenance.

    python scripts/ship_weights.py RUN/last.pt --out mscv_viz/weights/mscvnet-lite-thin.pt

--out names the file: a shipped one it replaces, or a new path. A shipped file given again keeps
its provenance: `--readout` / `--upsample` / `--head-window` change only how its disparity is
computed from the same weights (config fields without parameters; the state-dict keys stay).
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import torch

from mscv_viz.config import PRESETS
from mscv_viz.model.checkpoint import model_from_checkpoint, save_checkpoint


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--out", type=Path, required=True, help="the weights file to write")
    p.add_argument(
        "--lr-check-px",
        type=float,
        default=PRESETS["mscvnet-fast"].lr_check_px,
        help="left-right check threshold stored in the shipped config (full-res px; 0 = off; default: "
        "the mscvnet-fast preset's)",
    )
    p.add_argument("--readout", choices=("soft_argmin", "mode"), help="MSCVConfig.readout to store (default: kept)")
    p.add_argument(
        "--upsample", choices=("bilinear", "edge_aware"), help="MSCVConfig.upsample to store (default: kept)"
    )
    p.add_argument("--head-window", choices=("box", "guided"), help="MSCVConfig.head_window to store (default: kept)")
    p.add_argument("--note", default="", help="a line of provenance to add (e.g. where the run stopped and why)")
    args = p.parse_args()
    chosen = (("readout", args.readout), ("upsample", args.upsample), ("head_window", args.head_window))
    overrides = {"lr_check_px": args.lr_check_px, **{k: v for k, v in chosen if v}}
    model, payload = model_from_checkpoint(args.checkpoint, overrides=overrides)  # the same weights
    provenance = dict(payload.get("provenance", {}))
    if "training" in payload:  # a training checkpoint; a shipped file keeps where it came from
        provenance.update(source_checkpoint=str(args.checkpoint), train_config=payload["training"].get("train_config"))
    provenance.update(machine=provenance.get("machine", f"{platform.machine()} CPU"), stored_as="float16")
    if args.note:
        provenance["note"] = args.note
    save_checkpoint(args.out, model, provenance=provenance, half=True)
    print(
        f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB): step {provenance.get('steps')}, "
        f"{provenance.get('wall_s', 0) / 3600:.2f} h"
    )


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    main()
