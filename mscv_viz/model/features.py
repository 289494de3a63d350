"""The U-Net feature extractor (paper III-A-2): shared weights over both views, features at
1/2 and 1/4 for the correlation volumes."""

from __future__ import annotations

import torch
from torch import nn

from mscv_viz.model.blocks import ConvNormAct, UNetUp


class UNetFeatures(nn.Module):
    """U-Net feature extractor shared by both views: features at 1/2 and 1/4 for correlation."""

    def __init__(self, widths: tuple[int, int, int, int], norm: str):
        super().__init__()
        c2, c4, c8, c16 = widths
        self.stem = ConvNormAct(3, 16, 3, 1, norm)  # the 3x3 of the first down-sampling block
        self.down2 = ConvNormAct(16, c2, 2, 2, norm)
        self.conv2 = ConvNormAct(c2, c2, 3, 1, norm)
        self.down4 = ConvNormAct(c2, c4, 2, 2, norm)
        self.conv4 = ConvNormAct(c4, c4, 3, 1, norm)
        self.down8 = ConvNormAct(c4, c8, 2, 2, norm)
        self.conv8 = ConvNormAct(c8, c8, 3, 1, norm)
        self.down16 = ConvNormAct(c8, c16, 2, 2, norm)
        self.conv16 = ConvNormAct(c16, c16, 3, 1, norm)
        self.up8, self.up4, self.up2 = UNetUp(c16, c8, norm), UNetUp(c8, c4, norm), UNetUp(c4, c2, norm)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        e2 = self.conv2(self.level2(image))
        e4 = self.conv4(self.down4(e2))
        e8 = self.conv8(self.down8(e4))
        e16 = self.conv16(self.down16(e8))
        f4 = self.up4(self.up8(e16, e8), e4)
        return self.up2(f4, e2), f4

    def level2(self, image: torch.Tensor) -> torch.Tensor:
        """The full-resolution stem and the first down-sampling, to 1/2."""
        return self.down2(self.stem(image))
