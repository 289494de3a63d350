"""Log a few procedural stereo samples to a Rerun .rrd file, to look at what the network trains on.

    python examples/procedural_samples.py --out outputs/procedural.rrd --png outputs/procedural_sample.png
    rerun outputs/procedural.rrd

Each frame of the `frame` timeline is one sample: left, right, left and right disparity (turbo over
0..max_disparity px) and the occlusion mask (left pixels hidden in the right view).
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from mscv_viz.diagnostics.colors import colorize_disparity
from mscv_viz.train.procedural import ProceduralStereoConfig, generate_batch

ROOT = "procedural"
VIEWS = ("left", "right", "disparity", "disparity_right", "occlusion")


def _uint8(img) -> np.ndarray:
    """(3, H, W) float tensor in [0, 1] -> (H, W, 3) uint8."""
    return (img.permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="outputs/procedural_samples.rrd", help=".rrd file to write")
    p.add_argument("--png", default=None, help="also write sample 0 as left | right | disparity")
    p.add_argument("--num", type=int, default=8, help="number of samples")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--width", type=int, default=512)
    args = p.parse_args()

    cfg = ProceduralStereoConfig(height=args.height, width=args.width)
    batch = generate_batch(args.num, args.seed, cfg)
    d_range = [0.0, float(cfg.max_disparity)]

    rec = rr.RecordingStream("mscv_viz_procedural")
    rec.save(args.out)
    rec.send_blueprint(rrb.Blueprint(rrb.Grid(*(rrb.Spatial2DView(origin=f"{ROOT}/{v}", name=v) for v in VIEWS))))
    rec.log(
        "description",
        rr.TextDocument(f"mscv_viz procedural stereo, seed {args.seed}, {cfg}"),
        static=True,
    )
    for i in range(args.num):
        rec.set_time("frame", sequence=i)
        rec.log(f"{ROOT}/left", rr.Image(_uint8(batch["left"][i])))
        rec.log(f"{ROOT}/right", rr.Image(_uint8(batch["right"][i])))
        for key in ("disparity", "disparity_right"):
            d = batch[key][i, 0].numpy()
            rec.log(f"{ROOT}/{key}", rr.DepthImage(d, meter=1.0, colormap="turbo", depth_range=d_range))
        rec.log(f"{ROOT}/occlusion", rr.Image(batch["occlusion"][i, 0].numpy().astype(np.uint8) * 255))
    rec.disconnect()
    print(f"wrote {args.num} samples to {args.out}")

    if args.png:
        disp = colorize_disparity(batch["disparity"][0, 0].numpy(), *d_range)
        row = np.hstack([_uint8(batch["left"][0]), _uint8(batch["right"][0]), disp])
        cv2.imwrite(args.png, cv2.cvtColor(row, cv2.COLOR_RGB2BGR))
        print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
