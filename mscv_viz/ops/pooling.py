"""2x2 mean pooling (paper III-A-1: the traditional volume is built at 1/2 resolution)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def mean_pool2x2(image: torch.Tensor) -> torch.Tensor:
    """Average each 2x2 block.

    image: (B, C, H, W), any float dtype; H and W even (the model pads to a multiple of 16).
    Returns (B, C, H/2, W/2) in the same units. Odd trailing rows/columns are dropped.
    """
    return F.avg_pool2d(image, kernel_size=2, stride=2)
