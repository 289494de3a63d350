"""The paper's augmentation (IV-A): random crop, vertical flip, horizontal flip with views swapped.

All functions take a sample dict of tensors: `left`, `right` (3, H, W) in [0, 1], `disparity`
(1, H, W) left-view pixels (NaN = invalid) and optionally `disparity_right`, and a
torch.Generator, so that augmentation is a pure function of (sample, seed): a resumed run sees
exactly the same crops.
"""

from __future__ import annotations

import torch


def random_crop(sample: dict, size: tuple[int, int], gen: torch.Generator) -> dict:
    """Crop every (C, H, W) tensor to `size`; images smaller than `size` are replicate-padded."""
    h, w = size
    H, W = sample["left"].shape[-2:]
    if H < h or W < w:
        pad = (0, max(0, w - W), 0, max(0, h - H))
        sample = {
            k: torch.nn.functional.pad(
                v.unsqueeze(0),
                pad,
                mode="replicate" if k in ("left", "right") else "constant",
                value=None if k in ("left", "right") else float("nan"),
            ).squeeze(0)
            for k, v in sample.items()
        }
        H, W = sample["left"].shape[-2:]
    y = int(torch.randint(0, H - h + 1, (1,), generator=gen))
    x = int(torch.randint(0, W - w + 1, (1,), generator=gen))
    return {k: v[..., y : y + h, x : x + w] for k, v in sample.items()}


def vertical_flip(sample: dict) -> dict:
    """Flip both views upside down: rectification (and so disparity) is unchanged."""
    return {k: v.flip(-2) for k, v in sample.items()}


def horizontal_flip_swap(sample: dict) -> dict:
    """Mirror the pair: flip(right) becomes left, flip(left) becomes right, flip(right disparity) the target."""
    out = {
        "left": sample["right"].flip(-1),
        "right": sample["left"].flip(-1),
        "disparity": sample["disparity_right"].flip(-1),
        "disparity_right": sample["disparity"].flip(-1),
    }
    return out


def augment(
    sample: dict, crop: tuple[int, int], gen: torch.Generator, p_vflip: float = 0.5, p_hflip: float = 0.5
) -> dict:
    """Crop, then flip vertically with p_vflip and horizontally (swapping views) with p_hflip when possible."""
    if float(torch.rand((), generator=gen)) < p_vflip:
        sample = vertical_flip(sample)
    hflip = float(torch.rand((), generator=gen)) < p_hflip
    if hflip and sample.get("disparity_right") is not None:
        sample = horizontal_flip_swap(sample)
    sample = random_crop(sample, crop, gen)
    return sample
