"""How fast the volume loss alone teaches a checkpoint's U-Net to match (the probe behind real-mix-cpu's reinit).

    python scripts/volume_loss_probe.py CHECKPOINT TEMPERATURE LR STEPS

Trains only `features` of CHECKPOINT with `volume_matching_loss` on corr_s2 (+ half of corr_s4)
over batches of 4 procedural 128 x 320 crops, and every 10 steps prints the loss and, on one
held-out procedural batch, the winner-take-all D1 % of corr_s2 and its spread over disparity.
`mscvnet-gn.pt 10 1e-3 30`: 93.4 -> 91.7 %; freshly initialised weights: 91.3 -> 80.4 %.
"""

from __future__ import annotations

import sys

import torch

from mscv_viz.model.checkpoint import model_from_checkpoint
from mscv_viz.ops.correlation import correlation_volume
from mscv_viz.ops.loss import volume_matching_loss
from mscv_viz.train.data import ProceduralCrops
from mscv_viz.train.procedural import ProceduralStereoConfig


def main(path: str, temperature: float, lr: float, steps: int) -> None:
    torch.manual_seed(0)
    model, _ = model_from_checkpoint(path)
    model.train()
    n = model.normalisation
    config = ProceduralStereoConfig(height=128, width=320, occlusion=False, low_texture_prob=0.3, wide_prob=0.1)
    data = ProceduralCrops((128, 320), 0, config)
    optimizer = torch.optim.Adam(model.features.parameters(), lr=lr)

    def batch(k: int) -> dict:
        items = [data[k * 4 + i] for i in range(4)]
        return {key: torch.stack([it[key] for it in items]) for key in ("left", "right", "disparity")}

    def volumes(b: dict):
        f2, f4 = model.features((torch.cat([b["left"], b["right"]]) - n.image_mean) / n.image_std)
        (l2, r2), (l4, r4) = f2.chunk(2), f4.chunk(2)
        return correlation_volume(l2, r2, 96), correlation_volume(l4, r4, 48)

    held_out = batch(999)

    def wta_d1() -> tuple[float, float]:
        with torch.no_grad():
            corr = volumes(held_out)[0]
        d = corr.argmax(1, keepdim=True).float() * 2
        gt = held_out["disparity"][..., 1::2, 1::2]
        x = torch.arange(gt.shape[-1]).float()
        valid = torch.isfinite(gt) & (2 * x - gt >= 0)
        e = (d - gt).abs()[valid]
        return float(((e > 3) & (e > 0.05 * gt[valid])).float().mean() * 100), float(corr.std(1).mean())

    d1, spread = wta_d1()
    print(f"start: WTA D1 {d1:.1f} %, spread {spread:.3f}")
    for step in range(steps):
        b = batch(step)
        c2, c4 = volumes(b)
        loss = volume_matching_loss(c2, b["disparity"], 2, temperature)
        loss = loss + 0.5 * volume_matching_loss(c4, b["disparity"], 4, temperature)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 10 == 9:
            d1, spread = wta_d1()
            print(f"step {step + 1}: loss {float(loss.detach()):.3f}, WTA D1 {d1:.1f} %, spread {spread:.3f}")


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]))
