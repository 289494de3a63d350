"""RGB -> luma and YUV (BT.601 analogue weights, as docs/design.md fixes them)."""

from __future__ import annotations

import torch


def luminance(rgb: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) RGB in [0, 1] -> (B, 1, H, W) BT.601 luma Y in [0, 1]."""
    return _luma(*rgb.unbind(dim=1)).unsqueeze(1)


def _luma(r: torch.Tensor, g: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return 0.299 * r + 0.587 * g + 0.114 * b


def rgb_to_yuv(rgb: torch.Tensor) -> torch.Tensor:
    """BT.601 YUV of an RGB image.

    rgb: (B, 3, H, W) float in [0, 1]. Returns (B, 3, H, W): Y in [0, 1],
    U = 0.492 (B - Y) in about [-0.44, 0.44], V = 0.877 (R - Y) in about [-0.62, 0.62].
    """
    r, g, b = rgb.unbind(dim=1)
    y = _luma(r, g, b)
    return torch.stack((y, 0.492 * (b - y), 0.877 * (r - y)), dim=1)
