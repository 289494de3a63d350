"""The guidance encoder (paper III-B): the traditional volume at 1/2 encoded down to 1/4, 1/8
and 1/16, the features each hourglass decoder fuses."""

from __future__ import annotations

import torch
from torch import nn

from mscv_viz.model.blocks import ConvNormAct


class GuidanceEncoder(nn.Module):
    """Three down-sampling blocks (3x3 stride 2, 3x3 stride 1) over the traditional volume
    (widths[0] channels: config.volume_channels)."""

    def __init__(self, widths: tuple[int, int, int, int], norm: str):
        super().__init__()
        self.blocks = nn.ModuleList(
            nn.Sequential(ConvNormAct(a, b, 3, 2, norm), ConvNormAct(b, b, 3, 1, norm))
            for a, b in zip(widths[:3], widths[1:])
        )

    def forward(self, traditional_s2: torch.Tensor) -> list[torch.Tensor]:
        guidance = [traditional_s2]
        for block in self.blocks:
            guidance.append(block(guidance[-1]))
        return guidance  # strides 2, 4, 8, 16
