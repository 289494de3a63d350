"""Convolution building blocks shared by the U-Net, the guidance encoder and the hourglasses."""

from __future__ import annotations

import torch
from torch import nn


def norm_layer(kind: str, channels: int) -> nn.Module:
    """BatchNorm (the paper), GroupNorm (8 channels a group: batch-size independent) or nothing."""
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(max(1, channels // 8), channels)
    return nn.Identity()


class ConvNormAct(nn.Sequential):
    """Conv2d -> norm -> ReLU (the paper: BatchNorm and ReLU after each conv)."""

    def __init__(self, cin: int, cout: int, kernel: int = 3, stride: int = 1, norm: str = "batch", act: bool = True):
        pad = (kernel - 1) // 2 if kernel % 2 else 0
        layers: list[nn.Module] = [nn.Conv2d(cin, cout, kernel, stride, pad, bias=norm == "none")]
        layers.append(norm_layer(norm, cout))
        if act:
            layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class UpConvNormAct(nn.Sequential):
    """2x2 transposed conv with stride 2 (doubles H and W) -> norm -> ReLU."""

    def __init__(self, cin: int, cout: int, norm: str = "batch"):
        super().__init__(
            nn.ConvTranspose2d(cin, cout, 2, 2, bias=norm == "none"),
            norm_layer(norm, cout),
            nn.ReLU(inplace=True),
        )


class ResBlock(nn.Module):
    """ResNet basic block; stride 2 halves the resolution (1x1 strided projection on the skip)."""

    def __init__(self, cin: int, cout: int, stride: int = 1, norm: str = "batch"):
        super().__init__()
        self.conv1 = ConvNormAct(cin, cout, 3, stride, norm)
        self.conv2 = ConvNormAct(cout, cout, 3, 1, norm, act=False)
        self.skip = (
            ConvNormAct(cin, cout, 1, stride, norm, act=False) if (stride != 1 or cin != cout) else nn.Identity()
        )
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.conv2(self.conv1(x)) + self.skip(x))


class UNetUp(nn.Module):
    """U-Net up-sampling block: 2x2 deconv stride 2, concatenate the skip, 1x1 conv halving, 3x3 conv."""

    def __init__(self, cin: int, cout: int, norm: str = "batch"):
        super().__init__()
        self.up = UpConvNormAct(cin, cout, norm)
        self.reduce = ConvNormAct(2 * cout, cout, 1, 1, norm)
        self.conv = ConvNormAct(cout, cout, 3, 1, norm)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.conv(self.reduce(torch.cat([self.up(x), skip], dim=1)))


class FuseBlock(nn.Module):
    """Hourglass decoder block: optional 2x up-sampling, then fuse the encoder skip and the guidance.

    Concatenates [x (up-sampled), skip?, guidance?] -> 1x1 conv to `cout` -> 3x3 conv.
    """

    def __init__(self, cin: int, cout: int, skip_c: int, guide_c: int, upsample: bool, norm: str = "batch"):
        super().__init__()
        self.up = UpConvNormAct(cin, cout, norm) if upsample else None
        c = (cout if upsample else cin) + skip_c + guide_c
        self.reduce = ConvNormAct(c, cout, 1, 1, norm)
        self.conv = ConvNormAct(cout, cout, 3, 1, norm)

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None, guidance: torch.Tensor | None) -> torch.Tensor:
        if self.up is not None:
            x = self.up(x)
        parts = [x] + [t for t in (skip, guidance) if t is not None]
        return self.conv(self.reduce(torch.cat(parts, dim=1)))
